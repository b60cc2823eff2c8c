"""The demonstration file's contract (README 'Bring your own flight'; ``CONTRACT.md`` and
``CONTRACT_ROS2.md`` beside this module): its version, profiles, topics and frames, the one error
every reader raises, how much a flight must hold (:class:`DemoReadConfig`), the ROS 2 topic and
frame names (:class:`Ros2Mapping`: the demo stage's ``-s demo.ros_*``), which topic a DemoLog field
comes from, and the metadata record.

Import-light (no numpy): the demo stage's ``Params`` extend :class:`Ros2Mapping` when it loads.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

CONTRACT_VERSION = "1.1"
"""Major.minor of the file contract; a reader accepts any minor of its own major (1.0 files included)."""
CONTRACT_DOC = "README 'Bring your own flight'"
METADATA_NAME = "tubenerf"
BUILTIN_WRITER = "tubenerf_flow.logs.mcap_io"
"""How the writer starts the MCAP header's ``library`` (the module that first wrote the file, kept so
that every ``demo.mcap`` written before still reads as the built-in world's); ``builtin_world`` trusts only it."""

FOXGLOVE, ROS2 = "foxglove-json", "ros2"
"""The two profiles: JSON messages with Foxglove JSON Schemas, or a rosbag2 recording (cdr, ros2msg)."""
CDR_ENCODING, ROS2_SCHEMA_ENCODING = "cdr", "ros2msg"

WORLD_FRAME, BODY_FRAME, CAMERA_FRAME = "world", "base_link", "camera"

TOPIC_IMAGE = "/camera/image"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_TF = "/tf"
TOPIC_EST_POSE = "/estimator/pose"
TOPIC_GT_POSE = "/ground_truth/pose"
TOPIC_EXPERT = "/expert/step"

TOPIC_SCHEMAS: dict[str, str] = {
    TOPIC_IMAGE: "foxglove.CompressedImage",
    TOPIC_CALIBRATION: "foxglove.CameraCalibration",
    TOPIC_TF: "foxglove.FrameTransform",
    TOPIC_EST_POSE: "foxglove.PoseInFrame",
    TOPIC_GT_POSE: "foxglove.PoseInFrame",
    TOPIC_EXPERT: "tubenerf.ExpertStep",
}
"""Every topic of the Foxglove profile and its schema name."""
REQUIRED_TOPICS = (TOPIC_IMAGE, TOPIC_CALIBRATION, TOPIC_TF, TOPIC_EST_POSE, TOPIC_EXPERT)
TF_TOPICS = ("/tf_static", "/tf")
"""Where a ROS 2 flight's TF tree is read from."""

Topics = dict[str, str]
"""A profile's topic of each part of the flight: image, calibration, tf, estimator, ground_truth, expert."""
FOXGLOVE_TOPICS: Topics = {"image": TOPIC_IMAGE, "calibration": TOPIC_CALIBRATION, "tf": TOPIC_TF,
                           "estimator": TOPIC_EST_POSE, "ground_truth": TOPIC_GT_POSE, "expert": TOPIC_EXPERT}

STATIC_TF_TOL = 1e-9
"""Largest change of the camera extrinsic (or of a link of its TF chain) over the flight before it counts as moving."""
QUATERNION_NORM_TOL = 1e-3
"""A logged quaternion whose norm differs from 1 by more than this is refused (float32 logs pass)."""
PIXEL_CENTRE_OFFSET = 0.5
"""Camera (COLMAP, centre of the first pixel at 0.5) minus ROS/Foxglove K (centre at 0)."""
FIX_CONTRACT = f"the file must follow the contract in {CONTRACT_DOC}"
FIX_CORRUPT = "re-copy the file, or re-record the flight if the source is damaged too"


class DemoLogError(Exception):
    """A demonstration MCAP that cannot be used: which file, which topic, what is wrong, what to do.

    ``topic`` is None where the problem is the whole file (truncated, corrupt, unreadable).
    """

    def __init__(self, path: str | os.PathLike, topic: str | None, problem: str, fix: str):
        self.path, self.topic, self.problem, self.fix = str(path), topic, problem, fix
        where = f"topic {topic}: " if topic else ""
        super().__init__(f"{self.path}: {where}{problem}: {fix}")


@dataclass(frozen=True)
class Problem:
    """One way the flight breaks the contract: where (``topic``, None for the whole file), what, and the fix."""

    topic: str | None
    problem: str
    fix: str

    def line(self) -> str:
        return f"{'topic ' + self.topic + ': ' if self.topic else ''}{self.problem}: {self.fix}"


