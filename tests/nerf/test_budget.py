"""The fit's work is a step budget: the same field whatever the machine's load. A wall-clock cap is
an opt-in whose report says what ran."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import psutil
import torch

from tubenerf_flow.nerf.train import fit

from .conftest import TINY

SMALL = replace(TINY, steps=(60, 60), occ_every=30)


def _busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_a_step_budget_fit_gives_the_same_bytes_beside_a_busy_process(flight):
    f = flight
    quiet = fit(f.images[~f.test], f.poses[~f.test], f.camera, f.box, SMALL)
    hogs = _busy(2)  # both cores of the test machine spin beside the fit
    try:
        loaded = fit(f.images[~f.test], f.poses[~f.test], f.camera, f.box, SMALL)
        spun = [sum(psutil.Process(h.pid).cpu_times()[:2]) for h in hogs]
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert min(spun) > 0.5, spun  # the load was real
    assert quiet.fit_report["steps"] == loaded.fit_report["steps"] == list(SMALL.steps)
    a, b = quiet.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]


def test_a_wall_clock_cap_is_opt_in_and_its_report_says_what_ran(flight):
    f = flight
    capped = fit(f.images[~f.test], f.poses[~f.test], f.camera, f.box, TINY, time_budget_s=0.5)
    ran = capped.fit_report["steps"]
    assert len(ran) == len(capped.fit_report["voxel_m"]) <= len(TINY.steps)
    assert sum(ran) < sum(TINY.steps)  # cut short, and the report does not claim the configured steps
