"""The one place a flight is judged, whatever its encoding.

A reader (``read_json`` for the Foxglove profile, ``read_ros2`` for the ROS 2 one) decodes a file
into a :class:`Scan`: what each topic holds, and what it could not decode. :func:`check_scan` then
judges the scan across its topics and collects *every* problem (``inspect`` lists them all): times
that do not strictly increase, the calibration against the images, the minimums and the expert
period, and one clock for every topic. :func:`accept_demo_log` is the last word on the DemoLog built
from it (or from anywhere): shapes and times (:meth:`DemoLog.validate`), every image's size, images
outside the poses' span (dropped or refused, never given a clamped pose), the minimums again after
dropping; it raises :class:`DemoLogError` for the first problem.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.logs.container import CrcCoverage
from tubenerf_flow.logs.contract import (FIX_CONTRACT, FOXGLOVE, FOXGLOVE_TOPICS, ROS2, STATIC_TF_TOL, DemoLogError,
                                         DemoReadConfig, Problem, Topics, field_topic)
from tubenerf_flow.logs.demo_log import (DemoLog, DemoLogValidationError, check_image_sizes, drop_images,
                                         images_outside_poses, pose_span_s, time_s)

_STAMPS = {FOXGLOVE: ("timestamps", "log each message once, with log time and header timestamp from one clock",
                      "log every topic's timestamps from one clock"),
           ROS2: ("header stamps", "stamp each message once, from one clock (use_sim_time on every node or on none)",
                  "stamp every topic from one clock (use_sim_time on every node or on none)")}
"""Profile -> what its times are called, how to log them in order, and on one clock."""


@dataclass
class Scan:
    """What a reader found in one file, part by part; a part is None when its topic could not be read."""

    profile: str
    topics: Topics
    """The topic of each part (image, calibration, tf, estimator, ground_truth, expert)."""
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
    """(K, 8) the estimator in the state layout, where the file gives its velocity (ROS 2)."""
    est_velocity: str = ""
    gt_ns: list[int] | None = None
    gt_T_IB: np.ndarray | None = None
    step_ns: list[int] | None = None
    steps: dict[str, np.ndarray | None] | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    writer: str = ""

    def add(self, topic: str | None, problem: str, fix: str) -> None:
        self.problems.append(Problem(topic, problem, fix))


def moved(Ts: list[np.ndarray]) -> float | None:
    """How far the largest entry of a transform logged several times moves, or None if it is static."""
    worst = max(float(np.abs(T - Ts[0]).max()) for T in Ts)
    return worst if worst > STATIC_TF_TOL else None


def check_scan(scan: Scan, config: DemoReadConfig) -> None:
    """Judge a reader's scan across its topics, adding every problem found to it."""
    topics, (stamps, fix, one_clock) = scan.topics, _STAMPS[scan.profile]
    for part, t in (("image", scan.image_ns), ("estimator", scan.est_ns), ("ground_truth", scan.gt_ns),
                    ("expert", scan.step_ns)):
        back = next((i for i in range(1, len(t)) if t[i] <= t[i - 1]), None) if t else None
        if back is not None:
            scan.add(topics[part], f"{stamps} do not strictly increase in log-time order: message {back - 1} at "
                                   f"{t[back - 1] / 1e9:.9f} s, message {back} at {t[back] / 1e9:.9f} s", fix)
    if scan.camera is not None and scan.image_frame and scan.camera_frame != scan.image_frame:
        scan.add(topics["calibration"], f"frame_id is '{scan.camera_frame}' but the images' is '{scan.image_frame}'",
                 "publish the CameraInfo of the recorded image stream")
    if scan.camera is not None and scan.image_size is not None:
        (w, h), cam = scan.image_size, scan.camera
        if (w, h) != (cam.width, cam.height):
            scan.add(topics["image"], f"images are {w}x{h} but {topics['calibration']} says {cam.width}x{cam.height}",
                     "log the calibration of the images as logged, and every image at that size (rescale K if the "
                     "images were resized)")
    n_images = None if scan.images_jpeg is None else len(scan.images_jpeg)
    scan.problems += count_problems(config, topics, n_images, None if scan.step_ns is None else time_s(scan.step_ns))
    if scan.step_ns:
        t0, t1 = scan.step_ns[0], scan.step_ns[-1]
        for part, t in (("image", scan.image_ns), ("estimator", scan.est_ns)):
            if t and (t[-1] < t0 or t[0] > t1):
                scan.add(topics[part], f"{stamps} span {t[0] / 1e9:.3f}..{t[-1] / 1e9:.3f} s, outside the expert steps' "
                                       f"{t0 / 1e9:.3f}..{t1 / 1e9:.3f} s: two clocks", one_clock)


