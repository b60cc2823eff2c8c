"""Read a ROS 2 flight (a rosbag2 MCAP file: ``ros2msg`` schemas, ``cdr`` messages) as a :class:`DemoLog`.

A robot on ROS 2 records with ``ros2 bag record -s mcap``. Each channel then embeds its message
definition as text (the type's ``.msg`` with every dependency appended as a
``====…\\nMSG: pkg/Type`` block), and ``mcap_ros2`` decodes ``cdr`` from that text, with no ROS
installation. The ROS 2 profile of the contract (README, "Bring your own flight"):

- images: ``sensor_msgs/msg/CompressedImage`` (jpeg, kept byte for byte; png, re-encoded as JPEG)
  or ``sensor_msgs/msg/Image`` (rgb8, bgr8, mono8, encoded as JPEG), on ``Ros2Mapping.ros_image_topic``;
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

:func:`scan` decodes every mapped topic and collects *every* problem (``ros2_msgs`` converts one
message at a time); ``accept`` judges the scan.
"""
from __future__ import annotations

import struct
from typing import Any, Callable

import numpy as np
from mcap.exceptions import McapError

from tubenerf_flow.frames import NX
from tubenerf_flow.logs import ros2_msgs as rm
from tubenerf_flow.logs.accept import Scan, moved
from tubenerf_flow.logs.container import Container
from tubenerf_flow.logs.contract import (CDR_ENCODING, ROS2, ROS2_SCHEMA_ENCODING, TF_TOPICS, DemoReadConfig,
                                         Ros2Mapping)
from tubenerf_flow.logs.demo_log import jpeg_size

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
TF_TYPES = ("tf2_msgs/msg/TFMessage",)
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")
EXPERT_TYPES = ("tubenerf_msgs/msg/ExpertStep",)
_FIX_PARAM = "or map the topic with -s demo.{param}=TOPIC"


def scan(c: Container, config: DemoReadConfig, mapping: Ros2Mapping | None = None) -> Scan:
    """Every mapped topic of a ROS 2 container decoded; every problem collected."""
    m = mapping or Ros2Mapping()
    s = Scan(ROS2, m.topics())

    def read(param: str, types: tuple[str, ...], required: bool, use: Callable[[str, _Decoded], Any]) -> None:
        topic = getattr(m, param)
        msgs = _decoded(s, c, topic, types, param, required)
        if msgs is None:
            return
        try:
            use(topic, msgs)
        except (AttributeError, TypeError) as e:  # a definition of the right name with other fields
            s.add(topic, f"its {msgs[0][1]} definition lacks what the contract reads ({e})",
                  f"record with the standard definition of {msgs[0][1]} (tubenerf_msgs from tubenerf_flow/ros2)")

    def poses(into: str) -> Callable[[str, _Decoded], None]:
        def use(topic: str, msgs: _Decoded) -> None:
            got = _read_poses(s, m, topic, msgs)
            if got is not None and into == "est":
                s.est_ns, s.est_T_IB, s.est_x, s.est_velocity = got
            elif got is not None:
                s.gt_ns, s.gt_T_IB = got[:2]
        return use

    read("ros_image_topic", IMAGE_TYPES, True, lambda topic, msgs: _read_images(s, topic, msgs))
    read("ros_camera_info_topic", CAMERA_INFO_TYPES, True, lambda topic, msgs: _read_camera_info(s, topic, msgs))
    tfs = [msg for topic in TF_TOPICS for msg in (_decoded(s, c, topic, TF_TYPES, "", required=False) or [])]
    try:
        _read_tf(s, m, tfs)
    except (AttributeError, TypeError) as e:
        s.add(TF_TOPICS[0], f"a TFMessage lacks what the contract reads ({e})", "record the standard tf2_msgs/msg/TFMessage")
    read("ros_estimator_topic", POSE_TYPES, True, poses("est"))
    if m.ros_ground_truth_topic or config.require_ground_truth:  # a topic the user named must be there; the default may not
        named = m.ros_ground_truth_topic not in ("", Ros2Mapping.ros_ground_truth_topic)
        read("ros_ground_truth_topic", POSE_TYPES, config.require_ground_truth or named, poses("gt"))
    read("ros_expert_topic", EXPERT_TYPES, True, lambda topic, msgs: _read_steps(s, topic, msgs))
    return s


_Decoded = list[tuple[int, str, Any]]  # (log time ns, schema name, decoded message)


