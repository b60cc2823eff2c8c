"""Behaviour cloning of the student on a ``tubenerf-trainset/1`` folder (BC, and each DAgger /
Tube-NeRF update, which continues from the previous policy's weights).

Loss (Section VI, "Student policy": the output is augmented with the state estimate)::

    L = MSE(u_n, u_n*) + lambda * MSE(x_hat_n, x_n*)

on targets normalized with the training-set statistics (:class:`~tubenerf_flow.policy.net.NormStats`),
where x* is x_hat for real samples and x^+ for synthetic ones. Defaults follow the paper's
footnote in Section VI-A: Adam, learning rate 1e-3, batch 32, 50 epochs, stop when the
validation loss has not decreased for 7 epochs.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg  # Agg canvas directly: no pyplot state
from matplotlib.figure import Figure
from torch.nn import functional as F

from tubenerf_flow.policy.dataset import TrainsetFormatError
from tubenerf_flow.policy.loader import ShardDataset, to_torch
from tubenerf_flow.policy.net import NormStats, PolicyConfigError, Student, StudentConfig, images_to_tensor

ProgressFn = Callable[[int, int, float, float], None]
LR_SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class TrainConfig:
    """Optimization settings of one BC / DAgger update."""

    lr: float = 1e-3
    """Adam learning rate (paper: 0.001)."""
    batch_size: int = 32
    """Samples per optimizer step (paper: 32)."""
    max_epochs: int = 50
    """Upper bound on epochs (paper: 50)."""
    patience: int = 7
    """Stop when the validation loss has not improved for this many epochs (paper: 7); 0 disables."""
    min_delta: float = 0.0
    """An epoch counts as an improvement when it lowers the best validation loss by more than this."""
    aux_weight: float = 1.0
    """lambda: weight of the auxiliary state head's MSE in the loss."""
    weight_decay: float = 0.0
    """Adam L2 weight decay."""
    val_every: int = 10
    """Hold out every k-th demonstration step for validation (0: none; early stopping then uses
    the training loss)."""
    seed: int = 0
    """Seeds weight init, dropout and the shuffle; CPU runs with the same seed are identical."""
    restore_best: bool = True
    """Return the weights of the epoch with the lowest validation loss, not the last epoch's."""
    refit_normalization: bool = False
    """When continuing from a state dict, refit the input/output statistics on this training set
    (default keeps the previous policy's, which its weights were trained with)."""
    lr_schedule: str = "constant"
    """``"constant"`` (the paper's) or ``"cosine"``: the rate falls from ``lr`` to 0 over the
    ``max_epochs`` epochs' optimizer steps (half a cosine, per step)."""
    in_memory: bool = True
    """Hold both splits in memory as tensors, images resized to the network's size once
    (cv2.INTER_AREA, as the controller does), shuffled per epoch over the whole split; False
    streams the shards from disk (:class:`ShardDataset`, two resident at a time)."""

    def __post_init__(self) -> None:
        if not self.lr > 0:
            raise PolicyConfigError(f"TrainConfig.lr={self.lr!r}: must be > 0")
        if self.batch_size < 2:
            raise PolicyConfigError(f"TrainConfig.batch_size={self.batch_size!r}: must be >= 2 (BatchNorm)")
        if self.max_epochs < 1:
            raise PolicyConfigError(f"TrainConfig.max_epochs={self.max_epochs!r}: must be >= 1")
        if self.patience < 0:
            raise PolicyConfigError(f"TrainConfig.patience={self.patience!r}: must be >= 0 (0 disables)")
        if self.min_delta < 0 or self.aux_weight < 0 or self.weight_decay < 0:
            raise PolicyConfigError(
                f"TrainConfig min_delta={self.min_delta!r}, aux_weight={self.aux_weight!r}, "
                f"weight_decay={self.weight_decay!r}: must all be >= 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise PolicyConfigError(f"TrainConfig.lr_schedule={self.lr_schedule!r}: use one of {LR_SCHEDULES}")
        if self.val_every < 0 or self.val_every == 1:
            raise PolicyConfigError(
                f"TrainConfig.val_every={self.val_every!r}: use 0 (no validation) or k >= 2 (every k-th step held out)")


@dataclass
class TrainResult:
    """What :func:`train_student` returns."""

    model: Student
    """The trained student, in eval mode, on the training device."""
    train_loss: list[float]
    """Mean training loss per epoch (train mode, as optimized)."""
    val_loss: list[float]
    """Validation loss per epoch (eval mode); NaN per epoch when there is no validation split."""
    epochs_run: int
    """Epochs actually run (<= max_epochs)."""
    best_epoch: int
    """0-based epoch whose weights are returned (with ``restore_best``)."""
    stopped_early: bool
    """True when early stopping ended training before ``max_epochs``."""
    seconds: float
    """Wall time of the epoch loop (training and validation), s."""
    n_train: int
    """Samples in the training split."""
    n_val: int
    """Samples in the validation split."""
    images_per_s: float
    """Training throughput: training samples processed per second of optimization."""
    norm: dict = field(default_factory=dict)
    """The normalization statistics the model uses, as JSON."""


def fit_norm_stats(dataset: ShardDataset) -> NormStats:
    """Mean and standard deviation of every input and label over ``dataset`` (one streaming pass).

    Image statistics are per RGB channel over pixel values / 255, computed exactly from 256-bin
    histograms; the rest in float64 sums.
    """
    hist = np.zeros((3, 256), dtype=np.int64)
    sums: dict[str, list[np.ndarray]] = {}
    n = 0
    ordered = ShardDataset(dataset.index.folder, dataset.split, dataset.val_every, shuffle=False)
    for b in ordered.batches(4096):
        for c in range(3):
            hist[c] += np.bincount(b["images"][..., c].ravel(), minlength=256)
        for k in ("x_des", "o_other", "u", "x"):
            v = b[k].astype(np.float64)
            s = sums.setdefault(k, [np.zeros(v.shape[1:]), np.zeros(v.shape[1:])])
            s[0] += v.sum(0)
            s[1] += (v * v).sum(0)
        n += len(b["u"])
    if n == 0:
        raise TrainsetFormatError(f"{dataset.index.folder}: split {dataset.split!r} is empty; lower val_every")
    levels = np.arange(256) / 255.0
    px = hist.sum(1, keepdims=True)
    img_mean = (hist * levels).sum(1) / px[:, 0]
    img_var = (hist * levels**2).sum(1) / px[:, 0] - img_mean**2
    out: dict[str, np.ndarray] = {"image_mean": img_mean, "image_std": np.sqrt(np.maximum(img_var, 0.0))}
    for k, (s1, s2) in sums.items():
        mean = s1 / n
        out[f"{k}_mean"], out[f"{k}_std"] = mean, np.sqrt(np.maximum(s2 / n - mean**2, 0.0))
    return NormStats(n=n, **out)


class MemorySet:
    """One split of a training set in memory: images (n, 3, H, W) uint8 at the network's size
    (resized once, cv2.INTER_AREA, the controller's resize), the other fields as tensors.

    :meth:`batches` yields dicts of tensors whose ``images`` are float (B, 3, H, W) in [0, 1];
    with ``shuffle`` the order is a permutation of the whole split drawn from ``(seed, epoch)``.
    """

    def __init__(self, dataset: ShardDataset, image_hw: tuple[int, int], shuffle: bool = True):
        import cv2

        ordered = ShardDataset(dataset.index.folder, dataset.split, dataset.val_every, shuffle=False)
        parts = list(ordered.batches(1 << 30))
        keys = ("images", "x_des", "o_other", "u", "x")
        cols = {k: np.concatenate([b[k] for b in parts]) if parts else None for k in keys}
        self.n = 0 if cols["u"] is None else len(cols["u"])
        self.seed, self.epoch, self.shuffle = dataset.seed, 0, shuffle
        if self.n == 0:
            return
        images = cols.pop("images")
        h, w = image_hw
        if images.shape[1:3] != (h, w):
            images = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in images])
        self.images = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))
        self.fields = {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in cols.items()}

    def __len__(self) -> int:
        return self.n

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def batches(self, batch_size: int) -> Iterator[dict[str, torch.Tensor]]:
        if self.n == 0:
            return
        order = (torch.from_numpy(np.random.default_rng([self.seed, self.epoch, 2]).permutation(self.n))
                 if self.shuffle else None)
        for b in range(0, self.n, batch_size):
            idx = order[b:b + batch_size] if order is not None else slice(b, b + batch_size)
            out = {k: v[idx] for k, v in self.fields.items()}
            out["images"] = self.images[idx].to(torch.float32).div_(255.0)
            yield out


