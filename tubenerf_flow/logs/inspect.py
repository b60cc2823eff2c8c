"""Check a flight against the import contract without running anything (``tubenerf-flow inspect``).

:func:`inspect_flight` reads a Foxglove-JSON MCAP or a ROS 2 bag the way the ``demo`` stage would
(the same reader, from ``mcap_io.READERS``, and the same checks), and reports what it found (topics,
counts, rates, image size, calibration, TF chain, time span) and *every* problem it can find, each
with its fix, instead of stopping at the first. The file is usable exactly when ``read_demo_mcap``
accepts it: a problem the scan does not find is taken from the importer itself, so ``usable`` never
disagrees with a run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubenerf_flow.logs.accept import Scan
from tubenerf_flow.logs.container import Container, read_container
from tubenerf_flow.logs.contract import ROS2, DemoLogError, DemoReadConfig, Problem, Ros2Mapping
from tubenerf_flow.logs.mcap_io import read_demo_mcap, scan_flight
from tubenerf_flow.logs.ros2_msgs import estimator_yaw_rad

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


def inspect_flight(path: str | Path, config: DemoReadConfig = DemoReadConfig(),
                   mapping: Ros2Mapping | None = None) -> FlightReport:
    """The report of one flight file; never raises for a bad file (its problems are in the report)."""
    path = Path(path)
    report = FlightReport(str(path))
    try:
        c = read_container(path)
    except DemoLogError as e:
        report.problems.append(Problem(e.topic, e.problem, e.fix))
        return report
    report.topics = _topics(c)
    crc_note = c.crc.note(path)  # what no CRC protects, said once (as the demo stage's log says it)
    if crc_note:
        report.notes.append(crc_note)
    report.format = c.profile
    _facts(report, scan_flight(path, c, config, mapping))
    if not report.problems:  # the importer has the last word: what it refuses, inspect refuses
        try:
            read_demo_mcap(path, config, mapping)
        except DemoLogError as e:
            report.problems.append(Problem(e.topic, e.problem, e.fix))
    return report


def _topics(c: Container) -> list[dict[str, Any]]:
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
    yaw = np.rad2deg(estimator_yaw_rad(T_IB))
    return _rounded(np.array([yaw.min(), yaw.max()]), 3)


def _span(*stamps_ns: list[int] | None) -> list[float] | None:
    got = [t for t in stamps_ns if t]
    return [min(t[0] for t in got) / 1e9, max(t[-1] for t in got) / 1e9] if got else None


def _facts(report: FlightReport, scan: Scan) -> None:
    topics = scan.topics
    report.problems += scan.problems
    report.notes += scan.notes
    if scan.images_jpeg is not None:
        report.images = {"topic": topics["image"], "count": len(scan.images_jpeg), "kind": scan.image_kind,
                         "size": list(scan.image_size) if scan.image_size else None, "frame_id": scan.image_frame}
        _texture(report, scan.images_jpeg)
    if scan.camera is not None:
        report.calibration = _camera_json(scan.camera, scan.distortion_model, topics["calibration"])
    if scan.T_BC is not None:
        report.tf_chain = _extrinsic_json(scan.tf_chain, scan.T_BC)
    if scan.est_T_IB is not None:
        speed = {} if scan.est_x is None else {"max_speed_ms": round(float(np.linalg.norm(scan.est_x[:, 3:6], axis=1).max()), 4)}
        report.estimator = {"topic": topics["estimator"], "count": len(scan.est_ns), "velocity": scan.est_velocity, **speed,
                            "yaw_deg_range": _yaw_deg_range(scan.est_T_IB), "ground_truth": scan.gt_T_IB is not None}
        yaw_max = max(abs(v) for v in report.estimator["yaw_deg_range"])
        if yaw_max > YAW_NOTE_DEG:
            report.notes.append(f"{topics['estimator']}: yaw reaches {yaw_max:.1f}°; the contract's state holds yaw at 0 "
                                "(roll and pitch are read from the quaternion as R = Rz(yaw) Ry(pitch) Rx(roll))")
    if scan.steps is not None:
        report.expert = _expert_json(topics["expert"], scan.step_ns, scan.steps["x_des"].shape[1] - 1,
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
