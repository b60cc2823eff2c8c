"""A radiance field of the environment from the aligned onboard frames (paper Sec. V-A (iv)):
a coarse-to-fine voxel field in pure PyTorch (CPU or CUDA), trained on the COLMAP-registered
frames with their poses in the robot frame, every k-th frame held out.

Metrics (measured by :mod:`tubenerf_flow.nerf.evaluate`): held-out PSNR at 128×96 and at the
training resolution, SSIM, ``render_fps`` (held-out views at 128×96 per second, best of 3 passes,
after the one-time render cache: ``render_cache_s``) and ``render_fps_64x48`` (the same at 64×48, what
the quick profile's student reads), and, for the built-in world, ``psnr_tube_db``:
NeRF renders against world renders at states sampled inside the tube around the trajectory —
exactly the views the augmentation will ask for. What ran: ``steps_per_level``, ``levels_reached``,
``voxel_m_reached``, ``samples_per_ray`` (training, per level) and ``render_occupancy`` (the open
share of the box, what rendering samples); ``load_dependent`` is true when a wall-clock cap
(``time_budget_s``) was asked for.

The work is a step budget (``steps`` per level), so the field does not depend on the machine's load:
the same inputs give the same bytes on CPU. The stage fails (exit 1) when the held-out PSNR falls
below ``min_psnr_db``, the SSIM below ``min_ssim`` or the detail ratio (``detail_ratio_holdout``: mean
|∇I| of the renders over the truth's) below ``min_detail_ratio``, rather than hand a blurred field to
everything below it; ``ssim_holdout_blur2px`` and ``detail_ratio_holdout_blur2px`` say what the truth
blurred by 2 px scores, the reference a field must beat.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.nerf.config import NerfConfig  # no torch: loading a stage stays cheap

VERSIONS = ("torch", "numpy")
USES_DEVICE = True


@dataclass(frozen=True)
class Params(NerfConfig):
    """The voxel levels, step schedule, losses and sampling of ``nerf.config.NerfConfig`` (documented
    and checked there), plus:"""

    time_budget_s: Annotated[float, Range(0)] = 0.0
    """Opt-in cap on the training wall time (0 = none, the default: ``steps`` alone say how long it
    trains). A capped fit depends on the machine's load (a busy machine skips levels), so its metrics
    say ``load_dependent: true``."""
    min_psnr_db: Annotated[float, Range(0)] = 20.0
    """Quality floor: the stage fails when the held-out PSNR at 128×96 is below it (0 = no floor)."""
    min_ssim: Annotated[float, Range(0, 1)] = 0.85
    """Quality floor: the stage fails when the held-out SSIM at 128×96 is below it (0 = no floor). PSNR
    flatters a plain room: a field that smoothed its planks away scored 31.8 dB there, SSIM 0.80 (its
    frames blurred by 2 px: 0.82); the quick glyph room's field scores 0.94, its frames blurred 0.44."""
    min_detail_ratio: Annotated[float, Range(0, 2)] = 0.5
    """Quality floor: the stage fails when the held-out renders keep less than this share of the truth's fine
    detail, the mean image gradient |∇I| of the render over the truth's at 128×96 (0 = no floor). In the glyph
    room the frames blurred by 0.5 px keep 0.74 of it, by 1 px 0.40, by 2 px 0.21."""
    holdout_every: Annotated[int, Range(2)] = 8
    """Hold out every k-th registered frame for evaluation."""
    box_margin_m: Annotated[float, Range(0)] = 0.3
    """Margin of the scene box around the cameras and the robust extent of the sparse points (m)."""
    tube_views: Annotated[int, Range(0)] = 32
    """Views sampled inside the tube for psnr_tube_db (built-in world only; 0 = skip)."""
    threads: Annotated[int, Range(1)] = 2
    """torch CPU threads."""


