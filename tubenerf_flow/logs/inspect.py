"""Check a flight against the import contract without running anything (``tubenerf-flow inspect``).

:func:`inspect_flight` reads a Foxglove-JSON MCAP or a ROS 2 bag the way the ``demo`` stage would,
and reports what it found (topics, counts, rates, image size, calibration, TF chain, time span)
and *every* problem it can find, each with its fix, instead of stopping at the first. The file is
usable exactly when ``read_demo_mcap`` accepts it: a problem found by neither list is taken from
the importer itself, so ``usable`` never disagrees with a run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubenerf_flow.logs import foxglove as fx
from tubenerf_flow.logs import mcap_io as io
from tubenerf_flow.logs import ros2
from tubenerf_flow.logs.ros2 import Problem, Ros2Mapping

ROS2, FOXGLOVE = "ros2", "foxglove-json"
YAW_NOTE_DEG = 10.0
"""An estimator yaw beyond this is noted (not refused): the contract's state holds yaw at 0."""


@dataclass
class FlightReport:
    """What ``inspect`` found; ``to_json`` and ``render`` give the same content."""

    path: str
    format: str = "unknown"
    topics: list[dict[str, Any]] = field(default_factory=list)
    images: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None
    tf_chain: dict[str, Any] | None = None
    estimator: dict[str, Any] | None = None
    expert: dict[str, Any] | None = None
    time_span_s: list[float] | None = None
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    texture: dict[str, Any] | None = None

    @property
    def usable(self) -> bool:
        return not self.problems

    def to_json(self) -> dict[str, Any]:
        return {"file": self.path, "format": self.format, "usable": self.usable, "topics": self.topics,
                "images": self.images, "calibration": self.calibration, "tf_chain": self.tf_chain,
                "estimator": self.estimator, "expert": self.expert, "time_span_s": self.time_span_s,
                "problems": [{"topic": p.topic, "problem": p.problem, "fix": p.fix} for p in self.problems],
                "notes": self.notes, "texture": self.texture}

    def render(self) -> str:
        return "\n".join(_render_lines(self))


def inspect_flight(path: str | Path, config: io.DemoReadConfig = io.DemoReadConfig(),
                   mapping: Ros2Mapping | None = None) -> FlightReport:
    """The report of one flight file; never raises for a bad file (its problems are in the report)."""
    path = Path(path)
    report = FlightReport(str(path))
    try:
        c = io._read_container(path)
    except io.DemoLogError as e:
        report.problems.append(Problem(e.topic, e.problem, e.fix))
        return report
    report.topics = _topics(c)
    crc_note = c.crc.note(path)  # what no CRC protects, said once (as the demo stage's log says it)
    if crc_note:
        report.notes.append(crc_note)
    mapping = mapping or Ros2Mapping()
    if ros2.is_ros2_container(list(c.channels.values()), c.schemas):
        report.format = ROS2
        _ros2_facts(report, ros2.scan_ros2(path, c, config, mapping))
    else:
        report.format = FOXGLOVE
        _foxglove_facts(report, path, c, config)
    if not report.problems:  # the importer has the last word: what it refuses, inspect refuses
        try:
            io.read_demo_mcap(path, config, mapping)
        except io.DemoLogError as e:
            report.problems.append(Problem(e.topic, e.problem, e.fix))
    return report


def _topics(c: Any) -> list[dict[str, Any]]:
    out = []
    for ch in sorted(c.channels.values(), key=lambda ch: ch.topic):
        schema = c.schemas.get(ch.schema_id)
        t = sorted(m.log_time for m in c.messages.get(ch.id, []))
        rate = (len(t) - 1) / ((t[-1] - t[0]) / 1e9) if len(t) > 1 and t[-1] > t[0] else None
        out.append({"topic": ch.topic, "type": schema.name if schema else "", "encoding": ch.message_encoding,
                    "count": len(t), "rate_hz": None if rate is None else round(rate, 3),
                    "first_s": t[0] / 1e9 if t else None, "last_s": t[-1] / 1e9 if t else None})
    return out


def _camera_json(cam, model: str, topic: str) -> dict[str, Any]:
    return {"topic": topic, "model": model, "width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy,
            "cx": cam.cx, "cy": cam.cy, "dist_k1_k2_p1_p2": list(cam.dist)}


def _rounded(v: np.ndarray, digits: int = 6) -> list[float]:
    return [round(float(x), digits) + 0.0 for x in v]  # + 0.0: no "-0.0"


