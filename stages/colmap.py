"""Camera intrinsics and poses from the demo's onboard frames by COLMAP (paper Sec. V-A (ii)).

CPU SIFT, sequential matching, incremental mapping, one OPENCV (radial-tangential) camera
seeded with the MCAP calibration; the largest reconstruction is kept. Writes the standard
sparse model (``sparse/0``, opens in the COLMAP GUI), ``colmap.json`` and ``frames.json``.

The floors judge the reconstruction, not its inputs: frames registered, reprojection error, 3D
points, track length (exit 2, naming the figure, the floor and the parameter). A thin model at
``first_octave = 0`` is rebuilt once at -1 before it is refused; a low SIFT keypoint count is a
warning (``median_keypoints``, ``warnings``), not a refusal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tubenerf_flow.flow import Artifact, Context

VERSIONS = ("pycolmap", "opencv-python-headless")


@dataclass(frozen=True)
class Params:
    frames: int = 100
    """Mapping frames, sampled evenly over the demo's images (the paper used about 100)."""
    overlap: int = 10
    """Sequential matching: each frame is matched with this many following frames."""
    loop_detection: bool = False
    """Sequential matching with vocabulary-tree loop detection (needs vocab_tree_path)."""
    vocab_tree_path: str = ""
    """A COLMAP vocabulary-tree file for loop detection (never downloaded)."""
    camera_model: Literal["OPENCV", "PINHOLE", "SIMPLE_RADIAL", "RADIAL"] = "OPENCV"
    """COLMAP camera model; OPENCV is the paper's RADTAN."""
    use_calibration_prior: bool = True
    """Start from the MCAP's camera calibration."""
    refine_intrinsics: bool = True
    """Let bundle adjustment refine the focal length (False keeps the calibration)."""
    refine_distortion: bool = False
    """Let bundle adjustment also refine the distortion (only with refine_intrinsics); False keeps the
    calibration's. On the quick demo at first_octave 0, refining it put the aligned cameras 4.9 mm
    from the truth (focal 0.3 % off) against 2.2 mm (focal 0.13 %) keeping it; at first_octave -1,
    refining both gave 2.0 mm. Turn it on for a camera whose calibration has no distortion model."""
    ba_global_ratio: float = 1.4
    """The mapper's global bundle adjustment runs each time the registered frames (or points) grow
    by this factor (COLMAP's default 1.1); the final one always runs. With ba_global_iterations = 30
    it cut the quick demo's mapping from 106 to 74 CPU s at first_octave -1 (26 to 19 at 0), the
    cameras as far from the truth (2.0 mm both)."""
    ba_global_iterations: int = 30
    """Solver iterations of each global bundle adjustment (COLMAP's default 50)."""
    max_features: int = 4096
    """SIFT features per image."""
    first_octave: int = 0
    """SIFT's first octave: 0 extracts at the frames' resolution; -1 (COLMAP's default) upsamples
    them 2x first: on the quick demo (100 frames, 640x480) 55 CPU s of extraction and 59 of matching
    (2,600 keypoints a frame) against 15 and 13 at 0 (1,650). Small frames want -1 (the tiny
    profile's 320x240)."""
    init_min_tri_angle_deg: float = 8.0
    """Smallest triangulation angle of the mapper's initial pair (COLMAP's default, 16°, warped
    short flights of the built-in world)."""
    min_registered_ratio: float = 0.9
    """Floor: fail (exit 2) when fewer than this fraction of the frames register."""
    max_reproj_px: float = 1.5
    """Floor: fail (exit 2) when the mean reprojection error is above this (px; 0 = none). The built-in
    world gives 0.24-0.33 px (tiny) and 0.32 px (quick), a realistic room 0.51-0.63 px."""
    min_points: int = 500
    """Floor: fail (exit 2) when the model has fewer 3D points than this (0 = none). The tiny profile's 24 frames
    give 3,555; the tiny room without texture 355 (cameras 3.9 cm off); a realistic room's 100 frames 702 at
    first_octave 0 (cameras 5.9 mm off)."""
    min_track_length: float = 3.0
    """Floor: fail (exit 2) when the points' mean track length (frames that observe each) is below this (0 = none);
    the built-in world gives 6.4-8.1."""
    min_median_keypoints: int = 0
    """Optional floor: fail (exit 2) when the median frame has fewer SIFT keypoints than this even though the
    reconstruction passes the floors above (0 = none, the default: a count of keypoints is a proxy; below 300 it
    is a warning in the log and in the metrics' ``warnings``)."""
    retry_first_octave: bool = True
    """When a floor fails at first_octave = 0, rerun extraction, matching and mapping once at -1 (SIFT on the
    frames upsampled 2x) and judge that (metrics ``retried``, ``first_octave_used``)."""
    threads: int = 2
    """COLMAP threads (fixed, so reruns agree within tolerance)."""
    seed: int = 0
    """COLMAP's random seed."""

    def __post_init__(self):
        if self.frames < 3:
            raise ValueError(f"frames must be >= 3, got {self.frames}")
        if self.overlap < 1:
            raise ValueError(f"overlap must be >= 1, got {self.overlap}")
        if not 0 < self.min_registered_ratio <= 1:
            raise ValueError(f"min_registered_ratio must be in (0, 1], got {self.min_registered_ratio}")
        if self.max_features < 64 or self.threads < 1 or self.seed < 0:
            raise ValueError(f"max_features >= 64, threads >= 1 and seed >= 0 required, got "
                             f"{self.max_features}, {self.threads}, {self.seed}")
        if not 0 < self.init_min_tri_angle_deg < 90:
            raise ValueError(f"init_min_tri_angle_deg must be in (0, 90), got {self.init_min_tri_angle_deg}")
        if self.min_median_keypoints < 0 or self.min_points < 0:
            raise ValueError(f"min_median_keypoints and min_points must be >= 0, got {self.min_median_keypoints}, "
                             f"{self.min_points}")
        if not 0 <= self.max_reproj_px <= 100 or not 0 <= self.min_track_length <= 1000:
            raise ValueError(f"max_reproj_px in [0, 100] and min_track_length in [0, 1000] required, got "
                             f"{self.max_reproj_px}, {self.min_track_length}")
        if self.first_octave not in (-1, 0):
            raise ValueError(f"first_octave must be -1 or 0, got {self.first_octave}")
        if not 1 < self.ba_global_ratio <= 10 or self.ba_global_iterations < 1:
            raise ValueError(f"ba_global_ratio in (1, 10] and ba_global_iterations >= 1 required, got "
                             f"{self.ba_global_ratio}, {self.ba_global_iterations}")
        if not self.refine_intrinsics and not self.use_calibration_prior:
            raise ValueError("refine_intrinsics=false needs use_calibration_prior=true (there is nothing to keep)")
        if self.loop_detection and not self.vocab_tree_path:
            raise ValueError("loop_detection needs vocab_tree_path: a COLMAP vocabulary-tree file")