def _decoded(s: Scan, c: Container, topic: str, types: tuple[str, ...], param: str, required: bool) -> _Decoded | None:
    """Every message on ``topic`` decoded from its embedded schema, in log-time order; None on a problem."""
    from mcap_ros2.decoder import DecoderFactory

    want = " or ".join(types)
    none = ", or set it empty for none" if param == "ros_ground_truth_topic" else ""  # the one optional mapped topic
    fix_topic = f"record {want} on {topic}" + (f" ({_FIX_PARAM.format(param=param)}{none})" if param else "")
    channels = [ch for ch in c.channels.values() if ch.topic == topic]
    decoders: dict[int, tuple[str, Callable]] = {}
    for ch in channels:
        schema = c.schemas.get(ch.schema_id)
        name = rm.type_name(schema.name) if schema is not None else ""
        if schema is None or ch.message_encoding != CDR_ENCODING or schema.encoding != ROS2_SCHEMA_ENCODING:
            found = "no schema" if schema is None else f"'{ch.message_encoding}' messages with a '{schema.encoding}' schema"
            s.add(topic, f"has {found}, expected cdr messages with a ros2msg schema", fix_topic)
            return None
        if name not in types:
            s.add(topic, f"carries {name}, expected {want}", fix_topic)
            return None
        try:
            decoders[ch.id] = (name, DecoderFactory().decoder_for(CDR_ENCODING, schema))
        except _DECODE_ERRORS as e:
            s.add(topic, f"its embedded {name} definition does not parse ({type(e).__name__}: {e})",
                     "record with rosbag2, which embeds the full definition with its dependencies")
            return None
    records = sorted(((m, ch_id) for ch_id in decoders for m in c.messages.get(ch_id, [])), key=lambda r: r[0].log_time)
    if not records:
        if required:
            s.add(topic, "is missing" if not channels else "has no messages", fix_topic + _of_type(c, types, topic))
        return None
    out: _Decoded = []
    for i, (m, ch_id) in enumerate(records):
        name, decode = decoders[ch_id]
        try:
            out.append((m.log_time, name, decode(m.data)))
        except _DECODE_ERRORS as e:
            s.add(topic, f"message {i} (log time {m.log_time / 1e9:.6f} s) does not decode as {name} "
                            f"({type(e).__name__}: {e})", "re-record the topic; the bag may be damaged")
            return None
    return out


def _of_type(c: Container, types: tuple[str, ...], topic: str) -> str:
    """``; the bag has TYPE on /a, /b``: where the bag carries the types wanted on a missing ``topic``."""
    on: dict[str, list[str]] = {}
    for ch in sorted(c.channels.values(), key=lambda ch: ch.topic):
        name = rm.type_name(c.schemas[ch.schema_id].name) if ch.schema_id in c.schemas else ""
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


def _stamps(s: Scan, topic: str, msgs: _Decoded) -> list[int] | None:
    """header.stamp of each message (``accept`` checks that they increase); None where one is negative."""
    try:
        return [rm.stamp_ns(msg) for _, _, msg in msgs]
    except ValueError as e:
        s.add(topic, f"a message has a negative stamp ({e})", "stamp messages with times ≥ 0 (ROS time)")
        return None


def _read_images(s: Scan, topic: str, msgs: _Decoded) -> None:
    t_ns = _stamps(s, topic, msgs)
    frames = {msg.header.frame_id for _, _, msg in msgs}
    if len(frames) != 1:
        s.add(topic, f"images carry {len(frames)} frame_ids ({', '.join(sorted(frames))})", "record one camera on the topic")
        return
    s.image_frame = frames.pop()
    if not s.image_frame.endswith("optical_frame"):
        s.notes.append(f"{topic}: frame_id '{s.image_frame}' is not named as an optical frame (REP 103: x right, "
                       "y down, z forward): the TF chain must end in the camera's optical frame")
    jpegs, sizes = [], []
    for i, (_, name, msg) in enumerate(msgs):
        try:
            jpeg, size = rm.compressed_jpeg(msg) if name.endswith("CompressedImage") else rm.raw_jpeg(msg)
        except ValueError as e:
            s.add(topic, f"message {i}: {e}", "publish jpeg or png CompressedImage, or Image in rgb8, bgr8 or mono8")
            return
        jpegs.append(jpeg)
        sizes.append(size)
    known = {size for size in sizes if size is not None}
    if len(known) > 1:
        s.add(topic, f"image sizes change within the flight ({', '.join(f'{w}x{h}' for w, h in sorted(known))})",
              "record the images at one resolution")
        return
    s.image_kind = msgs[0][1].split("/")[-1]
    s.image_size = known.pop() if known else jpeg_size(jpegs[0])
    s.images_jpeg, s.image_ns = jpegs, t_ns


def _read_camera_info(s: Scan, topic: str, msgs: _Decoded) -> None:
    cams = []
    for i, (_, _, msg) in enumerate(msgs):
        try:
            cams.append(rm.camera_from_info(msg))
        except rm.CameraInfoError as e:
            s.add(topic, f"message {i}: {e.problem}", e.fix)
            return
    if any(cam != cams[0] for cam in cams):
        s.add(topic, "the calibration changes mid-flight", "publish one fixed calibration (repeating it is fine)")
        return
    s.camera, s.distortion_model = cams[0], msgs[0][2].distortion_model
    s.camera_frame = msgs[0][2].header.frame_id