def _to_device(batch: dict, device: str | torch.device) -> dict[str, torch.Tensor]:
    """A batch of :class:`ShardDataset` (numpy) or :class:`MemorySet` (tensors) on ``device``."""
    if all(torch.is_tensor(v) for v in batch.values()):
        return {k: v.to(device) for k, v in batch.items()}
    return to_torch(batch, device)


def _inputs(model: Student, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The network's inputs: a float image batch is already (B, 3, H, W) in [0, 1] at the
    network's size (:class:`MemorySet`); a uint8 one is (B, H, W, 3) camera images."""
    if batch["images"].dtype != torch.uint8:
        return batch["images"], batch["x_des"], batch["o_other"]
    img = images_to_tensor(batch["images"])
    hw = model.config.image_hw
    if tuple(img.shape[2:]) != hw:
        img = F.interpolate(img, size=hw, mode="area")  # cv2.INTER_AREA for integer factors
    return img, batch["x_des"], batch["o_other"]


def _loss(model: Student, batch: dict[str, torch.Tensor], aux_weight: float) -> torch.Tensor:
    u_n, x_n = model.forward_normalized(*_inputs(model, batch))
    u_t, x_t = model.normalize_targets(batch["u"], batch["x"])
    return F.mse_loss(u_n, u_t) + aux_weight * F.mse_loss(x_n, x_t)


@torch.no_grad()
def evaluate_loss(model: Student, dataset: ShardDataset | MemorySet, aux_weight: float = 1.0, batch_size: int = 256,
                  device: str | torch.device = "cpu") -> float:
    """Sample-weighted mean loss of ``model`` (eval mode) over ``dataset``; NaN if it is empty."""
    was_training = model.training
    model.eval()
    total, n = 0.0, 0
    for b in dataset.batches(batch_size):
        bt = _to_device(b, device)
        total += float(_loss(model, bt, aux_weight)) * len(b["u"])
        n += len(b["u"])
    model.train(was_training)
    return total / n if n else float("nan")


def _train_epoch(model: Student, opt: torch.optim.Optimizer, dataset: ShardDataset | MemorySet, cfg: TrainConfig,
                 device: str | torch.device, sched=None) -> tuple[float, int]:
    model.train()
    total, n = 0.0, 0
    for b in dataset.batches(cfg.batch_size):
        if len(b["u"]) < 2:  # a lone sample gives BatchNorm no batch statistics
            continue
        bt = _to_device(b, device)
        loss = _loss(model, bt, cfg.aux_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        total += float(loss.detach()) * len(b["u"])
        n += len(b["u"])
    return total / max(n, 1), n


def _rng_devices(device: torch.device) -> list:
    return [device.index or 0] if device.type == "cuda" else []


def train_student(folder: str | Path, student: StudentConfig, cfg: TrainConfig = TrainConfig(),
                  device: str | torch.device = "cpu", init_state: dict[str, torch.Tensor] | None = None,
                  progress: ProgressFn | None = None) -> TrainResult:
    """Train (or, with ``init_state``, continue training) a student on the training set in ``folder``.

    ``init_state``: a state dict of a previous :class:`Student` with the same ``student`` config
    (DAgger / Tube-NeRF update the previous policy). ``progress(epoch, total, train_loss,
    val_loss)`` is called after each epoch (1-based epoch). The caller's global torch RNG is
    left untouched (training runs inside ``torch.random.fork_rng``). The thread count is the
    caller's (``torch.set_num_threads``).
    """
    device = torch.device(device)
    train_ds = ShardDataset(folder, "train", cfg.val_every, seed=cfg.seed)
    val_ds = ShardDataset(folder, "val", cfg.val_every, seed=cfg.seed, shuffle=False)
    if train_ds.horizon != student.horizon_points:
        raise PolicyConfigError(f"{folder}: training set has horizon {train_ds.horizon} points but "
                                f"StudentConfig.horizon_points={student.horizon_points}; make them equal")
    n_train, n_val = len(train_ds), (len(val_ds) if cfg.val_every else 0)
    if n_train < 2:
        raise TrainsetFormatError(f"{folder}: {n_train} training samples after the split; need >= 2")
    with torch.random.fork_rng(devices=_rng_devices(device)):
        torch.manual_seed(cfg.seed)
        model = Student(student)
        if init_state is not None:
            _load_init_state(model, init_state)
        if init_state is None or cfg.refit_normalization or not bool(model.norm_fitted):
            model.set_normalization(fit_norm_stats(train_ds))
        model.to(device)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        if cfg.in_memory:
            train_ds, val_ds = MemorySet(train_ds, student.image_hw), MemorySet(val_ds, student.image_hw, shuffle=False)
        sched = None
        if cfg.lr_schedule == "cosine":
            total = cfg.max_epochs * -(-n_train // cfg.batch_size)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1.0 + math.cos(math.pi * min(k, total) / total)))
        return _fit(model, opt, train_ds, val_ds if n_val else None, cfg, device, progress, sched)


def _load_init_state(model: Student, state: dict[str, torch.Tensor]) -> None:
    try:
        model.load_state_dict(state)
    except RuntimeError as e:  # missing / unexpected keys or size mismatches
        raise PolicyConfigError(f"init_state does not fit StudentConfig {model.config.to_json()}; pass the "
                                f"previous policy's config ({str(e).splitlines()[1].strip()})") from e


def _fit(model: Student, opt: torch.optim.Optimizer, train_ds, val_ds, cfg: TrainConfig, device: torch.device,
         progress: ProgressFn | None, sched=None) -> TrainResult:
    """The epoch loop with early stopping on the validation (or, without one, training) loss."""
    train_curve, val_curve = [], []
    best, best_epoch, best_state, since_best = float("inf"), 0, None, 0
    t0, opt_s, seen = time.perf_counter(), 0.0, 0
    stopped_early = False
    for epoch in range(cfg.max_epochs):
        train_ds.set_epoch(epoch)
        t_ep = time.perf_counter()
        tr, n = _train_epoch(model, opt, train_ds, cfg, device, sched)
        opt_s, seen = opt_s + time.perf_counter() - t_ep, seen + n
        va = evaluate_loss(model, val_ds, cfg.aux_weight, device=device) if val_ds is not None else float("nan")
        train_curve.append(tr)
        val_curve.append(va)
        if progress is not None:
            progress(epoch + 1, cfg.max_epochs, tr, va)
        score = va if val_ds is not None else tr
        if score < best - cfg.min_delta:
            best, best_epoch, since_best = score, epoch, 0
            if cfg.restore_best:
                best_state = copy.deepcopy(model.state_dict())
        else:
            since_best += 1
            if cfg.patience and since_best >= cfg.patience:
                stopped_early = True
                break
    if cfg.restore_best and best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return TrainResult(model=model, train_loss=train_curve, val_loss=val_curve, epochs_run=len(train_curve),
                       best_epoch=best_epoch if cfg.restore_best else len(train_curve) - 1,
                       stopped_early=stopped_early, seconds=time.perf_counter() - t0, n_train=len(train_ds),
                       n_val=len(val_ds) if val_ds is not None else 0,
                       images_per_s=seen / opt_s if opt_s > 0 else 0.0, norm=_norm_json(model))


def _norm_json(model: Student) -> dict:
    return {k: v.detach().cpu().reshape(-1).tolist() for k, v in model.state_dict().items()
            if k.endswith("_mean") or k.endswith("_std")}


def plot_curves(result: TrainResult, path: str | Path, title: str = "student training") -> Path:
    """Write a PNG of the per-epoch training and validation losses (log scale), best epoch marked."""
    fig = Figure(figsize=(6, 3.6), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    epochs = np.arange(1, result.epochs_run + 1)
    ax.plot(epochs, result.train_loss, label="train", marker=".")
    if np.any(np.isfinite(result.val_loss)):
        ax.plot(epochs, result.val_loss, label="validation", marker=".")
    ax.axvline(result.best_epoch + 1, color="0.5", ls="--", lw=1, label=f"best (epoch {result.best_epoch + 1})")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE(u) + λ MSE(x), normalized")
    ax.set_title(f"{title}: {result.epochs_run} epochs"  # no wall seconds: the PNG is the same however loaded the machine
                 + (" (early stop)" if result.stopped_early else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path
