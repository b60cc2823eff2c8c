"""Read a ROS 2 flight (a rosbag2 MCAP file: ``ros2msg`` schemas, ``cdr`` messages) as a :class:`DemoLog`.

A robot on ROS 2 records with ``ros2 bag record -s mcap``. Each channel then embeds its message
definition as text (the type's ``.msg`` with every dependency appended as a
``====…\\nMSG: pkg/Type`` block), and ``mcap_ros2`` decodes ``cdr`` from that text, with no ROS
installation. The ROS 2 profile of the contract (README, "Bring your own flight"):

- images: ``sensor_msgs/msg/CompressedImage`` (jpeg, kept byte for byte; png, re-encoded as JPEG)
  or ``sensor_msgs/msg/Image`` (rgb8, bgr8, mono8, encoded as JPEG), on ``Ros2Mapping.image_topic``;
- calibration: ``sensor_msgs/msg/CameraInfo`` of the image's ``header.frame_id``: ``plumb_bob`` with
  k3 = 0, or ``rational_polynomial`` with k3..k6 = 0 (both are the OPENCV model k1, k2, p1, p2);
- extrinsic: ``tf2_msgs/msg/TFMessage`` on ``/tf_static`` and ``/tf``; T_BC is the chain from the
  body frame to the image's ``header.frame_id`` (an optical frame, REP 103: x right, y down,
  z forward, the project's camera frame), composed over however many links;
- estimator: ``nav_msgs/msg/Odometry`` (pose in ``header.frame_id`` = the world frame, twist in
  ``child_frame_id`` = the body frame, rotated into the world frame here) or
  ``geometry_msgs/msg/PoseStamped`` (velocity by central differences of the positions);
- expert: ``tubenerf_msgs/msg/ExpertStep`` (shipped as a ROS 2 package, ``tubenerf_flow/ros2``);
- times: every message's ``header.stamp``; the log time (rosbag2's receive time) only orders the
  messages. Per topic the stamps strictly increase in log-time order, and they share one clock.

:func:`scan_ros2` checks every topic and collects *every* problem (``inspect`` prints them);
:func:`read_ros2_demo` builds the DemoLog, or raises :class:`DemoLogError` for the first problem.
"""

from __future__ import annotations

import shlex
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Schema

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import NX, rpy_from_rot
from tubenerf_flow.logs.contract import DemoLogError, read_metadata, time_s
from tubenerf_flow.logs.demo_log import JPEG_SOI, DemoLog, DemoLogValidationError, encode_jpeg
from tubenerf_flow.logs.foxglove import PIXEL_CENTRE_OFFSET, QUATERNION_NORM_TOL, rot_from_quat_xyzw

ROS2_SCHEMA_ENCODING = "ros2msg"
CDR_ENCODING = "cdr"
TF_TOPICS = ("/tf_static", "/tf")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
REENCODE_JPEG_QUALITY = 95
"""JPEG quality of images that arrive raw or as png (jpeg images are kept as they are)."""
STATIC_TF_TOL = 1e-9
"""Largest change of a camera-chain transform over the flight before it counts as moving."""

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
TF_TYPES = ("tf2_msgs/msg/TFMessage",)
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")
EXPERT_TYPES = ("tubenerf_msgs/msg/ExpertStep",)
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}
ZERO_HIGH_ORDER = {"plumb_bob": 5, "rational_polynomial": 8}
"""Accepted distortion models -> their number of coefficients; k3 (and k4..k6) must be 0."""
_FIX_PARAM = "or map the topic with -s demo.{param}=TOPIC"


@dataclass(frozen=True)
class Ros2Mapping:
    """Topic and frame names of a ROS 2 flight (the demo stage's ``ros_*`` parameters)."""

    image_topic: str = "/camera/color/image_raw/compressed"
    camera_info_topic: str = "/camera/color/camera_info"
    estimator_topic: str = "/odom"
    expert_topic: str = "/tubenerf/expert_step"
    ground_truth_topic: str = "/ground_truth/odom"
    body_frame: str = "base_link"
    world_frame: str = "odom"