def _read_tf(s: Scan, m: Ros2Mapping, msgs: _Decoded) -> None:
    """T_BC from the TF tree: the chain from the body frame to the image's frame_id, composed link by link."""
    body, cam = m.ros_body_frame, s.image_frame or s.camera_frame
    if not cam:
        return  # no camera frame to reach: the image topic's problem is already reported
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}  # child -> [(parent, T_parent_child)] over the flight
    for _, _, msg in msgs:
        for tr in msg.transforms:
            try:
                T = rm.transform(tr.transform.translation, tr.transform.rotation)
            except ValueError as e:
                s.add(TF_TOPICS[0], f"{tr.header.frame_id}->{tr.child_frame_id}: {e}", "publish unit quaternions")
                return
            edges.setdefault(tr.child_frame_id, []).append((tr.header.frame_id, T))
    parents = rm.tf_parents(edges)
    chain = parents if isinstance(parents, str) else rm.tf_chain(parents, body, cam)
    if isinstance(chain, str):
        s.add(TF_TOPICS[0], chain, "publish the missing link on /tf_static (e.g. with static_transform_publisher), "
                                   "or name the body frame with -s demo.ros_body_frame=FRAME")
        return
    links = []
    for a, b in zip(chain, chain[1:]):
        down = parents.get(b) == a  # a is b's parent: the edge is T_ab; else b is a's parent: invert T_ba
        Ts = [T if down else np.linalg.inv(T) for _, T in edges[b if down else a]]
        if moved(Ts) is not None:
            s.add(TF_TOPICS[1], f"the camera chain's link {a}->{b} moves during the flight",
                  "mount the camera rigidly and publish its links on /tf_static")
            return
        links.append(Ts[0])
    T_BC = links[0]
    for T in links[1:]:
        T_BC = T_BC @ T
    s.tf_chain, s.T_BC = chain, T_BC


def _read_poses(s: Scan, m: Ros2Mapping, topic: str, msgs: _Decoded):
    """-> (stamps ns, T_IB (K, 4, 4), states (K, 8), how the velocity was found), or None on a problem."""
    odometry = msgs[0][1] == "nav_msgs/msg/Odometry"
    frames = {msg.header.frame_id for _, _, msg in msgs}
    if frames != {m.ros_world_frame}:
        s.add(topic, f"poses are in frame {', '.join(sorted(frames))}, expected '{m.ros_world_frame}'",
              "publish body poses in the world frame (z up), or name it with -s demo.ros_world_frame=FRAME")
        return None
    if odometry and {msg.child_frame_id for _, _, msg in msgs} != {m.ros_body_frame}:
        found = ", ".join(sorted({repr(msg.child_frame_id) for _, _, msg in msgs}))
        s.add(topic, f"child_frame_id is {found}, expected '{m.ros_body_frame}' (the twist is in this frame)",
              "publish the body's odometry, or name the body frame with -s demo.ros_body_frame=FRAME")
        return None
    t_ns = _stamps(s, topic, msgs)
    if t_ns is None:
        return None
    try:
        poses = [msg.pose.pose if odometry else msg.pose for _, _, msg in msgs]
        T = np.stack([rm.transform(p.position, p.orientation) for p in poses])
    except ValueError as e:
        s.add(topic, str(e), "publish unit quaternions (x, y, z, w)")
        return None
    if odometry:
        v_body = np.array([[msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z]
                           for _, _, msg in msgs], dtype=float)
        return t_ns, T, rm.estimator_states(T, v_body=v_body), "odometry twist (child frame) rotated to world"
    if len(t_ns) < 2:
        s.add(topic, "has one pose: the velocity needs two", "record the estimator for the whole flight")
        return None
    return t_ns, T, rm.estimator_states(T, t_s=np.asarray(t_ns) / 1e9), "central differences of PoseStamped positions"


def _read_steps(s: Scan, topic: str, msgs: _Decoded) -> None:
    t_ns = _stamps(s, topic, msgs)
    rows = {len(msg.x_des) for _, _, msg in msgs}
    if len(rows) != 1 or min(rows) % NX or min(rows) == 0:
        s.add(topic, f"x_des has {sorted(rows)} values across steps, expected one fixed (N+1)·{NX}",
              f"log the N+1 reference rows of {NX}, row-major, at every step")
        return
    truth = {len(msg.x_true) for _, _, msg in msgs}
    if not truth <= {0, NX} or len(truth) > 1:
        s.add(topic, f"x_true has {sorted(truth)} values across steps", f"log {NX} on every step (simulation) or none")
        return
    if t_ns is None:
        return
    arr = {k: np.array([list(getattr(msg, k)) for _, _, msg in msgs], dtype=float) for k in ("o_bar", "u", "u_bar", "x_bar", "x_hat")}
    arr["x_des"] = np.array([list(msg.x_des) for _, _, msg in msgs], dtype=float).reshape(len(msgs), -1, NX)
    solve = np.array([msg.solve_ms for _, _, msg in msgs], dtype=float)
    arr["solve_ms"] = None if np.isnan(solve).all() else solve  # NaN on every step: not measured (optional)
    arr["x_true"] = np.array([list(msg.x_true) for _, _, msg in msgs], dtype=float) if truth == {NX} else None
    s.step_ns, s.steps = t_ns, arr
