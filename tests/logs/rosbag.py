"""ROS 2 recordings written the way rosbag2 writes them, with ``mcap_ros2``'s writer (no ROS installed).

Each channel embeds its type's standard ``.msg`` text with every dependency appended as a
``====…\\nMSG: pkg/Type`` block, as rosbag2's MCAP storage does. The message definitions below are
those of ROS 2 (comments dropped); ``tubenerf_msgs/msg/ExpertStep`` is read from the ROS 2 package
the project ships, so that file is what the tests decode.

:func:`write_ros2_bag` records one :class:`DemoLog` as a robot would: a RealSense-style camera
(images, CameraInfo in ``camera_color_optical_frame``), a 3-link TF chain
``base_link → camera_link → camera_color_frame → camera_color_optical_frame`` on ``/tf_static``
(REP 103: ``camera_link`` x forward, the optical frame x right, y down, z forward), ``odom →
base_link`` on ``/tf``, ``nav_msgs/Odometry`` with the twist in ``base_link``, the expert's steps,
and topics outside the contract (``/imu``, ``/chatter``). Hooks break it in one precise way.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer

from tubenerf_flow.logs.demo_log import DemoLog
from tubenerf_flow.logs.foxglove import quat_xyzw_from_rot

EXPERT_MSG = Path(__file__).resolve().parents[2] / "tubenerf_flow" / "ros2" / "tubenerf_msgs" / "msg" / "ExpertStep.msg"

MSGS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/String": "string data",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "Vector3  linear\nVector3  angular",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "nav_msgs/Odometry": ("std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
                          "geometry_msgs/TwistWithCovariance twist"),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "sensor_msgs/Image": ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
                          "uint32 step\nuint8[] data"),
    "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify",
    "sensor_msgs/CameraInfo": ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                               "float64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\n"
                               "uint32 binning_y\nRegionOfInterest roi"),
    "sensor_msgs/Imu": ("std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
                        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
                        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance"),
    "tubenerf_msgs/ExpertStep": EXPERT_MSG.read_text(),
}
DEPS: dict[str, list[str]] = {
    "std_msgs/Header": ["builtin_interfaces/Time"],
    "geometry_msgs/Pose": ["geometry_msgs/Point", "geometry_msgs/Quaternion"],
    "geometry_msgs/PoseStamped": ["std_msgs/Header", "geometry_msgs/Pose"],
    "geometry_msgs/PoseWithCovariance": ["geometry_msgs/Pose"],
    "geometry_msgs/Twist": ["geometry_msgs/Vector3"],
    "geometry_msgs/TwistWithCovariance": ["geometry_msgs/Twist"],
    "geometry_msgs/Transform": ["geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
    "geometry_msgs/TransformStamped": ["std_msgs/Header", "geometry_msgs/Transform"],
    "tf2_msgs/TFMessage": ["geometry_msgs/TransformStamped"],
    "nav_msgs/Odometry": ["std_msgs/Header", "geometry_msgs/PoseWithCovariance", "geometry_msgs/TwistWithCovariance"],
    "sensor_msgs/CompressedImage": ["std_msgs/Header"],
    "sensor_msgs/Image": ["std_msgs/Header"],
    "sensor_msgs/CameraInfo": ["std_msgs/Header", "sensor_msgs/RegionOfInterest"],
    "sensor_msgs/Imu": ["std_msgs/Header", "geometry_msgs/Quaternion", "geometry_msgs/Vector3"],
    "tubenerf_msgs/ExpertStep": ["std_msgs/Header"],
}
SEPARATOR = "=" * 80


def schema_text(short: str) -> str:
    """The type's definition with its dependencies, depth first, each once (rosbag2's layout)."""
    order: list[str] = []

    def visit(t: str) -> None:
        for d in DEPS.get(t, []):
            if d not in order:
                order.append(d)
                visit(d)

    visit(short)
    return MSGS[short] + "".join(f"\n{SEPARATOR}\nMSG: {d}\n{MSGS[d]}" for d in order)


OPTICAL_FROM_LINK = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""REP 103: R_link_optical (optical z = link x, optical x = −link y, optical y = −link z); as a
static_transform_publisher quaternion (x, y, z, w) = (−0.5, 0.5, −0.5, 0.5)."""
COLOR_IN_LINK_M = np.array([0.0, 0.015, 0.0])
"""The colour imager's offset in camera_link (a RealSense D435's is 15 mm to the left)."""