def run(ctx: Context, params: Params, align: Artifact, demo: Artifact, tube: Artifact) -> None:
    import time

    import numpy as np
    import torch

    from tubenerf_flow.logs.demo_log import decode_jpeg
    from tubenerf_flow.nerf.evaluate import EVAL_WH, evaluate_holdout, holdout_mask, level_seconds, side_by_side
    from tubenerf_flow.nerf.field import scene_box
    from tubenerf_flow.nerf.io import save
    from tubenerf_flow.nerf.train import fit
    from tubenerf_flow.camera import Camera

    torch.set_num_threads(params.threads)
    a = align.json("align.json")
    cam = Camera.from_json(a["camera"])
    T = np.array(a["T_IC"])
    images = np.stack([decode_jpeg((align.path / "images" / f"{j:06d}.jpg").read_bytes()) for j in a["demo_image_index"]])
    hold = holdout_mask(len(T), params.holdout_every)
    box = scene_box(T[:, :3, 3], np.array(a["points_xyz"]), params.box_margin_m)
    cfg = params.config()

    stamps: list[tuple[int, float]] = []

    def progress(step, total_steps, loss):
        stamps.append((step, time.perf_counter()))
        ctx.emit({"event": "task", "stage": ctx.stage, "desc": "steps", "total": total_steps, "done": step})

    t0 = time.perf_counter()
    field = fit(images[~hold], T[~hold], cam, box, cfg, device=ctx.device,
                time_budget_s=params.time_budget_s or None, progress=progress)
    train_s = time.perf_counter() - t0
    ran = field.fit_report["steps"]
    save(field, ctx.out, cam, cfg)
    ev = evaluate_holdout(field, images[hold], T[hold], cam, params.train_width or cam.width)
    ctx.metrics.update(ev.metrics)
    ctx.metrics.update(train_s=round(train_s, 1), holdout_frames=int(hold.sum()), train_frames=int((~hold).sum()),
                       model_mb=round(sum(f.stat().st_size for f in ctx.out.iterdir()) / 1e6, 2), steps=sum(ran),
                       steps_configured=sum(params.steps), steps_per_level=ran, levels_reached=len(ran),
                       voxel_m_reached=field.fit_report["voxel_m"][-1],
                       samples_per_ray=[round(v, 2) for v in field.fit_report["samples_per_ray"]],
                       render_occupancy=round(field.fit_report["render_occupancy"], 5),
                       level_s=level_seconds(stamps, ran, t0, t0 + train_s),
                       load_dependent=bool(params.time_budget_s))
    _check_floors(ctx.metrics, params, ran)
    side_by_side(ctx.out / "holdout.png", ev.truth[:6], ev.pred[:6])
    if params.tube_views:
        ctx.metrics.update(_tube_psnr(ctx, params, field, cam.scaled(*EVAL_WH), demo, tube))


def _check_floors(m: dict, params: Params, ran: list[int]) -> None:
    """Held-out PSNR, SSIM and detail ratio against their floors; every failure named in one message."""
    from tubenerf_flow.flow import QualityError

    psnr_db, ssim, detail = m["psnr_holdout_db"], m["ssim_holdout"], m["detail_ratio_holdout"]
    ref = (f"the field scores {psnr_db:.2f} dB, SSIM {ssim:.3f}, detail {detail:.2f}; the held-out frames "
           f"blurred by 2 px score SSIM {m['ssim_holdout_blur2px']:.3f}, detail {m['detail_ratio_holdout_blur2px']:.2f}")
    failed = []
    if params.min_psnr_db and not psnr_db >= params.min_psnr_db:
        failed.append(f"held-out PSNR {psnr_db:.2f} dB is below the floor nerf.min_psnr_db = {params.min_psnr_db:g} dB")
    if params.min_ssim and not ssim >= params.min_ssim:
        failed.append(f"held-out SSIM {ssim:.3f} is below the floor nerf.min_ssim = {params.min_ssim:g}")
    if params.min_detail_ratio and not detail >= params.min_detail_ratio:
        failed.append(f"the renders keep {detail:.2f} of the held-out frames' detail (mean |∇I|), below the floor "
                      f"nerf.min_detail_ratio = {params.min_detail_ratio:g}")
    if failed:
        raise QualityError(f"nerf: {'; '.join(failed)} ({ref}; steps per level {ran} of {list(params.steps)}); "
                           "check colmap's and align's metrics, train longer or finer (nerf.steps, nerf.voxel_m), "
                           "or lower the floor")


def _tube_psnr(ctx, params, field, cam, demo: Artifact, tube: Artifact) -> dict:
    """psnr_tube_db at states sampled inside the tube along the demo (built-in world only)."""
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.imitation.tube_views import tube_psnr
    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap

    log = read_demo_mcap(demo.path / "demo.mcap")
    world = builtin_world(log)
    if world is None:
        return {}
    design = TubeDesign.from_json(tube.json("tube.json"))
    db = tube_psnr(field, cam, log, design, world, params.tube_views, params.seed, ctx.out / "tube_views.png")
    return {"psnr_tube_db": round(db, 3)}


def view(rec, art: Artifact) -> list:
    import cv2
    import rerun.blueprint as rrb

    from tubenerf_flow.logs.rerun_view import log_rgb

    for name in ("holdout", "tube_views"):
        f = art.path / f"{name}.png"
        if f.exists():
            log_rgb(rec, f"nerf/{name}", cv2.imread(str(f))[..., ::-1])
    return [rrb.Spatial2DView(origin="nerf/holdout", name=f"held-out | NeRF  {art.metrics.get('psnr_holdout_db')} dB"),
            rrb.Spatial2DView(origin="nerf/tube_views", name=f"tube views | NeRF  {art.metrics.get('psnr_tube_db')} dB")]
