"""How much texture frames hold, as SIFT sees it: the keypoint count that the colmap stage and
``tubenerf-flow inspect`` report. A low count is a warning, never a refusal: it is a proxy, and the
reconstruction's outcome floors (``vision.colmap``) decide. A realistic room gave a median of 102
keypoints a frame and still registered 100 of 100 frames at 0.63 px, its cameras 5.9 mm from the truth.
"""

from __future__ import annotations

from typing import Sequence

KEYPOINT_WARNING = 300
"""A median below this many SIFT keypoints a frame is a warning: texture is thin (COLMAP wants hundreds)."""
SAMPLED_FRAMES = 5
"""Frames :func:`median_keypoints` looks at, evenly spaced over the flight."""


def median_keypoints(encoded: Sequence[bytes], frames: int = SAMPLED_FRAMES) -> float | None:
    """The median SIFT keypoint count of ``frames`` encoded images (JPEG, PNG) sampled evenly from
    ``encoded``; None when none decodes.

    OpenCV's SIFT at COLMAP's peak threshold (``contrastThreshold = 0.02``, i.e. 0.02 / 3 per scale):
    like COLMAP's ``first_octave = -1`` it upsamples the frame 2x first. On the tiny built-in room it
    finds 1,428 (COLMAP 1,562), on the same room without texture 142 (COLMAP 169); COLMAP at
    ``first_octave = 0`` finds fewer (about 60 % in the built-in room at 640x480).
    """
    import cv2
    import numpy as np

    if not encoded:
        return None
    sift = cv2.SIFT_create(contrastThreshold=0.02)
    counts = []
    for i in np.unique(np.linspace(0, len(encoded) - 1, min(frames, len(encoded))).round().astype(int)):
        grey = cv2.imdecode(np.frombuffer(encoded[i], np.uint8), cv2.IMREAD_GRAYSCALE)
        if grey is not None:
            counts.append(len(sift.detect(grey, None)))
    return float(np.median(counts)) if counts else None
