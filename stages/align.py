"""COLMAP frame to the robot's world frame: a robust Sim(3) between COLMAP camera centres and the
state estimator's camera centres (body pose ∘ extrinsic), as EVO does (paper Sec. V-A (iii))."""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Artifact, Context

VERSIONS = ("numpy", "scipy")


@dataclass(frozen=True)
class Params:
    threshold_m: float = 0.0
    """RANSAC inlier threshold on camera centres (m); 0 picks it by least median of squares."""
    iterations: int = 300
    """RANSAC iterations."""
    seed: int = 0
    """RANSAC seed."""

    def __post_init__(self):
        if self.threshold_m < 0 or self.iterations < 1:
            raise ValueError(f"threshold_m >= 0 and iterations >= 1 required, got {self.threshold_m}, {self.iterations}")


def _interp_poses(t_s, T, query_s):
    """Body poses (K,4,4) at times t_s interpolated at query_s: positions linear, rotations slerp."""
    import numpy as np
    from scipy.spatial.transform import Rotation, Slerp

    q = np.clip(query_s, t_s[0], t_s[-1])
    out = np.tile(np.eye(4), (len(q), 1, 1))
    out[:, :3, :3] = Slerp(t_s, Rotation.from_matrix(T[:, :3, :3]))(q).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(q, t_s, T[:, k, 3])
    return out


def run(ctx: Context, params: Params, colmap: Artifact, demo: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.flow import StageError
    from tubenerf_flow.logs.mcap_io import read_demo_mcap
    from tubenerf_flow.vision.align import (AlignmentError, align_poses, ate_rmse_m, rotation_rmse_deg,
                                            write_transforms_json)
    from tubenerf_flow.vision.colmap import load_result

    log = read_demo_mcap(demo.path / "demo.mcap")
    res = load_result(colmap.path)
    frames = colmap.json("frames.json")
    reg = np.array(res.registered)
    img_idx = np.array(frames["demo_image_index"])[reg]
    t_img = log.image_t_s[img_idx]
    T_est = _interp_poses(log.est_t_s, log.est_T_IB, t_img) @ log.T_BC
    T_col = np.array([res.T_wc[i] for i in reg])
    try:
        fit, T_robot = align_poses(T_col, T_est, threshold_m=params.threshold_m or None,
                                   iterations=params.iterations, rng=np.random.default_rng(params.seed))
    except AlignmentError as e:
        raise StageError(f"align: {e}") from None
    sim3 = fit.sim3
    (ctx.out / "images").mkdir()
    paths = []
    for j in img_idx:
        (ctx.out / "images" / f"{j:06d}.jpg").write_bytes(log.images_jpeg[j])
        paths.append(f"images/{j:06d}.jpg")
    ctx.write_json("align.json", {
        "sim3": sim3.to_json(), "convention": "camera-to-world T_IC, OpenCV camera (x right, y down, z forward), "
        "robot world frame (z up)", "camera": res.camera.to_json(), "demo_image_index": img_idx.tolist(),
        "t_s": t_img.tolist(), "T_IC": T_robot.tolist(), "inliers": fit.inliers.tolist(),
        "points_xyz": sim3.apply(res.points_xyz).tolist(), "points_rgb": res.points_rgb.tolist()})
    write_transforms_json(ctx.out / "transforms.json", res.camera, T_robot, paths)
    ctx.metrics.update(ate_rmse_m=round(float(ate_rmse_m(T_robot, T_est)), 5), scale=round(float(sim3.s), 6),
                       rot_rmse_deg=round(float(rotation_rmse_deg(T_robot, T_est)), 4),
                       inliers=int(fit.inliers.sum()), frames=int(len(reg)))
    if log.has_ground_truth:
        T_gt = _interp_poses(log.gt_t_s, log.gt_T_IB, t_img) @ log.T_BC
        ctx.metrics["ate_gt_rmse_m"] = round(float(ate_rmse_m(T_robot, T_gt)), 5)
        ctx.metrics["rot_gt_rmse_deg"] = round(float(rotation_rmse_deg(T_robot, T_gt)), 4)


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