def _extrinsic_json(frames: list[str], T_BC: np.ndarray) -> dict[str, Any]:
    return {"frames": frames, "translation_m": _rounded(T_BC[:3, 3]), "optical_axis_in_body": _rounded(T_BC[:3, 2]),
            "T_BC": T_BC.tolist()}


def _yaw_deg_range(T_IB: np.ndarray) -> list[float]:
    yaw = np.rad2deg(ros2.estimator_yaw_rad(T_IB))
    return _rounded(np.array([yaw.min(), yaw.max()]), 3)


def _span(*stamps_ns: list[int] | None) -> list[float] | None:
    got = [t for t in stamps_ns if t]
    return [min(t[0] for t in got) / 1e9, max(t[-1] for t in got) / 1e9] if got else None


# --- ROS 2 ---------------------------------------------------------------------------------------
def _ros2_facts(report: FlightReport, scan: ros2.Ros2Scan) -> None:
    m = scan.mapping
    report.problems += scan.problems
    report.notes += scan.notes
    if scan.images_jpeg is not None:
        report.images = {"topic": m.image_topic, "count": len(scan.images_jpeg), "kind": scan.image_kind,
                         "size": list(scan.image_size) if scan.image_size else None, "frame_id": scan.image_frame}
        _texture(report, scan.images_jpeg)
    if scan.camera is not None:
        report.calibration = _camera_json(scan.camera, scan.distortion_model, m.camera_info_topic)
    if scan.T_BC is not None:
        report.tf_chain = _extrinsic_json(scan.tf_chain, scan.T_BC)
    if scan.est_T_IB is not None:
        speed = np.linalg.norm(scan.est_x[:, 3:6], axis=1)
        report.estimator = {"topic": m.estimator_topic, "count": len(scan.est_ns), "velocity": scan.est_velocity,
                            "max_speed_ms": round(float(speed.max()), 4), "yaw_deg_range": _yaw_deg_range(scan.est_T_IB),
                            "ground_truth": scan.gt_T_IB is not None}
        yaw_max = max(abs(v) for v in report.estimator["yaw_deg_range"])
        if yaw_max > YAW_NOTE_DEG:
            report.notes.append(f"{m.estimator_topic}: yaw reaches {yaw_max:.1f}°; the contract's state holds yaw at 0 "
                                "(roll and pitch are read from the quaternion as R = Rz(yaw) Ry(pitch) Rx(roll))")
    if scan.steps is not None:
        report.expert = _expert_json(m.expert_topic, scan.step_ns, scan.steps["x_des"].shape[1] - 1,
                                     scan.steps["x_true"] is not None)
    report.time_span_s = _span(scan.image_ns, scan.est_ns, scan.step_ns)


def _texture(report: FlightReport, encoded: list[bytes]) -> None:
    """The median SIFT keypoint count of a few frames; a note (never a problem) when texture is thin."""
    from tubenerf_flow.vision.texture import KEYPOINT_WARNING, SAMPLED_FRAMES, median_keypoints

    n, frames = median_keypoints(encoded), min(SAMPLED_FRAMES, len(encoded))
    report.texture = {"sift_keypoints_median": n, "frames": frames}
    if n is not None and n < KEYPOINT_WARNING:
        report.notes.append(f"{report.images['topic']}: a median of {n:.0f} SIFT keypoints in {frames} "
                            f"sampled frames, below {KEYPOINT_WARNING}: texture is thin (COLMAP wants hundreds). The colmap "
                            "stage judges the reconstruction by its outcome floors and warns; more texture in the room, or "
                            "-s colmap.first_octave=-1 (SIFT on the frames upsampled 2x), gives it more to work with")


def _expert_json(topic: str, step_ns: list[int], horizon: int, truth: bool) -> dict[str, Any]:
    dt = float(np.median(np.diff(step_ns))) / 1e9 if len(step_ns) > 1 else None
    return {"topic": topic, "count": len(step_ns), "period_s": dt, "horizon": horizon, "x_true": truth}


# --- Foxglove JSON -------------------------------------------------------------------------------
_PARSERS = {io.TOPIC_IMAGE: fx.parse_compressed_image, io.TOPIC_CALIBRATION: fx.parse_camera_calibration,
            io.TOPIC_TF: fx.parse_frame_transform, io.TOPIC_EST_POSE: fx.parse_pose_in_frame,
            io.TOPIC_GT_POSE: fx.parse_pose_in_frame, io.TOPIC_EXPERT: fx.parse_expert_step}