@dataclass(frozen=True)
class Problem:
    """One way the flight breaks the contract: where (``topic``, None for the whole file), what, and the fix."""

    topic: str | None
    problem: str
    fix: str

    def line(self) -> str:
        return f"{'topic ' + self.topic + ': ' if self.topic else ''}{self.problem}: {self.fix}"


@dataclass
class Ros2Scan:
    """Everything :func:`scan_ros2` found; a part is None when its topic could not be read."""

    mapping: Ros2Mapping
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """Facts worth a look that do not make the file unusable (e.g. a camera frame not named optical)."""
    image_ns: list[int] | None = None
    images_jpeg: list[bytes] | None = None
    image_kind: str = ""
    image_size: tuple[int, int] | None = None
    image_frame: str = ""
    camera: Camera | None = None
    distortion_model: str = ""
    camera_frame: str = ""
    tf_chain: list[str] | None = None
    T_BC: np.ndarray | None = None
    est_ns: list[int] | None = None
    est_T_IB: np.ndarray | None = None
    est_x: np.ndarray | None = None
    """(K, 8) the estimator in the state layout (see :func:`estimator_states`)."""
    est_velocity: str = ""
    gt_ns: list[int] | None = None
    gt_T_IB: np.ndarray | None = None
    step_ns: list[int] | None = None
    steps: dict[str, np.ndarray | None] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    log: DemoLog | None = None
    """The validated DemoLog, when there is no problem."""

    def add(self, topic: str | None, problem: str, fix: str) -> None:
        self.problems.append(Problem(topic, problem, fix))


def is_ros2_container(channels: list[Channel], schemas: dict[int, Schema]) -> bool:
    """True when the file is a ROS 2 recording: any channel in ``cdr`` with a ``ros2msg`` schema."""
    for ch in channels:
        schema = schemas.get(ch.schema_id)
        if ch.message_encoding == CDR_ENCODING and schema is not None and schema.encoding == ROS2_SCHEMA_ENCODING:
            return True
    return False


def read_ros2_demo(path: Path, container: Any, config: Any, mapping: Ros2Mapping | None = None) -> DemoLog:
    """The DemoLog of a CRC-checked ROS 2 container (``mcap_io._read_container``), validated.

    Raises DemoLogError for the first problem, saying how many more ``tubenerf-flow inspect`` lists.
    """
    scan = scan_ros2(path, container, config, mapping or Ros2Mapping())
    if scan.problems:
        first, more = scan.problems[0], len(scan.problems) - 1
        inspect = f"tubenerf-flow inspect {shlex.quote(str(path))}{config.inspect_args}"  # the same settings: the same problems
        extra = f" ({more} more problem{'s' * (more > 1)}: {inspect} lists them all)" if more else ""
        raise DemoLogError(path, first.topic, first.problem, first.fix + extra)
    assert scan.log is not None
    return scan.log


# === the scan ==================================================================================
def scan_ros2(path: Path, c: Any, config: Any, mapping: Ros2Mapping) -> Ros2Scan:
    """Check every topic of a ROS 2 container against the contract; collect every problem."""
    scan = Ros2Scan(mapping)
    m = mapping

    def read(topic: str, types: tuple[str, ...], param: str, required: bool, use: Callable[[_Decoded], Any]) -> None:
        msgs = _decoded(scan, c, topic, types, param, required)
        if msgs is None:
            return
        try:
            use(msgs)
        except (AttributeError, TypeError) as e:  # a definition of the right name with other fields
            scan.add(topic, f"its {msgs[0][1]} definition lacks what the contract reads ({e})",
                     f"record with the standard definition of {msgs[0][1]} (tubenerf_msgs from tubenerf_flow/ros2)")

    def poses(topic: str, into: str) -> Callable[[_Decoded], None]:
        def use(msgs: _Decoded) -> None:
            got = _read_poses(scan, topic, msgs)
            if got is not None and into == "est":
                scan.est_ns, scan.est_T_IB, scan.est_x, scan.est_velocity = got
            elif got is not None:
                scan.gt_ns, scan.gt_T_IB = got[:2]
        return use

    read(m.image_topic, IMAGE_TYPES, "ros_image_topic", True, lambda msgs: _read_images(scan, msgs))
    read(m.camera_info_topic, CAMERA_INFO_TYPES, "ros_camera_info_topic", True, lambda msgs: _read_camera_info(scan, msgs))
    tfs = [msg for topic in TF_TOPICS for msg in (_decoded(scan, c, topic, TF_TYPES, "", required=False) or [])]
    try:
        _read_tf(scan, tfs)
    except (AttributeError, TypeError) as e:
        scan.add("/tf_static", f"a TFMessage lacks what the contract reads ({e})", "record the standard tf2_msgs/msg/TFMessage")
    read(m.estimator_topic, POSE_TYPES, "ros_estimator_topic", True, poses(m.estimator_topic, "est"))
    if m.ground_truth_topic or config.require_ground_truth:  # a topic the user named must be there; the default may not
        named = m.ground_truth_topic not in ("", Ros2Mapping.ground_truth_topic)
        read(m.ground_truth_topic, POSE_TYPES, "ros_ground_truth_topic", config.require_ground_truth or named,
             poses(m.ground_truth_topic, "gt"))
    read(m.expert_topic, EXPERT_TYPES, "ros_expert_topic", True, lambda msgs: _read_steps(scan, msgs))
    _check_together(scan, config)
    _read_meta(scan, path, c)
    if not scan.problems:
        _build_log(scan)
    return scan


