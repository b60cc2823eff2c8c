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

SMALL = replace(TINY, steps=(30, 30), occ_every=15)  # two levels, with occupancy updates in each


def _busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def test_a_step_budget_fit_gives_the_same_bytes_beside_a_busy_process(flight):
    f = flight
    quiet = fit(f.images[~f.test], f.poses[~f.test], f.camera, f.box, SMALL)
    hogs = _busy(1)  # a core of the 2-core test machine spins beside the fit's two threads (the other
    # xdist worker is the second load: two hogs more only burned 20 CPU seconds of the suite)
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


def test_the_nerf_stage_refuses_a_field_below_its_floor():
    import pytest

    from stages.nerf import Params, _check_floors
    from tubenerf_flow.flow import QualityError

    def held_out(psnr_db: float) -> dict:  # the quick field's SSIM (README), the built-in room's blurred truth
        return {"psnr_holdout_db": psnr_db, "ssim_holdout": 0.941, "detail_ratio_holdout": 0.8,
                "ssim_holdout_blur2px": 0.44, "detail_ratio_holdout_blur2px": 0.21}

    _check_floors(held_out(26.4), Params(), [300, 1200, 4000])  # the quick field passes the default 20 dB
    with pytest.raises(QualityError) as e:
        _check_floors(held_out(13.4), Params(), [300, 0])  # the loaded machine's coarse-level field of the issue
    msg = str(e.value)
    assert "\n" not in msg and "13.40 dB" in msg and "nerf.min_psnr_db = 20 dB" in msg and "[300, 0]" in msg
    assert "nerf.min_ssim" not in msg  # only the floor that failed is named
    _check_floors(held_out(13.4), Params(min_psnr_db=0), [300])  # 0: no floor