@dataclass(frozen=True)
class DemoReadConfig:
    """How much a demonstration must hold to be accepted.

    The defaults accept any file that follows the contract, so that every stage can re-read a
    stored ``demo.mcap``; the ``demo`` stage passes its own limits (``-s demo.min_images=…``).
    """

    min_images: int = 1
    """Fewest camera images accepted (COLMAP and the NeRF need views), after dropping those outside the poses."""
    min_steps: int = 2
    """Fewest expert steps accepted."""
    step_dt_s: float | None = None
    """Expected expert period, s (the tube's T_s, 0.1 in the paper); None skips the check."""
    step_dt_rel_tol: float = 0.1
    """Largest accepted relative difference between the median step period and ``step_dt_s``."""
    require_ground_truth: bool = False
    """Refuse a file without /ground_truth/pose (a simulated flight must have it)."""
    images_outside_poses: Literal["drop", "refuse"] = "drop"
    """Images captured before the first or after the last pose (estimator, and ground truth where
    logged): "drop" them (counted in ``ImportReport``), or "refuse" the file."""
    fix_prefix: str = "DemoReadConfig."
    """How the fix names a limit: the demo stage sets "-s demo." so that messages name its parameters."""
    inspect_args: str = ""
    """What follows FILE in the ``tubenerf-flow inspect FILE`` a refusal points to, so that inspect judges
    the file with the same settings (the demo stage passes its ``-s demo.…`` import settings)."""

    def __post_init__(self) -> None:
        if self.min_images < 1:
            raise ValueError(f"DemoReadConfig.min_images={self.min_images!r}: need at least 1")
        if self.min_steps < 2:
            raise ValueError(f"DemoReadConfig.min_steps={self.min_steps!r}: need at least 2 (one step has no period)")
        if self.step_dt_s is not None and not self.step_dt_s > 0:
            raise ValueError(f"DemoReadConfig.step_dt_s={self.step_dt_s!r}: must be > 0 s or None")
        if not 0 < self.step_dt_rel_tol < 1:
            raise ValueError(f"DemoReadConfig.step_dt_rel_tol={self.step_dt_rel_tol!r}: must lie in (0, 1)")
        if self.images_outside_poses not in ("drop", "refuse"):
            raise ValueError(f"DemoReadConfig.images_outside_poses={self.images_outside_poses!r}: expected 'drop' or 'refuse'")


@dataclass(frozen=True)
class Ros2Mapping:
    """Topic and frame names of a ROS 2 flight (rosbag2 MCAP): the demo stage's parameters of the same names."""

    ros_image_topic: str = "/camera/color/image_raw/compressed"
    """ROS 2 flight (rosbag2 MCAP): topic of the images, sensor_msgs/msg/CompressedImage (jpeg, png) or Image
    (rgb8, bgr8, mono8); their header.frame_id is the camera's optical frame."""
    ros_camera_info_topic: str = "/camera/color/camera_info"
    """ROS 2 flight: topic of the sensor_msgs/msg/CameraInfo (plumb_bob, or rational_polynomial with k3..k6 = 0)."""
    ros_estimator_topic: str = "/odom"
    """ROS 2 flight: topic of the estimator, nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped."""
    ros_expert_topic: str = "/tubenerf/expert_step"
    """ROS 2 flight: topic of the expert's steps, tubenerf_msgs/msg/ExpertStep (tubenerf_flow/ros2/tubenerf_msgs)."""
    ros_ground_truth_topic: str = "/ground_truth/odom"
    """ROS 2 flight: optional topic of the true body pose (Odometry or PoseStamped; simulation only); empty: none."""
    ros_body_frame: str = "base_link"
    """ROS 2 flight: the body frame (FLU, REP 103): the TF chain to the camera starts here; Odometry's child_frame_id."""
    ros_world_frame: str = "odom"
    """ROS 2 flight: the world frame (z up, REP 105) of the estimator's poses (their header.frame_id)."""

    def topics(self) -> Topics:
        """The ROS 2 profile's topic of each part (the TF tree's problems are named on /tf_static)."""
        return {"image": self.ros_image_topic, "calibration": self.ros_camera_info_topic, "tf": TF_TOPICS[0],
                "estimator": self.ros_estimator_topic, "ground_truth": self.ros_ground_truth_topic,
                "expert": self.ros_expert_topic}


_FIELD_PART = {"camera": "calibration", "T_BC": "tf", "image_t_s": "image", "images_jpeg": "image",
               "est_t_s": "estimator", "est_T_IB": "estimator", "gt_t_s": "ground_truth", "gt_T_IB": "ground_truth"}


def field_topic(field_name: str, topics: Topics = FOXGLOVE_TOPICS) -> str | None:
    """The topic a DemoLog field comes from (for a ``DemoLogValidationError``); the expert's by default,
    None for ``meta`` (the metadata record)."""
    return None if field_name == "meta" else topics[_FIELD_PART.get(field_name, "expert")]


def read_metadata(path: Path, metadata: dict[str, dict[str, str]]) -> dict[str, Any]:
    """``meta`` from the optional 'tubenerf' record of a file's ``metadata`` (record name -> its
    strings), after checking its version and layouts.

    Every key is optional; a record without ``contract_version`` is read as this reader's major.
    """
    from tubenerf_flow.frames import INPUT_NAMES, STATE_NAMES

    md = metadata.get(METADATA_NAME)
    if md is None:
        return {}
    fix = f"write the '{METADATA_NAME}' metadata record as in {CONTRACT_DOC}, or leave it out"
    major = CONTRACT_VERSION.split(".")[0]
    version = md.get("contract_version", CONTRACT_VERSION)
    if version.split(".")[0] != major or not version.partition(".")[2].isdigit():
        raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' has contract_version {version!r}, this reader reads "
                                       f"{major}.x (e.g. '{CONTRACT_VERSION}')", fix)
    for key, names in (("state_layout", STATE_NAMES), ("input_layout", INPUT_NAMES), ("o_bar_layout", STATE_NAMES)):
        if key in md and json_or_none(md[key]) != list(names):
            raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' has {key} {md[key]}, expected {list(names)}",
                               "reorder the logged vectors to the layouts of tubenerf_flow.frames")
    meta = json_or_none(md.get("meta", "{}"))
    if not isinstance(meta, dict):
        raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' key 'meta' is not a JSON object", fix)
    return meta


def json_or_none(s: str | bytes) -> Any:
    """The JSON value of ``s``, or None where it is not JSON."""
    try:
        return json.loads(s)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