_Decoded = list[tuple[int, str, Any]]  # (log time ns, schema name, decoded message)


def _decoded(scan: Ros2Scan, c: Any, topic: str, types: tuple[str, ...], param: str, required: bool) -> _Decoded | None:
    """Every message on ``topic`` decoded from its embedded schema, in log-time order; None on a problem."""
    from mcap_ros2.decoder import DecoderFactory

    want = " or ".join(types)
    none = ", or set it empty for none" if param == "ros_ground_truth_topic" else ""  # the one optional mapped topic
    fix_topic = f"record {want} on {topic}" + (f" ({_FIX_PARAM.format(param=param)}{none})" if param else "")
    channels = [ch for ch in c.channels.values() if ch.topic == topic]
    decoders: dict[int, tuple[str, Callable]] = {}
    for ch in channels:
        schema = c.schemas.get(ch.schema_id)
        name = _type_name(schema.name) if schema is not None else ""
        if schema is None or ch.message_encoding != CDR_ENCODING or schema.encoding != ROS2_SCHEMA_ENCODING:
            found = "no schema" if schema is None else f"'{ch.message_encoding}' messages with a '{schema.encoding}' schema"
            scan.add(topic, f"has {found}, expected cdr messages with a ros2msg schema", fix_topic)
            return None
        if name not in types:
            scan.add(topic, f"carries {name}, expected {want}", fix_topic)
            return None
        try:
            decoders[ch.id] = (name, DecoderFactory().decoder_for(CDR_ENCODING, schema))
        except _DECODE_ERRORS as e:
            scan.add(topic, f"its embedded {name} definition does not parse ({type(e).__name__}: {e})",
                     "record with rosbag2, which embeds the full definition with its dependencies")
            return None
    records = sorted(((m, ch_id) for ch_id in decoders for m in c.messages.get(ch_id, [])), key=lambda r: r[0].log_time)
    if not records:
        if required:
            scan.add(topic, "is missing" if not channels else "has no messages", fix_topic + _of_type(c, types, topic))
        return None
    out: _Decoded = []
    for i, (m, ch_id) in enumerate(records):
        name, decode = decoders[ch_id]
        try:
            out.append((m.log_time, name, decode(m.data)))
        except _DECODE_ERRORS as e:
            scan.add(topic, f"message {i} (log time {m.log_time / 1e9:.6f} s) does not decode as {name} "
                            f"({type(e).__name__}: {e})", "re-record the topic; the bag may be damaged")
            return None
    return out


def _of_type(c: Any, types: tuple[str, ...], topic: str) -> str:
    """``; the bag has TYPE on /a, /b``: where the bag carries the types wanted on a missing ``topic``."""
    on: dict[str, list[str]] = {}
    for ch in sorted(c.channels.values(), key=lambda ch: ch.topic):
        name = _type_name(c.schemas[ch.schema_id].name) if ch.schema_id in c.schemas else ""
        if name in types and ch.topic != topic and c.messages.get(ch.id):
            on.setdefault(name, []).append(ch.topic)
    if not on:
        return f"; the bag has no {' or '.join(types)} topic"
    return "; the bag has " + "; ".join(f"{name} on {', '.join(topics)}" for name, topics in on.items())


