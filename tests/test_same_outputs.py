"""benchmarks/same_outputs.py: how it tells a timing, a plot, an added field and a value apart."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from tubenerf_flow.npz import save_npz

SPEC = importlib.util.spec_from_file_location("same_outputs", Path(__file__).parents[1] / "benchmarks" / "same_outputs.py")
same_outputs = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(same_outputs)


def _artifact(path: Path, digest: str, metrics: dict) -> dict:
    return {"output_digest": digest, "output_path": str(path), "metrics": metrics}


def _write(d: Path, meta: dict, arrays: dict, png: bytes) -> Path:
    d.mkdir()
    (d / "meta.json").write_text(json.dumps(meta))
    save_npz(d / "shard.npz", **arrays)
    (d / "plot.png").write_bytes(png)
    return d


def test_timing_names_are_named_one_by_one():
    timed = same_outputs.timed
    assert timed("timings_s.mapping") and timed("rounds_log.0.wall_s") and timed("render_fps_64x48")
    assert timed("mpc_ms_mean") and timed("solve_ms")
    # an s that is not seconds, an ms that is metres per second
    assert not any(timed(k) for k in ("s.hi", "sim3.s", "t_s", "config.vel_max_ms", "rmse_m", "samples_per_ray"))


def test_each_kind_of_difference_is_named(tmp_path):
    x = np.arange(6, dtype=np.float32)
    base = _write(tmp_path / "a", {"poses": [1.0, 2.0], "timings_s": {"mapping": 1.2}}, {"x": x}, b"png-a")
    timing = _write(tmp_path / "b", {"poses": [1.0, 2.0], "timings_s": {"mapping": 3.4}}, {"x": x}, b"png-a")
    plot = _write(tmp_path / "c", {"poses": [1.0, 2.0], "timings_s": {"mapping": 1.2}}, {"x": x}, b"png-c")
    field = _write(tmp_path / "d", {"poses": [1.0, 2.0], "timings_s": {"mapping": 1.2}}, {"x": x, "demo": x}, b"png-a")
    value = _write(tmp_path / "e", {"poses": [1.0, 2.5], "timings_s": {"mapping": 1.2}}, {"x": x}, b"png-a")
    a = _artifact(base, "A", {"points": 10, "mapping_s": 1.2})
    verdicts = {}
    for name, d in (("timing", timing), ("plot", plot), ("field", field), ("value", value)):
        verdicts[name], notes = same_outputs.compare(a, _artifact(d, name, {"points": 10, "mapping_s": 9.9}))
        assert notes
    assert verdicts == {"timing": "timing", "plot": "plot", "field": "field", "value": "value"}
    # the same digest is the same, whatever the timing metrics say; an untimed metric is a value
    assert same_outputs.compare(a, _artifact(base, "A", {"points": 10, "mapping_s": 5.0}))[0] == "same"
    assert same_outputs.compare(a, _artifact(base, "A", {"points": 11, "mapping_s": 1.2}))[0] == "value"
    assert same_outputs.compare(a, _artifact(base, "A", {"points": 10, "mapping_s": 1.2, "new": 1}))[0] == "field"
