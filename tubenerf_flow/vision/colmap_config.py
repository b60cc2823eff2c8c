"""How COLMAP extracts, matches and maps (:class:`ColmapOptions`), apart from the code that runs it
(``vision/colmap.py``): the colmap stage's ``Params`` extends it, and loading a stage must not
import numpy or pycolmap. One name, one default and one range per setting, from here to ``-s colmap.``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal, get_args

from tubenerf_flow.flow.ranges import Range, check_ranges

CameraModel = Literal["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"]
SUPPORTED_MODELS = get_args(CameraModel)
"""COLMAP camera models that are special cases of OPENCV, so they convert to a :class:`Camera`."""


@dataclass(frozen=True)
class ColmapOptions:
    """How COLMAP extracts, matches and maps, and the floors its reconstruction is judged by."""

    fix_prefix: ClassVar[str] = ""
    """Prefix of the option names that messages print (not a setting: the colmap stage's Params sets
    ``colmap.``, so a message names ``colmap.max_reproj_px`` and ``-s colmap.first_octave=-1``)."""

    camera_model: CameraModel = "OPENCV"
    """COLMAP camera model shared by all frames; OPENCV is the paper's RADTAN."""
    max_features: Annotated[int, Range(64)] = 4096
    """SIFT features kept per image."""
    first_octave: Annotated[int, Range(-1, 0)] = 0
    """SIFT's first octave: 0 extracts at the frames' resolution; -1 (COLMAP's default) upsamples
    them 2x first: on the quick demo (100 frames, 640x480) 55 CPU s of extraction and 59 of matching
    (2,600 keypoints a frame) against 15 and 13 at 0 (1,650). Small frames want -1 (the tiny
    profile's 320x240)."""
    overlap: Annotated[int, Range(1)] = 10
    """Sequential matching: each frame is matched with this many following frames."""
    quadratic_overlap: bool = True
    """Also match frames at offsets 2^k beyond the overlap (helps bridge weak stretches)."""
    loop_detection: bool = False
    """Sequential matching with vocabulary-tree loop detection (needs vocab_tree_path)."""
    vocab_tree_path: str = ""
    """A COLMAP vocabulary-tree file (e.g. vocab_tree_flickr100K_words32K.bin) for loop detection;
    it is never downloaded."""
    ba_global_ratio: Annotated[float, Range(1, 10, "(]")] = 1.4
    """The mapper's global bundle adjustment runs each time the registered frames (or points) grow
    by this factor (COLMAP's ``ba_global_frames_ratio`` and ``ba_global_points_ratio``, default 1.1);
    the final one always runs. With ba_global_iterations = 30 it cut the quick demo's mapping from
    106 to 74 CPU s at first_octave -1 (26 to 19 at 0), the cameras as far from the truth (2.0 mm both)."""
    ba_global_iterations: Annotated[int, Range(1)] = 30
    """Solver iterations of each global bundle adjustment (COLMAP's default 50)."""
    min_num_matches: Annotated[int, Range(5)] = 15
    """Verified matches for a frame pair to count in mapping."""
    init_min_tri_angle_deg: Annotated[float, Range(0, 90, "()")] = 8.0
    """Smallest triangulation angle of the mapper's initial pair. COLMAP's 16° made the mapper start
    from a wide pair with few matches and converge to a warped model (all frames registered,
    0.8 px, camera centres 0.5-0.9 m off after a Sim(3)) on 3 of 4 short 24-frame flights
    of the built-in world; 8° gave 0.24 px and 1-2 mm on all 4."""
    refine_intrinsics: bool = True
    """Let bundle adjustment refine the focal length (False keeps the calibration)."""
    refine_principal_point: bool = False
    """Let bundle adjustment refine cx, cy (ill-conditioned on short sequences)."""
    refine_distortion: bool = False
    """Let bundle adjustment also refine the distortion (only with refine_intrinsics); False keeps the
    calibration's. On the quick demo at first_octave 0, refining it put the aligned cameras 4.9 mm
    from the truth (focal 0.3 % off) against 2.2 mm (focal 0.13 %) keeping it; at first_octave -1,
    refining both gave 2.0 mm. Turn it on for a camera whose calibration has no distortion model."""
    min_registered_ratio: Annotated[float, Range(0, 1, "(]")] = 0.9
    """Floor: fail (exit 2) when fewer than this fraction of the frames register."""
    max_reproj_px: Annotated[float, Range(0, 100)] = 1.5
    """Floor: fail (exit 2) when the mean reprojection error is above this (px; 0 = none). The built-in
    world gives 0.24-0.33 px (tiny) and 0.32 px (quick), a realistic room 0.51-0.63 px; a model that
    does not fit its own observations is off by pixels."""
    min_points: Annotated[int, Range(0)] = 500
    """Floor: fail (exit 2) when the model has fewer 3D points than this (0 = none): the poses and the
    scene box rest on them. The tiny profile's 24 frames give 3,555; the tiny room without texture 355
    (cameras 3.9 cm off); a realistic room's 100 frames 702 at first_octave 0 (cameras 5.9 mm off) and
    3,663 at -1 (3.6 mm)."""
    min_track_length: Annotated[float, Range(0, 1000)] = 3.0
    """Floor: fail (exit 2) when the points' mean track length (frames that observe each) is below this
    (0 = none): points seen by two or three frames tie the poses together loosely. The built-in world
    gives 6.4-8.1, the same room without texture 5.8."""
    min_median_keypoints: Annotated[int, Range(0)] = 0
    """Optional floor: fail (exit 2) when the median frame has fewer SIFT keypoints than this even though
    the reconstruction passes the floors above (0 = none, the default: a count of keypoints is a proxy;
    below ``vision.texture.KEYPOINT_WARNING`` (300) it is a warning in the log and in the metrics'
    ``warnings``)."""
    retry_first_octave: bool = True
    """When a floor fails at first_octave = 0, rerun extraction, matching and mapping once at -1 (SIFT on
    the frames upsampled 2x: more keypoints from the same frames) and judge that (metrics ``retried``,
    ``first_octave_used``)."""
    threads: Annotated[int, Range(1)] = 2
    """COLMAP threads for extraction, matching and mapping (fixed, so reruns agree within tolerance)."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of COLMAP's random number generators (RANSAC, mapping)."""
    keep_database: bool = False
    """Keep COLMAP's ``database.db`` (features, matches) beside the model, for the COLMAP GUI."""

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.camera_model not in SUPPORTED_MODELS:
            raise ValueError(f"{self.fix_prefix}camera_model must be one of {', '.join(SUPPORTED_MODELS)}, "
                             f"got {self.camera_model!r}")
        if self.loop_detection and not self.vocab_tree_path:
            raise ValueError(f"{self.fix_prefix}loop_detection needs vocab_tree_path: a COLMAP vocabulary-tree file "
                             "(e.g. vocab_tree_flickr100K_words32K.bin from colmap.github.io), which is never "
                             "downloaded here; set vocab_tree_path to a local copy or turn loop_detection off")