def _decode_errors() -> tuple[type[BaseException], ...]:
    from mcap_ros2._vendor.rosidl_adapter.parser import InvalidSpecification, InvalidValue

    return (McapError, ValueError, struct.error, IndexError, KeyError, TypeError, NotImplementedError,
            UnicodeDecodeError, InvalidSpecification, InvalidValue, AttributeError)


_DECODE_ERRORS = _decode_errors()


def _type_name(name: str) -> str:
    """``sensor_msgs/CompressedImage`` -> ``sensor_msgs/msg/CompressedImage`` (rosbag2 writes the long form)."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _stamp_ns(msg: Any) -> int:
    s = msg.header.stamp
    if s.sec < 0:
        raise ValueError(f"header.stamp.sec is {s.sec}")
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _stamps(scan: Ros2Scan, topic: str, msgs: _Decoded) -> list[int] | None:
    """header.stamp of each message, checked: ≥ 0 and strictly increasing in log-time order."""
    try:
        t = [_stamp_ns(msg) for _, _, msg in msgs]
    except ValueError as e:
        scan.add(topic, f"a message has a negative stamp ({e})", "stamp messages with times ≥ 0 (ROS time)")
        return None
    for i in range(1, len(t)):
        if t[i] <= t[i - 1]:
            scan.add(topic, f"header stamps do not strictly increase in log-time order: message {i - 1} at "
                            f"{t[i - 1] / 1e9:.9f} s, message {i} at {t[i] / 1e9:.9f} s",
                     "stamp each message once, from one clock (use_sim_time on every node or on none)")
            return None
    return t


# --- images --------------------------------------------------------------------------------------
def _read_images(scan: Ros2Scan, msgs: _Decoded) -> None:
    topic = scan.mapping.image_topic
    t_ns = _stamps(scan, topic, msgs)
    frames = {msg.header.frame_id for _, _, msg in msgs}
    if len(frames) != 1:
        scan.add(topic, f"images carry {len(frames)} frame_ids ({', '.join(sorted(frames))})", "record one camera on the topic")
        return
    scan.image_frame = frames.pop()
    if not scan.image_frame.endswith("optical_frame"):
        scan.notes.append(f"{topic}: frame_id '{scan.image_frame}' is not named as an optical frame (REP 103: x right, "
                          "y down, z forward): the TF chain must end in the camera's optical frame")
    jpegs, sizes = [], []
    for i, (_, name, msg) in enumerate(msgs):
        try:
            jpeg, size = _compressed_jpeg(msg) if name.endswith("CompressedImage") else _raw_jpeg(msg)
        except ValueError as e:
            scan.add(topic, f"message {i}: {e}", "publish jpeg or png CompressedImage, or Image in rgb8, bgr8 or mono8")
            return
        jpegs.append(jpeg)
        sizes.append(size)
    known = {s for s in sizes if s is not None}
    if len(known) > 1:
        scan.add(topic, f"image sizes change within the flight ({', '.join(f'{w}x{h}' for w, h in sorted(known))})",
                 "record the images at one resolution")
        return
    scan.image_kind = msgs[0][1].split("/")[-1]
    scan.image_size = known.pop() if known else _jpeg_size(jpegs[0])
    scan.images_jpeg = jpegs
    scan.image_ns = t_ns


def _compressed_jpeg(msg: Any) -> tuple[bytes, tuple[int, int] | None]:
    """(JPEG bytes, size if known without decoding); png is decoded and re-encoded."""
    data = bytes(msg.data)
    if data.startswith(JPEG_SOI):
        return data, None
    if data.startswith(PNG_MAGIC):
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError("its png data does not decode")
        return encode_jpeg(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), REENCODE_JPEG_QUALITY), (img.shape[1], img.shape[0])
    raise ValueError(f"format '{msg.format}' with data that is neither jpeg nor png")


def _raw_jpeg(msg: Any) -> tuple[bytes, tuple[int, int]]:
    enc = msg.encoding
    if enc not in RAW_ENCODINGS:
        raise ValueError(f"encoding '{enc}' is not supported (accepted: {', '.join(RAW_ENCODINGS)})")
    ch, w, h, step = RAW_ENCODINGS[enc], int(msg.width), int(msg.height), int(msg.step)
    data = bytes(msg.data)
    if w <= 0 or h <= 0 or step < w * ch or len(data) < step * h:
        raise ValueError(f"{w}x{h} {enc} with step {step} needs {step * h} bytes, the message has {len(data)}")
    img = np.frombuffer(data, np.uint8, count=step * h).reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    rgb = np.repeat(img, 3, axis=2) if ch == 1 else (img[:, :, ::-1] if enc == "bgr8" else img)
    return encode_jpeg(np.ascontiguousarray(rgb), REENCODE_JPEG_QUALITY), (w, h)


def _jpeg_size(jpeg: bytes) -> tuple[int, int] | None:
    from tubenerf_flow.logs.demo_log import decode_jpeg

    try:
        h, w = decode_jpeg(jpeg).shape[:2]
    except ValueError:
        return None
    return w, h


# --- calibration ---------------------------------------------------------------------------------
class CameraInfoError(ValueError):
    """A CameraInfo this project cannot use: ``problem`` and ``fix``."""

    def __init__(self, problem: str, fix: str = "publish the calibration of the images as logged"):
        self.problem, self.fix = problem, fix
        super().__init__(f"{problem}: {fix}")


def _read_camera_info(scan: Ros2Scan, msgs: _Decoded) -> None:
    topic = scan.mapping.camera_info_topic
    cams = []
    for i, (_, _, msg) in enumerate(msgs):
        try:
            cams.append(camera_from_info(msg))
        except CameraInfoError as e:
            scan.add(topic, f"message {i}: {e.problem}", e.fix)
            return
    if any(cam != cams[0] for cam in cams):
        scan.add(topic, "the calibration changes mid-flight", "publish one fixed calibration (repeating it is fine)")
        return
    scan.camera, scan.distortion_model = cams[0], msgs[0][2].distortion_model
    scan.camera_frame = msgs[0][2].header.frame_id


_ACCEPTED_MODELS = "plumb_bob (k1, k2, p1, p2, k3 = 0) and rational_polynomial (k1, k2, p1, p2, k3..k6 = 0)"


def camera_from_info(msg: Any) -> Camera:
    """A ``sensor_msgs/msg/CameraInfo`` as the OPENCV :class:`Camera` (pixel centres at +0.5).

    Raises CameraInfoError naming the field, and for a distortion model that is not OPENCV: other
    models, or k3..k6 ≠ 0, would need a camera model the COLMAP and NeRF stages do not use.
    """
    model, d = msg.distortion_model, [float(v) for v in msg.d]
    recalibrate = f"recalibrate with the OPENCV model: {_ACCEPTED_MODELS}"
    if model == "" and not any(d):
        d = [0.0] * 5
    elif model not in ZERO_HIGH_ORDER:
        raise CameraInfoError(f"distortion_model '{model}' is not supported (accepted: {_ACCEPTED_MODELS})", recalibrate)
    elif len(d) != ZERO_HIGH_ORDER[model] and not (model == "plumb_bob" and len(d) == 4):
        raise CameraInfoError(f"{model} has {len(d)} coefficients in d, expected {ZERO_HIGH_ORDER[model]}")
    if any(d[4:]):
        raise CameraInfoError(f"{model} has k3..k6 = {d[4:]}: the OPENCV model has none", recalibrate + ", those fixed to 0")
    w, h = int(msg.width), int(msg.height)
    if w <= 0 or h <= 0:
        raise CameraInfoError(f"width and height are {w}x{h}: both must be positive")
    if max(int(msg.binning_x), 1) != 1 or max(int(msg.binning_y), 1) != 1:
        raise CameraInfoError(f"binning is {msg.binning_x}x{msg.binning_y}", "publish the calibration of the binned images instead")
    k = [float(v) for v in msg.k]
    if k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise CameraInfoError(f"k is {k}: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew)")
    if k[0] <= 0 or k[4] <= 0:
        raise CameraInfoError(f"k has fx = {k[0]!r}, fy = {k[4]!r}: focal lengths must be positive")
    return Camera(w, h, k[0], k[4], k[2] + PIXEL_CENTRE_OFFSET, k[5] + PIXEL_CENTRE_OFFSET, tuple(d[:4]))


# --- TF ------------------------------------------------------------------------------------------
def _read_tf(scan: Ros2Scan, msgs: _Decoded) -> None:
    """T_BC from the TF tree: the chain from the body frame to the image's frame_id, composed link by link."""
    body, cam = scan.mapping.body_frame, scan.image_frame or scan.camera_frame
    if not cam:
        return  # no camera frame to reach: the image topic's problem is already reported
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}  # child -> [(parent, T_parent_child)] over the flight
    for _, _, msg in msgs:
        for tr in msg.transforms:
            try:
                T = _transform(tr.transform.translation, tr.transform.rotation)
            except ValueError as e:
                scan.add("/tf_static", f"{tr.header.frame_id}->{tr.child_frame_id}: {e}", "publish unit quaternions")
                return
            edges.setdefault(tr.child_frame_id, []).append((tr.header.frame_id, T))
    parents = _parents(edges)
    chain = parents if isinstance(parents, str) else _chain(parents, body, cam)
    if isinstance(chain, str):
        scan.add("/tf_static", chain, "publish the missing link on /tf_static (e.g. with static_transform_publisher), "
                                      "or name the body frame with -s demo.ros_body_frame=FRAME")
        return
    links = []
    for a, b in zip(chain, chain[1:]):
        down = parents.get(b) == a  # a is b's parent: the edge is T_ab; else b is a's parent: invert T_ba
        Ts = [T if down else np.linalg.inv(T) for _, T in edges[b if down else a]]
        if max(float(np.abs(T - Ts[0]).max()) for T in Ts) > STATIC_TF_TOL:
            scan.add("/tf", f"the camera chain's link {a}->{b} moves during the flight",
                     "mount the camera rigidly and publish its links on /tf_static")
            return
        links.append(Ts[0])
    T_BC = links[0]
    for T in links[1:]:
        T_BC = T_BC @ T
    scan.tf_chain, scan.T_BC = chain, T_BC


