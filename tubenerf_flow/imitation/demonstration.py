"""The expert demonstration τ̄ of the demo stage: flown in the built-in world, or imported from a user's flight.

:func:`fly_demonstration` flies the output-feedback RTMPC expert (paper Sec. IV-B "Demonstration
collection") and returns the :class:`~tubenerf_flow.logs.demo_log.DemoLog` with its onboard images.
The flight records only the poses of the mapping frames; they are rendered afterwards, in the
executor's workers (each builds the room once), so that no render runs between two QP solves
(issue 20: interleaved with 640×480 renders a solve took 0.41 ms of CPU, alone 0.21 ms) and the
renders use every core. The images are those the flight would have rendered, byte for byte.

:func:`import_demonstration` checks a user's flight (Foxglove JSON or a ROS 2 bag, README "Bring your
own flight"). :func:`write_demonstration` stores either as ``demo.mcap``.
"""

from __future__ import annotations

import contextlib
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from tubenerf_flow.imitation.world_sim import WorldSpec

FRAMES_PER_TASK = 10
"""Frames a render task draws: small enough to balance two workers, large enough to amortize a task."""


class DemonstrationError(Exception):
    """A demonstration that cannot be flown or imported; the message names the parameter to change."""


def fly_demonstration(design, spec: WorldSpec, trajectory: str, steps: int, seed: int, noise_scale: float,
                      wind_weight_frac: float, images_per_step: int, jpeg_quality: int, executor: Any = None,
                      log: Any = None):
    """Fly ``trajectory`` for ``steps`` control steps in the world of ``spec`` and return its DemoLog.

    ``images_per_step`` mapping frames a 0.1 s step (3 = 30 Hz) are logged as JPEG at ``jpeg_quality``;
    images after the last step (which would have no pose) are never rendered. The log keeps the
    solve times (wall clock) for the metrics; :func:`write_demonstration` leaves them out of the file.
    ``executor`` (``map(task, items, setup, setup_args)``, None: in this process) renders the frames.
    Raises :class:`DemonstrationError` when the trajectory does not fit or the expert fails.
    """
    from tubenerf_flow.control.errors import ControlError
    from tubenerf_flow.imitation.world_sim import demo_log, fly_expert, logged_frames, open_world, task_reference
    from tubenerf_flow.world.disturbances import sample_wind_force_n

    try:
        x_des = task_reference(design, trajectory, steps=steps)
    except ControlError as e:
        raise DemonstrationError(f"demo.trajectory={trajectory}: {e}") from None
    rng = np.random.default_rng(seed)
    with open_world(spec, room=False) as sim:  # the flight renders nothing: no room to build
        wind = sample_wind_force_n(rng, sim.world.params.weight_n, (wind_weight_frac,) * 2) if wind_weight_frac else None
        if log is not None:
            log.info("flying %s for %d steps", trajectory, steps)
        r = fly_expert(sim, design, x_des, steps, rng, noise_scale, wind, images_per_step, render=False)
    if r.violation is not None:
        raise DemonstrationError(f"demo: the expert failed at {r.violation.message}; the trajectory or the tube "
                                 "(tube.*) does not fit the flight space — see the stage log")
    meta = {"world": spec.to_json(), "trajectory": trajectory, "seed": seed,
            "tube_z": [design.z.lo.tolist(), design.z.hi.tolist()],
            "noise_scale": noise_scale, "wind_force_n": None if wind is None else wind.tolist()}
    keep = logged_frames(r)
    if log is not None:
        log.info("rendering %d mapping frames at %dx%d", int(keep.sum()), spec.map_width, spec.map_width * 3 // 4)
    return demo_log(r, spec, meta, jpeg_quality, images_jpeg=render_jpegs(spec, r.mapping_T_ICs[keep], jpeg_quality, executor))


def render_jpegs(spec: WorldSpec, T_ICs: np.ndarray, jpeg_quality: int, executor: Any = None) -> list[bytes]:
    """The mapping camera's JPEG images of the poses T_ICs (M, 4, 4), in order, rendered by ``executor``'s
    workers (a room each) or, without one, here."""
    chunks = [(np.asarray(T_ICs[i:i + FRAMES_PER_TASK]), jpeg_quality) for i in range(0, len(T_ICs), FRAMES_PER_TASK)]
    if not chunks:
        return []
    if executor is None:
        worker = _FrameWorker(spec.to_json())
        done = [_render_chunk(worker, chunk) for chunk in chunks]
    else:
        done = executor.map(_render_chunk, chunks, setup=_FrameWorker, setup_args=(spec.to_json(),))
    return [jpeg for chunk in done for jpeg in chunk]


class _FrameWorker:
    """Once per worker: the room in a PyBullet client and the mapping camera's renderer; the client is
    disconnected when the worker is dropped or its process exits."""

    def __init__(self, spec_json: dict):
        from tubenerf_flow.imitation.world_sim import open_scene
        from tubenerf_flow.world.renderer import pybullet_render_fn

        spec = WorldSpec.from_json(spec_json)
        stack = contextlib.ExitStack()
        client, _ = stack.enter_context(open_scene(spec))
        weakref.finalize(self, stack.close)
        self.render = pybullet_render_fn(client, spec.mapping_camera())


def _render_chunk(worker: _FrameWorker, item: tuple[np.ndarray, int]) -> list[bytes]:
    from tubenerf_flow.logs.demo_log import encode_jpeg

    T_ICs, quality = item
    return [encode_jpeg(worker.render(T), quality) for T in T_ICs]


def import_demonstration(source: str, config, mapping, log: Any = None):
    """A user's flight checked against the contract (``config``: a DemoReadConfig; ``mapping``: the
    Ros2Mapping of a ROS 2 bag) -> (DemoLog, ImportReport); what no CRC protects or was dropped is
    logged as warnings. Raises :class:`DemonstrationError` with the reader's message."""
    from tubenerf_flow.logs.contract import DemoLogError
    from tubenerf_flow.logs.mcap_io import read_demo_import

    try:
        demo, report = read_demo_import(source, config, mapping)
    except DemoLogError as e:
        raise DemonstrationError(str(e)) from None
    if log is not None:
        for note in report.notes(source):
            log.warning("%s", note)
    return demo, report


def write_demonstration(path: Path, demo, imported: bool = False) -> None:
    """``demo.mcap`` in the contract's own form (later stages read it without a ROS 2 mapping; the same
    flight gives the same file whatever its encoding). A flown demonstration's solve times (wall clock)
    stay out of the file, so that the same key gives the same bytes."""
    from dataclasses import replace

    from tubenerf_flow.logs.writer import write_demo_mcap

    write_demo_mcap(path, demo if imported else replace(demo, solve_ms=None), imported=imported)
