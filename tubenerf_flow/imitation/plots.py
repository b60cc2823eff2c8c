"""The stages' reports: PNG plots (matplotlib, Agg) and Markdown tables. They only read results."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _figure(figsize, dpi: int = 110):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def plot_rounds(rounds_log: list[dict], curves: dict, path: str | Path, title: str) -> Path:
    """PNG: per-epoch losses across rounds (round boundaries marked) and, per environment, the
    quick score's episode length against demonstrations and against training epochs so far (not
    wall time, which would make the PNG depend on how busy the machine was: the manifest's
    ``rounds_log`` metric has the seconds)."""
    fig = _figure((13, 3.6))
    ax = fig.subplots(1, 3)
    ep = np.arange(1, len(curves["train_loss"]) + 1)
    ax[0].plot(ep, curves["train_loss"], ".-", label="train")
    if np.any(np.isfinite(curves["val_loss"])):
        ax[0].plot(ep, curves["val_loss"], ".-", label="validation")
    for b in np.flatnonzero(np.diff(curves["round"])) + 1.5:
        ax[0].axvline(b, color="0.6", ls=":", lw=1)
    ax[0].set(yscale="log", xlabel="epoch (all rounds)", ylabel="loss", title=title)
    ax[0].legend(fontsize=7)
    envs = sorted({e for r in rounds_log for e in r.get("score", {})})
    epochs_so_far = np.cumsum([r["epochs"] for r in rounds_log])
    for env in envs:
        scored = [i for i, r in enumerate(rounds_log) if env in r.get("score", {})]
        length = [rounds_log[i]["score"][env]["episode_length_mean"] for i in scored]
        ax[1].plot([rounds_log[i]["demos"] for i in scored], length, "o-", label=env)
        ax[2].plot(epochs_so_far[scored], length, "o-", label=env)
    ax[1].set(xlabel="demonstrations", ylabel="episode length (steps)", title="NeRF-camera simulator score")
    ax[2].set(xlabel="training epochs, all rounds so far", ylabel="episode length (steps)")
    for a in ax[1:]:
        a.grid(alpha=0.3)
        if envs:
            a.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def image_grid(path: str | Path, images: np.ndarray, cols: int = 8) -> None:
    """PNG: ``images`` (n, H, W, 3) uint8 RGB tiled ``cols`` to a row on white (nothing for n = 0)."""
    import cv2

    n = len(images)
    if n == 0:
        return
    rows = -(-n // cols)
    h, w = images.shape[1:3]
    canvas = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for i, im in enumerate(images):
        canvas[(i // cols) * h:(i // cols + 1) * h, (i % cols) * w:(i % cols + 1) * w] = im
    cv2.imwrite(str(path), canvas[..., ::-1])


def plot_inside_counts(path: str | Path, counts: np.ndarray, x_bar: np.ndarray) -> None:
    """PNG: real observations inside the tube per step, and the same along x̄* (top view)."""
    fig = _figure((10, 3.5))
    ax = fig.subplots(1, 2)
    ax[0].plot(counts)
    ax[0].set(xlabel="step t", ylabel="real observations with x̂ in x̄*_t ⊕ Z", title="tube-guided real views")
    sc = ax[1].scatter(x_bar[:, 0], x_bar[:, 1], c=counts, s=8, cmap="viridis")
    ax[1].set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title="count along x̄*")
    fig.colorbar(sc, ax=ax[1])
    fig.tight_layout()
    fig.savefig(path)


def evaluation_report(out: Path, results: list[dict], rows: list[dict], x_des: np.ndarray, design) -> None:
    """``rollouts.png`` (top views, student against the reference and X), ``bars.png`` (success
    and episode length) and ``report.md`` in ``out``."""
    from matplotlib.patches import Rectangle

    envs = [r["env"] for r in results]
    fig = _figure((6 * len(envs), 4))
    axes = fig.subplots(1, len(envs), squeeze=False)
    for ax, env in zip(axes[0], envs):
        ax.plot(x_des[:, 0], x_des[:, 1], "k--", lw=1, label="reference")
        for i, r in enumerate([r for r in rows if r["env"] == env]):
            xy = np.array(r["xy"])
            ax.plot(xy[:, 0], xy[:, 1], color="tab:green" if r["success"] else "tab:red", lw=0.8,
                    label="student" if i == 0 else None)
        ax.add_patch(Rectangle(design.x.lo[:2], *(design.x.hi[:2] - design.x.lo[:2]), fill=False, color="gray"))
        ax.set(title=f"{env}: top view", xlabel="x (m)", ylabel="y (m)", aspect="equal")
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "rollouts.png")
    fig = _figure((9, 3.5))
    ax = fig.subplots(1, 2)
    ax[0].bar(envs, [r["success_rate"] * 100 for r in results], color="tab:blue")
    ax[0].set(ylabel="success rate (%)", ylim=(0, 105))
    ax[1].bar(envs, [r["episode_length_mean"] for r in results], color="tab:orange")
    ax[1].set(ylabel="mean episode length (steps)", ylim=(0, results[0]["steps"] * 1.05))
    fig.tight_layout()
    fig.savefig(out / "bars.png")
    lines = ["# Closed-loop evaluation", "", *results_table(results), "", *nerf_coverage(results, rows),
             "![rollouts](rollouts.png)", "", "![success and episode length](bars.png)", ""]
    (out / "report.md").write_text("\n".join(lines))


def nerf_coverage(results: list[dict], rows: list[dict]) -> list[str]:
    """Markdown: in the NeRF camera, per episode, the share of frames rendered far from every
    training view, beside what the NeRF scores held out and inside the tube (nothing otherwise)."""
    if not rows or "nerf_far_share" not in rows[0]:
        return []
    r0 = results[0]
    scores = ", ".join(f"{name} {r0[k]:.2f} dB" for k, name in (("psnr_holdout_db", "held out"),
                                                                 ("psnr_tube_db", "inside the tube")) if k in r0)
    lines = ["## Where the NeRF camera leaves what it has seen", "",
             f"The student's images are rendered from the NeRF ({scores or 'no PSNR recorded'}). A frame is far "
             "when its camera centre is farther than `evaluate.far_m` from every training view: there the "
             "images are extrapolated, and the simulator's verdict is weaker.", "",
             "| env | seed | success | far frames | farthest (m) |", "|---|---|---|---|---|"]
    lines += [f"| {r['env']} | {r['seed']} | {'yes' if r['success'] else 'no'} | {100 * r['nerf_far_share']:.0f} % | "
              f"{r['nerf_far_max_m']:.2f} |" for r in rows]
    return lines + [""]


def results_table(results: list[dict], label: str = "") -> list[str]:
    """Markdown rows of evaluation results (with a leading variant column when ``label`` is given)."""
    cols = ["method", "N_samples", "task", "env", "camera", "success", "episode length", "expert gap", "RMSE x/y/z (m)",
            "expert success"]
    cols = ["variant"] * bool(label) + cols
    lines = ["| " + " | ".join(cols) + " |", "|---" * len(cols) + "|"]
    for r in results:
        lines.append((f"| {label} " if label else "") +
                     f"| {r['method']} | {r.get('n_samples', '?')} | {r.get('trajectory', '?')} | {r['env']} | {r.get('camera', 'world')} | "
                     f"{100 * r['success_rate']:.0f} % | "
                     f"{r['episode_length_mean']:.0f} | {100 * r['expert_gap']:.1f} % | "
                     f"{' / '.join(f'{v:.2f}' for v in r['rmse_m'])} | {100 * r['expert_success_rate']:.0f} % |")
    return lines


def result_rows(results: list[dict], label: str = "") -> list[dict]:
    """The rows a run prints (and ``--json`` carries): per environment, the camera, success and the
    expert's, the expert gap and the position RMSE (m, the norm over x, y, z)."""
    return [{"variant": label or "(base)", "method": r["method"], "env": r["env"], "camera": r.get("camera", "world"),
             "episodes": r["episodes"], "success_pct": round(100 * r["success_rate"], 1),
             "expert_success_pct": round(100 * r["expert_success_rate"], 1),
             "gap_pct": round(100 * r["expert_gap"], 1), "rmse_m": round(float(np.linalg.norm(r["rmse_m"])), 4),
             "far_pct": round(100 * r["nerf_far_share_mean"], 1) if "nerf_far_share_mean" in r else None}
            for r in results]