def _parents(edges: dict[str, list[tuple[str, np.ndarray]]]) -> dict[str, str] | str:
    """child -> parent, or what breaks the tree."""
    parents: dict[str, str] = {}
    for child, seen in edges.items():
        names = {p for p, _ in seen}
        if len(names) > 1:
            return f"frame '{child}' has {len(names)} parents ({', '.join(sorted(names))}): TF needs a tree"
        parents[child] = names.pop()
    return parents


def _chain(parents: dict[str, str], body: str, cam: str) -> list[str] | str:
    """Frames from ``body`` to ``cam`` through their lowest common ancestor, or why there is no chain."""

    def up(frame: str) -> list[str]:
        path = [frame]
        while path[-1] in parents and parents[path[-1]] not in path:
            path.append(parents[path[-1]])
        return path

    up_cam, up_body = up(cam), up(body)
    common = next((f for f in up_body if f in up_cam), None)
    if common is None:
        return (f"no TF chain from '{body}' to the camera frame '{cam}': the camera's chain "
                f"{' <- '.join(up_cam)} ends without reaching '{body}' (whose chain is {' <- '.join(up_body)})")
    return up_body[: up_body.index(common) + 1] + up_cam[: up_cam.index(common)][::-1]


def _transform(t: Any, q: Any) -> np.ndarray:
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise ValueError(f"quaternion has norm {norm:.6g}, expected 1")
    T = np.eye(4)
    T[:3, :3] = rot_from_quat_xyzw(quat)
    T[:3, 3] = [t.x, t.y, t.z]
    return T