def _foxglove_facts(report: FlightReport, path: Path, c: Any, config: io.DemoReadConfig) -> None:
    """Each contract topic checked on its own, so one broken topic hides none of the others."""
    parsed = {topic: _foxglove_topic(report, c, topic) for topic in io.TOPIC_SCHEMAS}
    images, calib, tfs = parsed[io.TOPIC_IMAGE], parsed[io.TOPIC_CALIBRATION], parsed[io.TOPIC_TF]
    est, steps = parsed[io.TOPIC_EST_POSE], parsed[io.TOPIC_EXPERT]
    add = report.problems.append
    size = None
    if images:
        fmts = {fmt for *_, fmt in images}
        if fmts - {"jpeg", "jpg"}:
            add(Problem(io.TOPIC_IMAGE, f"formats {sorted(fmts)}, expected 'jpeg'", "re-encode the images as JPEG"))
        size = ros2._jpeg_size(images[0][2])
        report.images = {"topic": io.TOPIC_IMAGE, "count": len(images), "kind": "foxglove.CompressedImage",
                         "size": list(size) if size else None, "frame_id": io.CAMERA_FRAME}
        _texture(report, [data for _, _, data, _ in images])
    if calib:
        cam = calib[0][2]
        report.calibration = _camera_json(cam, "plumb_bob", io.TOPIC_CALIBRATION)
        if size and size != (cam.width, cam.height):
            add(Problem(io.TOPIC_IMAGE, f"images are {size[0]}x{size[1]} but {io.TOPIC_CALIBRATION} says {cam.width}x{cam.height}",
                        "log the calibration of the images as logged (rescale K if the images were resized)"))
    if tfs is not None:
        T = [t for _, parent, child, t in tfs if (parent, child) == (io.BODY_FRAME, io.CAMERA_FRAME)]
        if T:
            report.tf_chain = _extrinsic_json([io.BODY_FRAME, io.CAMERA_FRAME], T[0])
        else:
            add(Problem(io.TOPIC_TF, f"has no {io.BODY_FRAME}->{io.CAMERA_FRAME} transform",
                        f"log the camera extrinsic as a FrameTransform with parent '{io.BODY_FRAME}', child '{io.CAMERA_FRAME}'"))
    if est:
        bad = sorted({f for _, f, _ in est} - {io.WORLD_FRAME})
        if bad:
            add(Problem(io.TOPIC_EST_POSE, f"frame_id {bad}, expected '{io.WORLD_FRAME}'", "log body poses in the world frame"))
        report.estimator = {"topic": io.TOPIC_EST_POSE, "count": len(est), "velocity": "x_hat of the expert steps",
                            "yaw_deg_range": _yaw_deg_range(np.stack([T for _, _, T in est])),
                            "ground_truth": bool(parsed[io.TOPIC_GT_POSE])}
    if steps:
        step_ns = [s["t_ns"] for s in steps]
        report.expert = _expert_json(io.TOPIC_EXPERT, step_ns, steps[0]["x_des"].shape[0] - 1, steps[0]["x_true"] is not None)
        if len(steps) < config.min_steps:
            add(Problem(io.TOPIC_EXPERT, f"has {len(steps)} steps, fewer than the minimum {config.min_steps}",
                        f"record a longer flight, or lower {config.fix_prefix}min_steps"))
    if images is not None and len(images) < config.min_images:
        add(Problem(io.TOPIC_IMAGE, f"has {len(images)} images, fewer than the minimum {config.min_images}",
                    f"record a longer flight, or lower {config.fix_prefix}min_images"))
    spans = [[t for t, *_ in images]] if images else []
    if steps:
        spans.append([s["t_ns"] for s in steps])
    report.time_span_s = _span(*spans)


