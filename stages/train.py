"""The student: a SqueezeNet-style visuomotor policy u = π(I, X_des, o_other) with an auxiliary
state head, trained by behaviour cloning on the training set (paper Sec. V "Student policy" and the
training footnote of Sec. VI-A: Adam, lr 1e-3, batch 32, ≤ 50 epochs, stop after 7 without
improvement). Exports ONNX and checks it against PyTorch.

A method is a preset of the whole graph (``pipeline.toml [presets."train.method"]``):
``bc`` trains on the single demonstration alone (render.n_samples = 0), ``tn50-bc`` and
``tn100-bc`` on the demonstration plus Tube-NeRF augmentation with N_samples = 50 or 100.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tubenerf_flow.flow import Artifact, Context

VERSIONS = ("torch", "numpy", "onnx", "onnxruntime")
USES_DEVICE = True


@dataclass(frozen=True)
class Params:
    method: Literal["bc", "tn50-bc", "tn100-bc"] = "tn100-bc"
    """Imitation method (a preset: it also sets render.n_samples, see pipeline.toml)."""
    arch: Literal["squeezenet", "small"] = "squeezenet"
    """Image encoder: the paper's SqueezeNet 1.1 (BatchNorm fire modules) or a 5-layer CNN."""
    horizon_stride: int = 3
    """Give the network every k-th point of X_des (always the first and the last)."""
    max_epochs: int = 50
    """Epoch limit (paper: 50)."""
    patience: int = 7
    """Stop when the validation loss has not improved for this many epochs (paper: 7)."""
    lr: float = 1e-3
    """Adam learning rate (paper: 1e-3)."""
    batch_size: int = 32
    """Batch size (paper: 32)."""
    aux_weight: float = 1.0
    """λ in loss = MSE(u) + λ MSE(x): weight of the auxiliary state head."""
    val_every: int = 10
    """Hold out every k-th demonstration step (with all its augmented samples) for validation."""
    threads: int = 2
    """torch CPU threads."""
    seed: int = 0
    """Seed of the initialization and the shuffling."""

    def __post_init__(self):
        if self.max_epochs < 1 or self.patience < 1 or self.batch_size < 1 or self.threads < 1:
            raise ValueError(f"max_epochs, patience, batch_size, threads must be >= 1, got "
                             f"{self.max_epochs}, {self.patience}, {self.batch_size}, {self.threads}")
        if not 0 < self.lr < 1 or self.aux_weight < 0 or self.horizon_stride < 1:
            raise ValueError(f"lr in (0, 1), aux_weight >= 0, horizon_stride >= 1 required, got "
                             f"{self.lr}, {self.aux_weight}, {self.horizon_stride}")


def run(ctx: Context, params: Params, randomize: Artifact) -> None:
    import time

    import torch

    from tubenerf_flow.policy.dataset import read_index
    from tubenerf_flow.policy.export import export_onnx
    from tubenerf_flow.policy.net import StudentConfig, save_student
    from tubenerf_flow.policy.train import TrainConfig, plot_curves, train_student

    torch.set_num_threads(params.threads)
    index = read_index(randomize.path)
    student = StudentConfig(arch=params.arch, image_hw=tuple(index.image_hw), horizon_points=index.horizon,
                            horizon_stride=params.horizon_stride)
    cfg = TrainConfig(lr=params.lr, batch_size=params.batch_size, max_epochs=params.max_epochs,
                      patience=params.patience, aux_weight=params.aux_weight, val_every=params.val_every,
                      seed=params.seed)

    def progress(epoch, total, train_loss, val_loss):
        ctx.emit({"event": "task", "stage": ctx.stage, "desc": "epochs", "total": total, "done": epoch})
        ctx.log.info("epoch %d/%d train %.4f val %.4f", epoch, total, train_loss, val_loss)

    t0 = time.perf_counter()
    result = train_student(randomize.path, student, cfg, device=ctx.device, progress=progress)
    train_s = time.perf_counter() - t0
    save_student(result.model, ctx.out / "student.pt")
    onnx_diff = export_onnx(result.model, ctx.out / "policy.onnx")
    plot_curves(result, ctx.out / "curves.png", title=f"{params.method} ({params.arch})")
    ctx.write_json("curves.json", {"train_loss": result.train_loss, "val_loss": result.val_loss,
                                   "best_epoch": result.best_epoch})
    val = result.val_loss[result.best_epoch] if result.val_loss else float("nan")
    ctx.metrics.update(method=params.method, demos=1, epochs=result.epochs_run, train_s=round(train_s, 2),
                       val_loss=round(float(val), 5), n_train=result.n_train, n_val=result.n_val,
                       images_per_s=round(result.images_per_s, 1), onnx_max_abs_diff=float(onnx_diff))


def view(rec, art: Artifact) -> list:
    import rerun as rr
    import rerun.blueprint as rrb

    c = art.json("curves.json")
    for e, (tl, vl) in enumerate(zip(c["train_loss"], c["val_loss"])):
        rec.set_time("epoch", sequence=e)
        rec.log("train/loss/train", rr.Scalars(tl))
        rec.log("train/loss/val", rr.Scalars(vl))
    return [rrb.TimeSeriesView(origin="train/loss", name="training curves")]