# --- estimator -----------------------------------------------------------------------------------
def _read_poses(scan: Ros2Scan, topic: str, msgs: _Decoded):
    """-> (stamps ns, T_IB (K, 4, 4), states (K, 8), how the velocity was found), or None on a problem."""
    m, odometry = scan.mapping, msgs[0][1] == "nav_msgs/msg/Odometry"
    frames = {msg.header.frame_id for _, _, msg in msgs}
    if frames != {m.world_frame}:
        scan.add(topic, f"poses are in frame {', '.join(sorted(frames))}, expected '{m.world_frame}'",
                 "publish body poses in the world frame (z up), or name it with -s demo.ros_world_frame=FRAME")
        return None
    if odometry and {msg.child_frame_id for _, _, msg in msgs} != {m.body_frame}:
        found = ", ".join(sorted({repr(msg.child_frame_id) for _, _, msg in msgs}))
        scan.add(topic, f"child_frame_id is {found}, expected '{m.body_frame}' (the twist is in this frame)",
                 "publish the body's odometry, or name the body frame with -s demo.ros_body_frame=FRAME")
        return None
    t_ns = _stamps(scan, topic, msgs)
    if t_ns is None:
        return None
    try:
        poses = [msg.pose.pose if odometry else msg.pose for _, _, msg in msgs]
        T = np.stack([_transform(p.position, p.orientation) for p in poses])
    except ValueError as e:
        scan.add(topic, str(e), "publish unit quaternions (x, y, z, w)")
        return None
    if odometry:
        v_body = np.array([[msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z]
                           for _, _, msg in msgs], dtype=float)
        return t_ns, T, estimator_states(T, v_body=v_body), "odometry twist (child frame) rotated to world"
    if len(t_ns) < 2:
        scan.add(topic, "has one pose: the velocity needs two", "record the estimator for the whole flight")
        return None
    return t_ns, T, estimator_states(T, t_s=np.asarray(t_ns) / 1e9), "central differences of PoseStamped positions"