def run(ctx: Context, params: Params, demo: Artifact) -> None:
    import tempfile
    from pathlib import Path

    import numpy as np

    from tubenerf_flow.flow import StageError
    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap
    from tubenerf_flow.vision.colmap import ColmapError, ColmapInputError, ColmapOptions, reconstruct

    log = read_demo_mcap(demo.path / "demo.mcap")
    pick = np.unique(np.linspace(0, log.n_images - 1, min(params.frames, log.n_images)).round().astype(int))
    opts = ColmapOptions(camera_model=params.camera_model, max_num_features=params.max_features,
                         first_octave=params.first_octave, ba_global_ratio=params.ba_global_ratio,
                         ba_global_max_num_iterations=params.ba_global_iterations,
                         sequential_overlap=params.overlap, loop_detection=params.loop_detection,
                         vocab_tree_path=params.vocab_tree_path or None,
                         min_registered_ratio=params.min_registered_ratio, num_threads=params.threads,
                         min_median_keypoints=params.min_median_keypoints, max_reproj_px=params.max_reproj_px,
                         min_points=params.min_points, min_track_length=params.min_track_length,
                         retry_first_octave=params.retry_first_octave, fix_prefix="colmap.",
                         seed=params.seed, keep_database=False, init_min_tri_angle_deg=params.init_min_tri_angle_deg,
                         refine_focal_length=params.refine_intrinsics,
                         refine_distortion=params.refine_intrinsics and params.refine_distortion)
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for i in pick:
            f = Path(tmp) / f"{i:06d}.jpg"
            f.write_bytes(log.images_jpeg[i])
            files.append(f)
        ctx.log.info("COLMAP on %d of %d frames", len(files), log.n_images)
        try:
            res = reconstruct(files, ctx.out, log.camera if params.use_calibration_prior else None, opts)
        except ColmapError as e:
            more = (f"\n  - more frames: -s colmap.frames={min(2 * len(pick), log.n_images)} (now {len(pick)} of the "
                    f"demo's {log.n_images} images)" if len(pick) < log.n_images else "")
            raise StageError(f"colmap: {e}{more}") from None
        except ColmapInputError as e:
            raise StageError(f"colmap: {e}") from None
    ctx.write_json("frames.json", {"demo_image_index": pick.tolist(), "t_s": log.image_t_s[pick].tolist()})
    for w in res.warnings:
        ctx.log.warning("colmap: %s", w)
    ctx.metrics.update(registered=len(res.registered), frames=int(res.total),
                       reproj_px=round(float(res.reprojection_px), 4), points=int(len(res.points_xyz)),
                       mean_track_length=round(res.mean_track_length, 3), median_keypoints=res.median_keypoints,
                       first_octave_used=res.first_octave_used, retried=res.retried, warnings=list(res.warnings),
                       **{f"{k}_s": round(v, 2) for k, v in res.timings_s.items()})
    # against the true camera in the built-in world; a user's flight has only its own calibration to compare with
    focal = "focal_rel_error" if builtin_world(log) is not None else "focal_rel_calibration"
    ctx.metrics[focal] = round(float(res.camera.fx / log.camera.fx - 1), 5)


def view(rec, art: Artifact) -> list:
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    from tubenerf_flow.vision.colmap import load_result

    res = load_result(art.path)
    rec.log("colmap/points", rr.Points3D(res.points_xyz, colors=res.points_rgb, radii=0.01), static=True)
    for i in res.registered:
        rec.log(f"colmap/cameras/{i:04d}", rr.Transform3D(translation=res.T_wc[i][:3, 3], mat3x3=res.T_wc[i][:3, :3]),
                static=True)
        rec.log(f"colmap/cameras/{i:04d}", rr.Pinhole(image_from_camera=res.camera.K, width=res.camera.width,
                                                      height=res.camera.height, camera_xyz=rr.ViewCoordinates.RDF,
                                                      image_plane_distance=0.1), static=True)
    centres = np.array([res.T_wc[i][:3, 3] for i in res.registered])
    rec.log("colmap/trajectory", rr.LineStrips3D([centres]), static=True)
    return [rrb.Spatial3DView(origin="colmap", name="COLMAP sparse model")]