def camera_differences(variants: list[tuple[str, list[dict]]]) -> list[dict]:
    """For variants that differ only in ``evaluate.camera``: the NeRF camera's rows minus the world
    camera's, per environment (how far the NeRF simulator's verdict stands in for the real camera)."""
    import re

    def base(label: str) -> str:
        return re.sub(r"(^|[ ,]+)evaluate\.camera=\w+", "", label).strip(", ")

    by = {(base(label), r["env"], r.get("camera", "world")): r for label, results in variants for r in results}
    out = []
    for (b, env, cam), nerf in by.items():
        world = by.get((b, env, "world"))
        if cam != "nerf" or world is None:
            continue
        w, n = result_rows([world])[0], result_rows([nerf])[0]
        out.append({"variant": b or "(base)", "method": n["method"], "env": env, "camera": "nerf-world",
                    "episodes": n["episodes"],
                    **{k: round(n[k] - w[k], 4 if k == "rmse_m" else 1)
                       for k in ("success_pct", "expert_success_pct", "gap_pct", "rmse_m")}, "far_pct": None})
    return out


def sweep_table(variants: list[tuple[str, list[dict], Path]]) -> str:
    """One Markdown report of a sweep: every variant's results in one table, then their reports."""
    lines = ["# Closed-loop evaluation of a sweep", ""]
    for i, (label, results, _) in enumerate(variants):
        rows = results_table(results, label or "(base)")
        lines += rows if i == 0 else rows[2:]
    diffs = camera_differences([(label, results) for label, results, _ in variants])
    if diffs:
        lines += ["", "## The NeRF camera against the world camera (same episodes)", "",
                  "| variant | env | success (pp) | expert success (pp) | expert gap (pp) | RMSE (m) |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {d['variant']}: nerf - world | {d['env']} | {d['success_pct']:+.1f} | {d['expert_success_pct']:+.1f} | "
                  f"{d['gap_pct']:+.1f} | {d['rmse_m']:+.4f} |" for d in diffs]
    lines += ["", "Per-variant reports, rollouts and plots:", ""]
    lines += [f"- {label or '(base)'}: {folder / 'report.md'}" for label, _, folder in variants]
    return "\n".join(lines) + "\n"