def estimator_states(T_IB: np.ndarray, v_body: np.ndarray | None = None, t_s: np.ndarray | None = None) -> np.ndarray:
    """Estimator poses (K, 4, 4) -> states (K, 8) [p, v, roll, pitch] in the contract's layout.

    p: the pose's translation. v in the world frame: from a body-frame velocity ``v_body`` (K, 3)
    (nav_msgs/Odometry's twist is in child_frame_id) as v = R_IB v_body, or, without it, by
    central differences of p over ``t_s`` (K,) (one-sided at the ends). roll and pitch: of
    R_IB = Rz(yaw) Ry(pitch) Rx(roll); the yaw is dropped (the contract holds it at 0).
    """
    p = T_IB[:, :3, 3]
    v = np.einsum("kij,kj->ki", T_IB[:, :3, :3], v_body) if v_body is not None else np.gradient(p, t_s, axis=0)
    rp = np.array([rpy_from_rot(T[:3, :3])[:2] for T in T_IB])
    return np.concatenate([p, v, rp], axis=1)


def estimator_yaw_rad(T_IB: np.ndarray) -> np.ndarray:
    """(K,) yaw of each estimator pose, rad (the contract expects about 0)."""
    return np.array([rpy_from_rot(T[:3, :3])[2] for T in T_IB])


# --- expert --------------------------------------------------------------------------------------
def _read_steps(scan: Ros2Scan, msgs: _Decoded) -> None:
    topic = scan.mapping.expert_topic
    t_ns = _stamps(scan, topic, msgs)
    rows = {len(msg.x_des) for _, _, msg in msgs}
    if len(rows) != 1 or min(rows) % NX or min(rows) == 0:
        scan.add(topic, f"x_des has {sorted(rows)} values across steps, expected one fixed (N+1)·{NX}",
                 f"log the N+1 reference rows of {NX}, row-major, at every step")
        return
    truth = {len(msg.x_true) for _, _, msg in msgs}
    if not truth <= {0, NX} or len(truth) > 1:
        scan.add(topic, f"x_true has {sorted(truth)} values across steps", f"log {NX} on every step (simulation) or none")
        return
    if t_ns is None:
        return
    arr = {k: np.array([list(getattr(msg, k)) for _, _, msg in msgs], dtype=float) for k in ("o_bar", "u", "u_bar", "x_bar", "x_hat")}
    arr["x_des"] = np.array([list(msg.x_des) for _, _, msg in msgs], dtype=float).reshape(len(msgs), -1, NX)
    solve = np.array([msg.solve_ms for _, _, msg in msgs], dtype=float)
    arr["solve_ms"] = None if np.isnan(solve).all() else solve  # NaN on every step: not measured (optional)
    arr["x_true"] = np.array([list(msg.x_true) for _, _, msg in msgs], dtype=float) if truth == {NX} else None
    scan.step_ns, scan.steps = t_ns, arr


