"""Flights in the NeRF-camera simulator flown side by side, their frames rendered as one batch a step.

A NeRF frame at the student's resolution costs mostly the march's per-call overhead, not its rays:
on the quick profile's field one 64×48 frame takes about 60 ms alone and 15 ms in a batch of 20
(``benchmarks/lockstep.py``). The per-round score flies 20 episodes and a round collects 10, so
:func:`fly_lockstep` runs each flight in a thread of its own, with its own PyBullet client and
vehicle; their render calls meet, and the frames of every flight still in the air are rendered in
one call, in the flights' order.

The batch of step t is therefore fixed by the flights (which of them are still flying), not by how
the threads were scheduled: the results do not depend on the machine's load. They differ from a
flight flown alone only by the render's float rounding across batch sizes (a few pixels of a
frame by one level, in rare frames more).
"""

from __future__ import annotations

import dataclasses
import threading
from typing import Callable, Sequence, TypeVar

import numpy as np
import pybullet as p

from tubenerf_flow.imitation.nerf_sim import NerfCameraSim
from tubenerf_flow.world.multirotor import World

T = TypeVar("T")


class _Grounded(RuntimeError):
    """Raised in the flights that waited on a batched render that failed."""


class _Meeting:
    """The render calls of ``n`` flights, answered together once every flight still in the air asks."""

    def __init__(self, render_batch: Callable[[np.ndarray], np.ndarray], n: int):
        self._render_batch = render_batch
        self._flying = n
        self._asked: dict[int, np.ndarray] = {}
        self._answers: dict[int, np.ndarray] = {}
        self.failed: BaseException | None = None
        """The exception of a batched render, if one failed."""
        self._cv = threading.Condition()

    def render(self, i: int, T_IC: np.ndarray) -> np.ndarray:
        with self._cv:
            self._asked[i] = np.asarray(T_IC)
            self._answer_if_all_asked()
            while i not in self._answers:
                if self.failed is not None:
                    raise _Grounded("the batched render of the flights side by side failed") from self.failed
                self._cv.wait()
            return self._answers.pop(i)

    def landed(self) -> None:
        """A flight ended (or raised): the others no longer wait for it."""
        with self._cv:
            self._flying -= 1
            try:
                self._answer_if_all_asked()
            except BaseException:  # noqa: S110 - kept in self.failed; the flights waiting raise _Grounded
                pass

    def _answer_if_all_asked(self) -> None:
        if not self._asked or len(self._asked) < self._flying or self.failed is not None:
            return
        ids = sorted(self._asked)
        try:
            images = self._render_batch(np.stack([self._asked[i] for i in ids]))
        except BaseException as exc:  # every waiting flight raises; the caller re-raises the first
            self.failed = exc
            raise
        finally:
            self._asked.clear()
            self._cv.notify_all()
        self._answers.update(zip(ids, images))


@dataclasses.dataclass
class _SideBySide(NerfCameraSim):
    """``sim`` with a vehicle of its own, whose frames are rendered with the other flights'."""

    meeting: _Meeting | None = None
    index: int = 0

    def render(self, T_IC: np.ndarray) -> np.ndarray:
        return self.meeting.render(self.index, T_IC)


def fly_lockstep(sim: NerfCameraSim, flights: Sequence[Callable[[NerfCameraSim], T]]) -> list[T]:
    """``[flights[k](sim_k) for k]``, flown side by side: ``sim_k`` is ``sim`` (its field, camera and
    extrinsic) with its own PyBullet client and vehicle, and its frames are rendered in one batch with
    those of the other flights still flying. The first exception of a flight is raised here, after
    every flight has ended."""
    if not flights:
        return []
    meeting = _Meeting(sim.render_batch, len(flights))
    clients = [p.connect(p.DIRECT) for _ in flights]
    results: list = [None] * len(flights)
    errors: list[BaseException | None] = [None] * len(flights)

    def run(k: int) -> None:
        try:
            own = _SideBySide(sim.field, sim.camera, sim.T_BC, clients[k], World(sim.world.params, clients[k]),
                              sim.supersample, meeting, k)
            results[k] = flights[k](own)
        except BaseException as exc:
            errors[k] = exc
        finally:
            meeting.landed()

    threads = [threading.Thread(target=run, args=(k,), name=f"flight-{k}", daemon=True) for k in range(len(flights))]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for c in clients:
            p.disconnect(physicsClientId=c)
    first = next((e for e in errors if e is not None and not isinstance(e, _Grounded)), None) or meeting.failed
    if first is not None:
        raise first
    return results
