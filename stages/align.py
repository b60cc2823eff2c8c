"""COLMAP frame to the robot's world frame: a robust Sim(3) between COLMAP camera centres and the
state estimator's camera centres (body pose ∘ extrinsic), as EVO does (paper Sec. V-A (iii))."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range

VERSIONS = ("numpy", "scipy")


@dataclass(frozen=True)
class Params:
    threshold_m: Annotated[float, Range(0)] = 0.0
    """RANSAC inlier threshold on camera centres (m); 0 picks it by least median of squares."""
    refine: bool = True
    """After RANSAC, refit on the inliers with the estimator's attitude and all its position
    samples (``vision.align.refine_with_trajectory``); False keeps the plain Umeyama fit."""
    iterations: Annotated[int, Range(1)] = 300
    """RANSAC iterations."""
    seed: Annotated[int, Range(0)] = 0
    """RANSAC seed."""
    max_ate_m: Annotated[float, Range(0)] = 0.5
    """Quality floor: the stage fails when the aligned cameras are further than this (RMSE, m) from
    the estimator's (0 = no floor). On the tiny profile they are 1.3 cm from it with the
    mocap-grade estimator (``demo.noise_scale = 0.05``), a figure that grows with the estimator's own
    error (σ = 0.2 m at ``noise_scale = 1``); a wrong alignment is off by metres, the room's size."""
    min_inlier_ratio: Annotated[float, Range(0, 1)] = 0.9
    """Quality floor: the stage fails when fewer than this fraction of COLMAP's registered cameras agree
    with the estimator after the alignment (RANSAC inliers; 0 = no floor). A frame is an outlier when it
    is far beyond the others' spread (3 robust σ), so a sound model keeps them all: the tiny built-in room
    24 of 24, the same room without texture 18 of 22 (its cameras 3.9 cm from the truth, against 0.3 cm)."""


def run(ctx: Context, params: Params, colmap: Artifact, demo: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.flow import StageError
    from tubenerf_flow.logs.mcap_io import read_demo_mcap
    from tubenerf_flow.vision.align import (AlignmentError, interp_poses, align_poses, apply_sim3_to_poses,
                                            ate_rmse_m, refine_with_trajectory, rotation_rmse_deg,
                                            write_transforms_json)
    from tubenerf_flow.vision.colmap import load_result

    log = read_demo_mcap(demo.path / "demo.mcap")
    res = load_result(colmap.path)
    frames = colmap.json("frames.json")
    reg = np.array(res.registered)
    img_idx = np.array(frames["demo_image_index"])[reg]
    t_img = log.image_t_s[img_idx]
    T_est_dense = log.est_T_IB @ log.T_BC
    T_est = interp_poses(log.est_t_s, T_est_dense, t_img)
    T_col = np.array([res.T_wc[i] for i in reg])
    try:
        fit, _ = align_poses(T_col, T_est, threshold_m=params.threshold_m or None,
                             iterations=params.iterations, rng=np.random.default_rng(params.seed))
        keep = fit.inliers
        if keep.sum() < 3:
            raise AlignmentError(f"only {int(keep.sum())} of {len(keep)} frames agree with the estimator")
        sim3 = refine_with_trajectory(T_col[keep], t_img[keep], T_est_dense, log.est_t_s) if params.refine \
            else fit.sim3
    except AlignmentError as e:
        raise StageError(f"align: {e}") from None
    reg, img_idx, t_img, T_est, T_col = reg[keep], img_idx[keep], t_img[keep], T_est[keep], T_col[keep]
    T_robot = apply_sim3_to_poses(sim3, T_col)
    (ctx.out / "images").mkdir()
    paths = []
    for j in img_idx:
        (ctx.out / "images" / f"{j:06d}.jpg").write_bytes(log.images_jpeg[j])
        paths.append(f"images/{j:06d}.jpg")
    ctx.write_json("align.json", {
        "sim3": sim3.to_json(), "convention": "camera-to-world T_IC, OpenCV camera (x right, y down, z forward), "
        "robot world frame (z up)", "camera": res.camera.to_json(), "demo_image_index": img_idx.tolist(),
        "t_s": t_img.tolist(), "T_IC": T_robot.tolist(), "outlier_frames": int((~keep).sum()),
        "points_xyz": sim3.apply(res.points_xyz).tolist(), "points_rgb": res.points_rgb.tolist()})
    write_transforms_json(ctx.out / "transforms.json", res.camera, T_robot, paths)
    ctx.metrics.update(ate_rmse_m=round(float(ate_rmse_m(T_robot, T_est)), 5), scale=round(float(sim3.s), 6),
                       rot_rmse_deg=round(float(rotation_rmse_deg(T_robot, T_est)), 4),
                       frames=int(len(reg)), outlier_frames=int((~keep).sum()))
    if log.has_ground_truth:
        T_gt = interp_poses(log.gt_t_s, log.gt_T_IB, t_img) @ log.T_BC
        ctx.metrics["ate_gt_rmse_m"] = round(float(ate_rmse_m(T_robot, T_gt)), 5)
        ctx.metrics["rot_gt_rmse_deg"] = round(float(rotation_rmse_deg(T_robot, T_gt)), 4)
    _check_floors(ctx.metrics, params, len(keep), sim3.s, res.warnings)


def _check_floors(m: dict, params: Params, registered: int, scale: float, colmap_warnings) -> None:
    """The aligned cameras against the estimator's: how many agree, and how far they are."""
    from tubenerf_flow.flow import QualityError

    warned = "".join(f"; colmap warned: {w}" for w in colmap_warnings)
    agree = m["frames"] / registered
    if not agree >= params.min_inlier_ratio:
        raise QualityError(f"align: {m['frames']} of COLMAP's {registered} registered cameras ({agree:.0%}) agree with "
                           f"the estimator after the alignment, below the floor align.min_inlier_ratio = "
                           f"{params.min_inlier_ratio:g} ({m['outlier_frames']} outliers; the inliers are "
                           f"{m['ate_rmse_m']:.3f} m RMSE from it){warned}; check colmap's metrics (reproj_px, points, "
                           "warnings) and the demo's extrinsic, or lower the floor")
    ate = m["ate_rmse_m"]
    if params.max_ate_m and not ate <= params.max_ate_m:
        raise QualityError(f"align: cameras {ate:.3f} m RMSE from the estimator's, above the floor align.max_ate_m = "
                           f"{params.max_ate_m:g} m ({m['frames']} frames, scale {scale:.3g}){warned}; check colmap's "
                           "metrics (registered, reproj_px) and the demo's extrinsic, or raise the floor")


def view(rec, art: Artifact) -> list:
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    a = art.json("align.json")
    T = np.array(a["T_IC"])
    rec.log("align/points", rr.Points3D(np.array(a["points_xyz"]), colors=np.array(a["points_rgb"], np.uint8),
                                        radii=0.01), static=True)
    rec.log("align/colmap_cameras", rr.LineStrips3D([T[:, :3, 3]], colors=[[255, 120, 0]]), static=True)
    rec.log("align/colmap_cameras/centres", rr.Points3D(T[:, :3, 3], radii=0.02, colors=[[255, 120, 0]]), static=True)
    return [rrb.Spatial3DView(origin="align", name="COLMAP poses in the robot frame")]