# --- across topics -------------------------------------------------------------------------------
def _check_together(scan: Ros2Scan, config: Any) -> None:
    m = scan.mapping
    if scan.camera is not None and scan.image_frame and scan.camera_frame != scan.image_frame:
        scan.add(m.camera_info_topic, f"frame_id is '{scan.camera_frame}' but the images' is '{scan.image_frame}'",
                 "publish the CameraInfo of the recorded image stream")
    if scan.camera is not None and scan.image_size is not None:
        w, h = scan.image_size
        if (w, h) != (scan.camera.width, scan.camera.height):
            scan.add(m.image_topic, f"images are {w}x{h} but {m.camera_info_topic} says {scan.camera.width}x{scan.camera.height}",
                     "record the CameraInfo of the images as logged (rescale K if the images were resized)")
    if scan.images_jpeg is not None and len(scan.images_jpeg) < config.min_images:
        scan.add(m.image_topic, f"has {len(scan.images_jpeg)} images, fewer than the minimum {config.min_images}",
                 f"record a longer flight, or lower {config.fix_prefix}min_images")
    if scan.step_ns is not None:
        if len(scan.step_ns) < config.min_steps:
            scan.add(m.expert_topic, f"has {len(scan.step_ns)} steps, fewer than the minimum {config.min_steps}",
                     f"record a longer flight, or lower {config.fix_prefix}min_steps")
        elif config.step_dt_s is not None:
            dt_s = float(np.median(np.diff(scan.step_ns))) / 1e9
            if abs(dt_s - config.step_dt_s) > config.step_dt_rel_tol * config.step_dt_s:
                scan.add(m.expert_topic, f"steps come every {dt_s:.4g} s (median) but the expert runs every "
                                         f"{config.step_dt_s:.4g} s", "publish one message per MPC step")
        for topic, t in ((m.image_topic, scan.image_ns), (m.estimator_topic, scan.est_ns)):
            if t and (t[-1] < scan.step_ns[0] or t[0] > scan.step_ns[-1]):
                scan.add(topic, f"header stamps span {t[0] / 1e9:.3f}..{t[-1] / 1e9:.3f} s, outside the expert steps' "
                                f"{scan.step_ns[0] / 1e9:.3f}..{scan.step_ns[-1] / 1e9:.3f} s: two clocks",
                         "stamp every topic from one clock (use_sim_time on every node or on none)")


def _read_meta(scan: Ros2Scan, path: Path, c: Any) -> None:
    """The optional 'tubenerf' metadata record, read as on the Foxglove path."""
    try:
        scan.meta = read_metadata(path, c.metadata)
    except DemoLogError as e:
        scan.add(None, e.problem, e.fix)


def _build_log(scan: Ros2Scan) -> None:
    """The DemoLog of a scan without problems, checked by the same ``DemoLog.validate`` as the Foxglove path."""
    log = DemoLog(
        camera=scan.camera, T_BC=scan.T_BC, image_t_s=time_s(scan.image_ns), images_jpeg=scan.images_jpeg,
        est_t_s=time_s(scan.est_ns), est_T_IB=scan.est_T_IB, step_t_s=time_s(scan.step_ns), **scan.steps,
        gt_t_s=None if scan.gt_ns is None else time_s(scan.gt_ns), gt_T_IB=scan.gt_T_IB, meta=scan.meta,
    )
    try:
        log.validate()
    except DemoLogValidationError as e:
        scan.add(field_topic(scan.mapping, e.field), f"inconsistent content ({e})",
                 "the file must follow the ROS 2 profile of the contract in README 'Bring your own flight'")
        return
    scan.log = log


def field_topic(mapping: Ros2Mapping, field_name: str) -> str | None:
    """The topic a DemoLog field comes from (for a DemoLogValidationError)."""
    return {"T_BC": "/tf_static", "image_t_s": mapping.image_topic, "images_jpeg": mapping.image_topic,
            "est_t_s": mapping.estimator_topic, "est_T_IB": mapping.estimator_topic, "gt_t_s": mapping.ground_truth_topic,
            "gt_T_IB": mapping.ground_truth_topic}.get(field_name, mapping.expert_topic)