def _foxglove_topic(report: FlightReport, c: Any, topic: str) -> list | None:
    """The parsed messages of one contract topic in log-time order; None (and a problem) if unusable."""
    expected = io.TOPIC_SCHEMAS[topic]
    fix = f"publish {expected} as JSON (schema encoding jsonschema) on {topic}"
    channels = [ch for ch in c.channels.values() if ch.topic == topic]
    for ch in channels:
        schema = c.schemas.get(ch.schema_id)
        if schema is None or schema.name != expected or ch.message_encoding != "json":
            found = "no schema" if schema is None else f"schema '{schema.name}' in '{ch.message_encoding}'"
            report.problems.append(Problem(topic, f"has {found}, expected '{expected}' in json", fix))
            return None
    records = sorted((m for ch in channels for m in c.messages.get(ch.id, [])), key=lambda m: m.log_time)
    if not records:
        if topic in io.REQUIRED_TOPICS:
            report.problems.append(Problem(topic, "is missing" if not channels else "has no messages", fix))
        return None
    out = []
    for i, m in enumerate(records):
        try:
            out.append(_PARSERS[topic](json.loads(m.data)))
        except (ValueError, TypeError, AttributeError) as e:  # JSON errors and fx.MessageFieldError are ValueErrors
            report.problems.append(Problem(topic, f"message {i}: {e}", f"follow the {expected} schema"))
            return None
    if topic in (io.TOPIC_CALIBRATION, io.TOPIC_TF):  # static topics: their order is not checked (as on import)
        return out
    t = [p["t_ns"] if isinstance(p, dict) else p[0] for p in out]
    back = next((i for i in range(1, len(t)) if t[i] <= t[i - 1]), None)
    if back is not None:
        report.problems.append(Problem(topic, f"timestamps do not strictly increase in log-time order at message {back}",
                                       "log each message once, with log time and timestamp from one clock"))
        return None
    return out


# --- text ----------------------------------------------------------------------------------------
def _render_lines(r: FlightReport) -> list[str]:
    verdict = "usable" if r.usable else f"NOT usable ({len(r.problems)} problem{'s' * (len(r.problems) != 1)})"
    lines = [f"{r.path}: {r.format}, {verdict}"]
    if r.topics:
        lines.append("topics (count, rate in log time):")
        w = max(len(t["topic"]) for t in r.topics)
        for t in r.topics:
            rate = f"{t['rate_hz']:8.2f} Hz" if t["rate_hz"] is not None else "       — Hz"
            lines.append(f"  {t['topic']:<{w}}  {t['count']:6d}  {rate}  {t['type']} ({t['encoding']})")
    if r.images:
        size = "x".join(map(str, r.images["size"])) if r.images["size"] else "?"
        kps = (r.texture or {}).get("sift_keypoints_median")
        lines.append(f"images:      {r.images['count']} of {size} ({r.images['kind']}) in frame '{r.images['frame_id']}'"
                     + (f", median {kps:.0f} SIFT keypoints" if kps is not None else ""))
    if r.calibration:
        k = r.calibration
        lines.append(f"calibration: {k['model']} {k['width']}x{k['height']}, fx {k['fx']:.3f} fy {k['fy']:.3f} "
                     f"cx {k['cx']:.3f} cy {k['cy']:.3f} (pixel centres at +0.5), k1 k2 p1 p2 {k['dist_k1_k2_p1_p2']}")
    if r.tf_chain:
        t = r.tf_chain
        lines.append(f"TF chain:    {' -> '.join(t['frames'])}: camera at {t['translation_m']} m, "
                     f"optical axis {t['optical_axis_in_body']} in '{t['frames'][0]}'")
    if r.estimator:
        e = r.estimator
        extra = f", max speed {e['max_speed_ms']} m/s" if "max_speed_ms" in e else ""
        extra += f", yaw {e['yaw_deg_range'][0]}..{e['yaw_deg_range'][1]}°"
        lines.append(f"estimator:   {e['topic']}: {e['count']} poses, velocity from {e['velocity']}{extra}, "
                     f"ground truth {'yes' if e['ground_truth'] else 'no'}")
    if r.expert:
        x = r.expert
        period = f"every {x['period_s']:.4f} s" if x["period_s"] else ""
        lines.append(f"expert:      {x['topic']}: {x['count']} steps {period}, horizon N = {x['horizon']}, "
                     f"x_true {'yes' if x['x_true'] else 'no'}")
    if r.time_span_s:
        a, b = r.time_span_s
        stamps = "header stamps" if r.format == ROS2 else "timestamp fields"
        lines.append(f"time span:   {a:.3f} .. {b:.3f} s ({b - a:.3f} s, {stamps})")
    lines += [f"note: {n}" for n in r.notes]
    if r.problems:
        lines.append(f"problems ({len(r.problems)}):")
        lines += [f"  {i}. {p.line()}" for i, p in enumerate(r.problems, 1)]
    return lines