def count_problems(config: DemoReadConfig, topics: Topics, n_images: int | None, step_t_s: np.ndarray | None,
                   images: str = "images") -> list[Problem]:
    """The minimums of ``config`` and its expert period, on ``n_images`` images and the steps' times (s);
    None: that topic could not be read (its problem is already said)."""
    more, out = f"record a longer flight, or lower {config.fix_prefix}", []
    if n_images is not None and n_images < config.min_images:
        out.append(Problem(topics["image"], f"has {n_images} {images}, fewer than the minimum {config.min_images}",
                           f"{more}min_images"))
    if step_t_s is None:
        return out
    if len(step_t_s) < config.min_steps:
        out.append(Problem(topics["expert"], f"has {len(step_t_s)} steps, fewer than the minimum {config.min_steps}",
                           f"{more}min_steps"))
    elif config.step_dt_s is not None:
        dt_s = float(np.median(np.diff(step_t_s)))
        if abs(dt_s - config.step_dt_s) > config.step_dt_rel_tol * config.step_dt_s:
            out.append(Problem(topics["expert"], f"steps come every {dt_s:.4g} s (median) but the expert runs every "
                                                 f"{config.step_dt_s:.4g} s (±{config.step_dt_rel_tol:.0%})",
                               f"log one message per MPC step, or widen {config.fix_prefix}step_dt_rel_tol"))
    return out


def log_of(scan: Scan) -> DemoLog:
    """The DemoLog of a scan without problems (judged next by :func:`accept_demo_log`)."""
    return DemoLog(
        camera=scan.camera, T_BC=scan.T_BC, image_t_s=time_s(scan.image_ns), images_jpeg=scan.images_jpeg,
        est_t_s=time_s(scan.est_ns), est_T_IB=scan.est_T_IB, step_t_s=time_s(scan.step_ns), **scan.steps,
        gt_t_s=None if scan.gt_ns is None else time_s(scan.gt_ns), gt_T_IB=scan.gt_T_IB, meta=scan.meta, writer=scan.writer,
    )


@dataclass(frozen=True)
class ImportReport:
    """What :func:`accept_demo_log` did beside refusing: for the importing stage's log and metrics."""

    crc: CrcCoverage
    images_dropped: int = 0
    """Images outside the poses' span that were dropped (:attr:`DemoReadConfig.images_outside_poses`)."""
    pose_span_s: tuple[float, float] = (0.0, 0.0)
    """(first, last) time with a pose on every pose track, s."""

    def notes(self, path: str | os.PathLike) -> list[str]:
        """One line per thing the user should know (unprotected bytes, dropped images)."""
        out = [n for n in (self.crc.note(path),) if n]
        if self.images_dropped:
            lo, hi = self.pose_span_s
            out.append(f"{path}: dropped {self.images_dropped} images captured outside the poses' span "
                       f"[{lo:.6f}, {hi:.6f}] s (no pose to give them); log poses that cover every image to keep them")
        return out


def accept_demo_log(path: str | os.PathLike, log: DemoLog, config: DemoReadConfig = DemoReadConfig(),
                    crc: CrcCoverage | None = None, topics: Topics = FOXGLOVE_TOPICS) -> tuple[DemoLog, ImportReport]:
    """The checks every DemoLog goes through, whatever built it (see the module docstring); DemoLogError
    names the first problem, on the topic of ``topics`` its field comes from."""
    path = Path(path)
    try:
        log.validate()
        check_image_sizes(log)
    except DemoLogValidationError as e:
        fix = ("log the calibration of the images as logged, and every image at that size"
               if e.field == "images_jpeg" else FIX_CONTRACT)
        raise DemoLogError(path, field_topic(e.field, topics), f"inconsistent content ({e.problem})", fix) from e
    outside = images_outside_poses(log)
    span = pose_span_s(log)
    if outside.any() and config.images_outside_poses == "refuse":
        raise DemoLogError(path, topics["image"], f"{int(outside.sum())} of {log.n_images} images lie outside the poses' "
                                                  f"span [{span[0]:.6f}, {span[1]:.6f}] s, where they would get no pose",
                           f"log poses that cover every image, or set {config.fix_prefix}images_outside_poses=drop")
    log = drop_images(log, outside) if outside.any() else log
    for p in count_problems(config, topics, log.n_images, log.step_t_s, "images with a pose")[:1]:
        raise DemoLogError(path, p.topic, p.problem, p.fix)
    return log, ImportReport(crc or CrcCoverage(), int(outside.sum()), span)
