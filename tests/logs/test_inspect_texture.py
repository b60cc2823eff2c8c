"""``inspect`` says how much texture a flight's frames hold (issue 31): the median SIFT keypoint count
of a few frames, and a note, never a problem, when it is below the colmap stage's warning (the
reconstruction's outcome floors decide, not the count)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from tubenerf_flow.logs.inspect import inspect_flight
from tubenerf_flow.vision.texture import KEYPOINT_WARNING, median_keypoints

from .foreign import write_foreign
from .synthetic import make_log


def _frames(textured: bool, n: int = 20) -> list[bytes]:
    """320x240 JPEGs: 4-px squares of random colour (textured), or a smooth colour ramp (plain)."""
    rng = np.random.default_rng(1)
    cells = (60, 80) if textured else (3, 4)
    out = []
    for _ in range(n):
        small = rng.integers(0, 256, (*cells, 3), dtype=np.uint8)
        img = cv2.resize(small, (320, 240), interpolation=cv2.INTER_NEAREST if textured else cv2.INTER_LINEAR)
        out.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
    return out


@pytest.mark.parametrize("textured", [True, False])
def test_inspect_reports_the_keypoints_and_notes_thin_texture(tmp_path: Path, textured: bool) -> None:
    log = make_log()
    frames = _frames(textured, len(log.images_jpeg))
    path = write_foreign(tmp_path / "flight.mcap", replace(log, camera=log.camera.scaled(320, 240), images_jpeg=frames))
    report = inspect_flight(path)
    n = report.texture["sift_keypoints_median"]
    assert report.texture["frames"] == 5 and report.to_json()["texture"] == report.texture
    assert n == median_keypoints(frames) and report.usable, report.problems
    notes = [x for x in report.notes if "SIFT keypoints" in x]
    assert f"median {n:.0f} SIFT keypoints" in report.render()
    if textured:
        assert n > 2 * KEYPOINT_WARNING and notes == []
    else:
        assert n < KEYPOINT_WARNING / 3 and len(notes) == 1 and "-s colmap.first_octave=-1" in notes[0]


def test_median_keypoints_of_nothing_decodable_is_none() -> None:
    assert median_keypoints([]) is None and median_keypoints([b"not an image"]) is None