def tf_chain(T_BC: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """The 3 links whose composition is T_BC: base_link → camera_link (the mount) → camera_color_frame
    (the imager's offset) → camera_color_optical_frame (REP 103 rotation)."""
    T_color = np.eye(4)
    T_color[:3, 3] = COLOR_IN_LINK_M
    T_opt = np.eye(4)
    T_opt[:3, :3] = OPTICAL_FROM_LINK
    T_mount = T_BC @ np.linalg.inv(T_opt) @ np.linalg.inv(T_color)
    return [("base_link", "camera_link", T_mount), ("camera_link", "camera_color_frame", T_color),
            ("camera_color_frame", "camera_color_optical_frame", T_opt)]


Edit = Callable[[str, int, dict], "dict | None"]


def write_ros2_bag(path: Path, log: DemoLog, *, image: str = "compressed", estimator: str = "odometry",
                   links: list[tuple[str, str, np.ndarray]] | None = None, drop: tuple[str, ...] = (),
                   edit: Edit | None = None, metadata: bool = True, latency_ns: int = 2_000_000,
                   odom_child: str = "base_link", crcs: bool = True, data_crcs: bool = False) -> Path:
    """Record ``log`` as a rosbag2 MCAP. image: "compressed" (jpeg bytes as logged), "png" or "raw"
    (rgb8); estimator: "odometry" or "pose" (PoseStamped). links: the camera's TF chain (default
    :func:`tf_chain`). drop: topics left out. edit(topic, index, message) returns the message to
    write or None to leave it out. Log time = header stamp + ``latency_ns`` (rosbag2 receive time).
    odom_child: the child of ``odom`` on /tf (the estimator's pose of that frame). crcs: chunk and summary
    CRCs (mcap_ros2's default; rosbag2 writes no chunk CRC unless told ``noChunkCRC: false``); data_crcs:
    the data-section CRC, as rosbag2 writes with ``enableDataCRC: true`` (mcap_ros2's Writer has no such
    option, so its inner mcap Writer is replaced by one that has)."""
    msgs = _messages(log, image, estimator, links if links is not None else tf_chain(log.T_BC), odom_child)
    msgs.sort(key=lambda m: m[0])
    with open(path, "wb") as f:
        w = Writer(io.BytesIO() if data_crcs else f, enable_crcs=crcs)
        if data_crcs:
            w._writer = McapWriter(f, compression=CompressionType.ZSTD, enable_crcs=crcs, enable_data_crcs=True)
            w._writer.start(profile="ros2", library="tests/logs/rosbag.py")
        schemas: dict[str, Any] = {}
        counts: dict[str, int] = {}
        for t_ns, topic, short, msg in msgs:
            if topic in drop:
                continue
            i = counts[topic] = counts.get(topic, -1) + 1
            if edit is not None:
                msg = edit(topic, i, msg)
                if msg is None:
                    continue
            if short not in schemas:
                pkg, name = short.split("/")
                schemas[short] = w.register_msgdef(f"{pkg}/msg/{name}", schema_text(short))
            w.write_message(topic, schemas[short], msg, log_time=t_ns + latency_ns, sequence=i)
        if metadata:
            w.add_metadata("tubenerf", {"contract_version": "1.0", "meta": json.dumps(log.meta, sort_keys=True)})
        w.finish()
    return path


def _stamp(t_ns: int, frame_id: str) -> dict:
    return {"stamp": {"sec": int(t_ns) // 10**9, "nanosec": int(t_ns) % 10**9}, "frame_id": frame_id}


def _ns(t_s: np.ndarray) -> list[int]:
    return [int(v) for v in np.rint(np.asarray(t_s) * 1e9).astype(np.int64)]


def _pose(T: np.ndarray) -> dict:
    q = quat_xyzw_from_rot(T[:3, :3])
    return {"position": dict(zip("xyz", map(float, T[:3, 3]))), "orientation": dict(zip("xyzw", map(float, q)))}


def _transform(t_ns: int, parent: str, child: str, T: np.ndarray) -> dict:
    p = _pose(T)
    return {"header": _stamp(t_ns, parent), "child_frame_id": child,
            "transform": {"translation": p["position"], "rotation": p["orientation"]}}


def _image_msg(t_ns: int, jpeg: bytes, kind: str) -> tuple[str, dict]:
    header = _stamp(t_ns, "camera_color_optical_frame")
    if kind == "compressed":
        return "sensor_msgs/CompressedImage", {"header": header, "format": "jpeg", "data": jpeg}
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if kind == "png":
        return "sensor_msgs/CompressedImage", {"header": header, "format": "png", "data": cv2.imencode(".png", bgr)[1].tobytes()}
    h, w = bgr.shape[:2]
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    return "sensor_msgs/Image", {"header": header, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0,
                                 "step": 3 * w, "data": rgb.tobytes()}


def camera_info_msg(t_ns: int, log: DemoLog) -> dict:
    cam = log.camera
    k = [cam.fx, 0.0, cam.cx - 0.5, 0.0, cam.fy, cam.cy - 0.5, 0.0, 0.0, 1.0]
    return {"header": _stamp(t_ns, "camera_color_optical_frame"), "height": cam.height, "width": cam.width,
            "distortion_model": "plumb_bob", "d": [*map(float, cam.dist), 0.0], "k": k,
            "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "p": [k[0], 0, k[2], 0, 0, k[4], k[5], 0, 0, 0, 1.0, 0],
            "binning_x": 0, "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def _odometry(t_ns: int, T: np.ndarray, v_world: np.ndarray, frame: str = "odom") -> dict:
    v_body = T[:3, :3].T @ v_world  # nav_msgs/Odometry: the twist is in child_frame_id
    return {"header": _stamp(t_ns, frame), "child_frame_id": "base_link",
            "pose": {"pose": _pose(T), "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": dict(zip("xyz", map(float, v_body))), "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                      "covariance": [0.0] * 36}}


def _messages(log: DemoLog, image: str, estimator: str, links, odom_child: str) -> list[tuple[int, str, str, dict]]:
    out: list[tuple[int, str, str, dict]] = []
    img_ns, est_ns, step_ns = _ns(log.image_t_s), _ns(log.est_t_s), _ns(log.step_t_s)
    t0 = min(img_ns[0], est_ns[0], step_ns[0])
    out.append((t0, "/tf_static", "tf2_msgs/TFMessage", {"transforms": [_transform(t0, p, c, T) for p, c, T in links]}))
    for t, jpeg in zip(img_ns, log.images_jpeg):
        short, msg = _image_msg(t, jpeg, image)
        topic = "/camera/color/image_raw/compressed" if short.endswith("CompressedImage") else "/camera/color/image_raw"
        out.append((t, topic, short, msg))
        out.append((t, "/camera/color/camera_info", "sensor_msgs/CameraInfo", camera_info_msg(t, log)))
    v_est = log.x_hat[:, 3:6] if len(est_ns) == log.n_steps else np.gradient(log.est_T_IB[:, :3, 3], log.est_t_s, axis=0)
    for t, T, v in zip(est_ns, log.est_T_IB, v_est):
        if estimator == "odometry":
            out.append((t, "/odom", "nav_msgs/Odometry", _odometry(t, T, v)))
        else:
            out.append((t, "/pose", "geometry_msgs/PoseStamped", {"header": _stamp(t, "odom"), "pose": _pose(T)}))
        out.append((t, "/tf", "tf2_msgs/TFMessage", {"transforms": [_transform(t, "odom", odom_child, T)]}))
        out.append((t, "/imu", "sensor_msgs/Imu", {"header": _stamp(t, "imu_link"), "orientation": {"w": 1.0},
                                                   "linear_acceleration": {"z": 9.81}}))
    if log.gt_t_s is not None:
        for t, T in zip(_ns(log.gt_t_s), log.gt_T_IB):
            out.append((t, "/ground_truth/odom", "nav_msgs/Odometry", _odometry(t, T, np.zeros(3))))
    for i, t in enumerate(step_ns):
        out.append((t, "/tubenerf/expert_step", "tubenerf_msgs/ExpertStep", {
            "header": _stamp(t, "odom"), "step": i, "o_bar": log.o_bar[i].tolist(), "u": log.u[i].tolist(),
            "u_bar": log.u_bar[i].tolist(), "x_bar": log.x_bar[i].tolist(), "x_des": log.x_des[i].ravel().tolist(),
            "x_hat": log.x_hat[i].tolist(), "x_true": [] if log.x_true is None else log.x_true[i].tolist(),
            "solve_ms": float("nan") if log.solve_ms is None else float(log.solve_ms[i])}))
    out.append((t0, "/chatter", "std_msgs/String", {"data": "a topic outside the contract"}))
    return out
