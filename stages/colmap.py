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
from typing import Annotated, ClassVar

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.vision.colmap_config import ColmapOptions  # no numpy: loading a stage stays cheap

VERSIONS = ("pycolmap", "opencv-python-headless")


@dataclass(frozen=True)
class Params(ColmapOptions):
    """Every setting and floor of ``vision.colmap_config.ColmapOptions`` (documented and checked there),
    plus:"""

    fix_prefix: ClassVar[str] = "colmap."
    frames: Annotated[int, Range(3)] = 100
    """Mapping frames, sampled evenly over the demo's images (the paper used about 100)."""
    use_calibration_prior: bool = True
    """Start from the MCAP's camera calibration."""

    def __post_init__(self):
        super().__post_init__()
        if not self.refine_intrinsics and not self.use_calibration_prior:
            raise ValueError("refine_intrinsics=false needs use_calibration_prior=true (there is nothing to keep)")


def run(ctx: Context, params: Params, demo: Artifact) -> None:
    import tempfile
    from pathlib import Path

    import numpy as np

    from tubenerf_flow.flow import StageError
    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap
    from tubenerf_flow.vision.colmap import ColmapError, ColmapInputError, reconstruct

    log = read_demo_mcap(demo.path / "demo.mcap")
    pick = np.unique(np.linspace(0, log.n_images - 1, min(params.frames, log.n_images)).round().astype(int))
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for i in pick:
            f = Path(tmp) / f"{i:06d}.jpg"
            f.write_bytes(log.images_jpeg[i])
            files.append(f)
        ctx.log.info("COLMAP on %d of %d frames", len(files), log.n_images)
        try:
            res = reconstruct(files, ctx.out, log.camera if params.use_calibration_prior else None, params)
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
