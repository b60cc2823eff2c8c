"""The student policy network pi_theta (the paper's eq. ``eq:policy`` and Fig. ``fig:policy_architecture``).

    u_t, x_hat_t = pi_theta(I_t, X_des_t, o_other_t)

* ``I_t``: the onboard camera image, (B, 3, H, W) float in [0, 1] (128 x 96 in the paper).
* ``X_des_t``: the reference ``x_des_{0|t} .. x_des_{N|t}``, (B, N+1, 8), state layout of
  :mod:`tubenerf_flow.frames`; ``horizon_stride`` keeps every k-th point (the last always).
* ``o_other_t = [p_z^m, v^m, roll^m, pitch^m]``, (B, 6).
* ``u_t = [roll_cmd_rad, pitch_cmd_rad, thrust_ms2]``, (B, 3): the action.
* ``x_hat_t``, (B, 8): the auxiliary state head (x_hat for real samples, x^+ for synthetic
  ones); trained, not used at deployment (Section VI, "Student policy").

The image goes through a CNN encoder -- a SqueezeNet 1.1 (Iandola et al. 2016) whose fire
modules carry BatchNorm, or a small 5-layer BatchNorm CNN for quick profiles -- and its
feature map is concatenated with the flattened X_des and o_other, then an MLP gives both heads.

Every input and output is normalized inside the module with statistics fitted on the training
set (:class:`NormStats`) and kept as buffers in the state dict, so ``forward`` (and the ONNX
export) take and return raw units; :meth:`Student.forward_normalized` is what the loss uses.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from tubenerf_flow.frames import NU, NX, O_OTHER_IDX
from tubenerf_flow.timing import HORIZON

N_OTHER = len(O_OTHER_IDX)
ARCHS = ("squeezenet", "small")


class PolicyConfigError(ValueError):
    """A student/training configuration value is invalid; the message names the field and the fix."""


@dataclass(frozen=True)
class StudentConfig:
    """Architecture of the student; stored beside the weights as JSON (``to_json``)."""

    arch: Literal["squeezenet", "small"] = "squeezenet"
    """Image encoder: ``"squeezenet"`` (SqueezeNet 1.1 with BatchNorm fire modules, the paper's)
    or ``"small"`` (5 conv+BN+ReLU layers, about 10x faster to train)."""
    image_hw: tuple[int, int] = (96, 128)
    """Network input size (height, width) in pixels; the paper uses 96 x 128."""
    horizon_points: int = HORIZON + 1
    """Points in the reference X_des the network is given, N+1 (the expert's N = 30)."""
    horizon_stride: int = 1
    """Use every k-th point of X_des (index 0, k, 2k, ... and always the last, N)."""
    feature_channels: int = 32
    """Channels of the encoder's last 1x1 conv; its map is flattened into the feature vector."""
    global_pool: bool = False
    """Average the final feature map over space instead of flattening it (loses where things are
    in the image, which is what position estimation needs; kept for experiments)."""
    hidden: tuple[int, ...] = (256, 128)
    """Widths of the MLP hidden layers after the concatenation."""
    dropout: float = 0.0
    """Dropout probability before each MLP hidden layer (0 disables it)."""
    std_floor: float = 1e-2
    """Smallest standard deviation used to normalize a quantity (raw units: m, m/s, rad, m/s^2);
    keeps near-constant training features (a flat reference axis) from exploding at test time."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_hw", tuple(int(v) for v in self.image_hw))
        object.__setattr__(self, "hidden", tuple(int(v) for v in self.hidden))
        if self.arch not in ARCHS:
            raise PolicyConfigError(f"arch={self.arch!r}: use one of {ARCHS}")
        h, w = self.image_hw
        min_side = 32 if self.arch == "squeezenet" else 16
        if len(self.image_hw) != 2 or h < min_side or w < min_side:
            raise PolicyConfigError(
                f"image_hw={self.image_hw!r}: give (height, width), each >= {min_side} px for arch {self.arch!r}")
        if self.horizon_points < 1:
            raise PolicyConfigError(f"horizon_points={self.horizon_points!r}: must be N+1 >= 1")
        if not 1 <= self.horizon_stride <= max(self.horizon_points, 1):
            raise PolicyConfigError(
                f"horizon_stride={self.horizon_stride!r}: must be in [1, horizon_points={self.horizon_points}]")
        if self.feature_channels < 1:
            raise PolicyConfigError(f"feature_channels={self.feature_channels!r}: must be >= 1")
        if not self.hidden or min(self.hidden) < 1:
            raise PolicyConfigError(f"hidden={self.hidden!r}: give at least one positive layer width")
        if not 0.0 <= self.dropout < 1.0:
            raise PolicyConfigError(f"dropout={self.dropout!r}: must be in [0, 1)")
        if not self.std_floor > 0.0:
            raise PolicyConfigError(f"std_floor={self.std_floor!r}: must be > 0")

    @property
    def horizon_idx(self) -> tuple[int, ...]:
        """Indices into X_des that the network reads: 0, k, 2k, ..., and N."""
        idx = list(range(0, self.horizon_points, self.horizon_stride))
        if idx[-1] != self.horizon_points - 1:
            idx.append(self.horizon_points - 1)
        return tuple(idx)

    def to_json(self) -> dict:
        d = asdict(self)
        d["image_hw"], d["hidden"] = list(self.image_hw), list(self.hidden)
        return d

    @classmethod
    def from_json(cls, d: dict | str) -> "StudentConfig":
        if isinstance(d, str):
            d = json.loads(d)
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise PolicyConfigError(f"unknown StudentConfig keys {sorted(unknown)}: known are {sorted(known)}")
        return cls(**d)


@dataclass(frozen=True)
class NormStats:
    """Per-quantity mean and standard deviation fitted on a training set (raw units).

    Shapes: image (3,) over pixel values in [0, 1]; x_des (N+1, 8) per horizon point and state;
    o_other (6,); u (3,); x (8,).
    """

    image_mean: np.ndarray
    image_std: np.ndarray
    x_des_mean: np.ndarray
    x_des_std: np.ndarray
    o_other_mean: np.ndarray
    o_other_std: np.ndarray
    u_mean: np.ndarray
    u_std: np.ndarray
    x_mean: np.ndarray
    x_std: np.ndarray
    n: int = field(default=0)
    """Samples the statistics were fitted on."""

    def __post_init__(self) -> None:
        shapes = {"image": (3,), "o_other": (N_OTHER,), "u": (NU,), "x": (NX,)}
        for name, shape in shapes.items():
            for kind in ("mean", "std"):
                a = np.asarray(getattr(self, f"{name}_{kind}"), dtype=np.float64)
                if a.shape != shape or not np.all(np.isfinite(a)):
                    raise PolicyConfigError(f"NormStats.{name}_{kind}: need finite shape {shape}, got {a.shape}")
                object.__setattr__(self, f"{name}_{kind}", a)
        for kind in ("mean", "std"):
            a = np.asarray(getattr(self, f"x_des_{kind}"), dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != NX or not np.all(np.isfinite(a)):
                raise PolicyConfigError(f"NormStats.x_des_{kind}: need finite shape (N+1, {NX}), got {a.shape}")
            object.__setattr__(self, f"x_des_{kind}", a)

    def to_json(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}


# ----------------------------------------------------------------------------- encoders


def _conv_bn_relu(c_in: int, c_out: int, k: int, stride: int = 1, padding: int = 0) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride, padding, bias=False), nn.BatchNorm2d(c_out),
                         nn.ReLU(inplace=True))


class Fire(nn.Module):
    """SqueezeNet fire module with BatchNorm: squeeze 1x1 -> (expand 1x1 || expand 3x3), concatenated.

    Output channels = ``e1 + e3``. Without BatchNorm a SqueezeNet 1.1 trained from scratch on
    128x96 tube images did not learn at all in 2 minutes; with it, 4 cm RMSE on xy.
    """

    def __init__(self, c_in: int, squeeze: int, e1: int, e3: int):
        super().__init__()
        self.squeeze = _conv_bn_relu(c_in, squeeze, 1)
        self.expand1 = _conv_bn_relu(squeeze, e1, 1)
        self.expand3 = _conv_bn_relu(squeeze, e3, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.squeeze(x)
        return torch.cat([self.expand1(s), self.expand3(s)], dim=1)


def squeezenet11_bn(feature_channels: int) -> nn.Sequential:
    """SqueezeNet 1.1 feature extractor (3x3/2 stem, 8 fire modules, 3 max-pools), BatchNorm
    throughout, ending in a 1x1 conv to ``feature_channels``. 128x96 input -> 7x5 map."""
    pool = lambda: nn.MaxPool2d(3, 2, ceil_mode=True)  # noqa: E731
    return nn.Sequential(
        _conv_bn_relu(3, 64, 3, stride=2), pool(),
        Fire(64, 16, 64, 64), Fire(128, 16, 64, 64), pool(),
        Fire(128, 32, 128, 128), Fire(256, 32, 128, 128), pool(),
        Fire(256, 48, 192, 192), Fire(384, 48, 192, 192),
        Fire(384, 64, 256, 256), Fire(512, 64, 256, 256),
        _conv_bn_relu(512, feature_channels, 1),
    )


def small_cnn_bn(feature_channels: int) -> nn.Sequential:
    """Five conv+BN+ReLU layers, four of stride 2 (64x48 input -> 4x3 map)."""
    return nn.Sequential(
        _conv_bn_relu(3, 16, 5, stride=2, padding=2),
        _conv_bn_relu(16, 32, 3, stride=2, padding=1),
        _conv_bn_relu(32, 64, 3, stride=2, padding=1),
        _conv_bn_relu(64, 64, 3, stride=2, padding=1),
        _conv_bn_relu(64, feature_channels, 3, padding=1),
    )


# ----------------------------------------------------------------------------- student


def images_to_tensor(images_u8: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Camera images (B, H, W, 3) uint8 -> network images (B, 3, H, W) float32 in [0, 1]."""
    t = torch.as_tensor(images_u8)
    return t.permute(0, 3, 1, 2).to(torch.float32).div_(255.0)


class Student(nn.Module):
    """The visuomotor student pi_theta: (image, X_des, o_other) -> (u, x_hat), raw units in and out."""

    def __init__(self, config: StudentConfig):
        super().__init__()
        self.config = config
        encoder = squeezenet11_bn if config.arch == "squeezenet" else small_cnn_bn
        self.encoder = encoder(config.feature_channels)
        h, w = config.image_hw
        with torch.no_grad():
            fmap = self.encoder.eval()(torch.zeros(1, 3, h, w))
        self.encoder.train()
        self.feature_hw = tuple(fmap.shape[2:])
        n_feat = config.feature_channels * (1 if config.global_pool else fmap.shape[2] * fmap.shape[3])
        k = len(config.horizon_idx)
        self.register_buffer("horizon_idx", torch.tensor(config.horizon_idx, dtype=torch.long), persistent=False)
        layers: list[nn.Module] = []
        width = n_feat + k * NX + N_OTHER
        for hdim in config.hidden:
            if config.dropout > 0:
                layers.append(nn.Dropout(config.dropout))
            layers += [nn.Linear(width, hdim), nn.ReLU(inplace=True)]
            width = hdim
        self.mlp = nn.Sequential(*layers)
        self.head_u = nn.Linear(width, NU)
        self.head_x = nn.Linear(width, NX)
        # normalization buffers (identity until fitted); persistent, so they are in the state dict
        for name, shape in (("image", (3, 1, 1)), ("x_des", (k, NX)), ("o_other", (N_OTHER,)),
                            ("u", (NU,)), ("x", (NX,))):
            self.register_buffer(f"{name}_mean", torch.zeros(shape))
            self.register_buffer(f"{name}_std", torch.ones(shape))
        self.register_buffer("norm_fitted", torch.zeros((), dtype=torch.bool))

    # -- normalization ------------------------------------------------------------------

    def set_normalization(self, stats: NormStats) -> None:
        """Copy training-set statistics into the buffers (std floored at ``config.std_floor``)."""
        if stats.x_des_mean.shape[0] != self.config.horizon_points:
            raise PolicyConfigError(
                f"NormStats has X_des of {stats.x_des_mean.shape[0]} points but StudentConfig.horizon_points="
                f"{self.config.horizon_points}: set horizon_points to the training set's horizon")
        idx = list(self.config.horizon_idx)
        floor = self.config.std_floor
        vals = {"image": (stats.image_mean, stats.image_std), "x_des": (stats.x_des_mean[idx], stats.x_des_std[idx]),
                "o_other": (stats.o_other_mean, stats.o_other_std), "u": (stats.u_mean, stats.u_std),
                "x": (stats.x_mean, stats.x_std)}
        with torch.no_grad():
            for name, (mean, std) in vals.items():
                buf_m, buf_s = getattr(self, f"{name}_mean"), getattr(self, f"{name}_std")
                buf_m.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(buf_m.shape))
                buf_s.copy_(torch.as_tensor(np.maximum(std, floor), dtype=torch.float32).reshape(buf_s.shape))
            self.norm_fitted.fill_(True)

    def normalize_targets(self, u: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw labels u (B, 3), x (B, 8) -> the normalized targets the loss compares against."""
        return (u - self.u_mean) / self.u_std, (x - self.x_mean) / self.x_std

    # -- forward ------------------------------------------------------------------------

    def _check(self, image: torch.Tensor, x_des: torch.Tensor, o_other: torch.Tensor) -> None:
        h, w = self.config.image_hw
        if image.ndim != 4 or tuple(image.shape[1:]) != (3, h, w):
            raise PolicyConfigError(
                f"image shape {tuple(image.shape)}: expected (B, 3, {h}, {w}); resize to StudentConfig.image_hw")
        if x_des.ndim != 3 or tuple(x_des.shape[1:]) != (self.config.horizon_points, NX):
            raise PolicyConfigError(
                f"x_des shape {tuple(x_des.shape)}: expected (B, {self.config.horizon_points}, {NX})")
        if o_other.ndim != 2 or o_other.shape[1] != N_OTHER:
            raise PolicyConfigError(f"o_other shape {tuple(o_other.shape)}: expected (B, {N_OTHER})")

    def forward_normalized(self, image: torch.Tensor, x_des: torch.Tensor,
                           o_other: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized heads (u_n (B, 3), x_n (B, 8)) from raw inputs; the training loss uses these.

        image (B, 3, H, W) float in [0, 1]; x_des (B, N+1, 8); o_other (B, 6).
        """
        if not torch.jit.is_tracing() and not torch.compiler.is_compiling():
            self._check(image, x_des, o_other)
        img = (image - self.image_mean) / self.image_std
        f = self.encoder(img)
        f = f.mean(dim=(2, 3)) if self.config.global_pool else f.flatten(1)
        xd = (x_des.index_select(1, self.horizon_idx) - self.x_des_mean) / self.x_des_std
        oo = (o_other - self.o_other_mean) / self.o_other_std
        z = self.mlp(torch.cat([f, xd.flatten(1), oo], dim=1))
        return self.head_u(z), self.head_x(z)

    def forward(self, image: torch.Tensor, x_des: torch.Tensor,
                o_other: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(u (B, 3), x_hat (B, 8)) in raw units from raw inputs (see :meth:`forward_normalized`)."""
        u_n, x_n = self.forward_normalized(image, x_des, o_other)
        return u_n * self.u_std + self.u_mean, x_n * self.x_std + self.x_mean


def untrained_like(model: Student, seed: int = 0) -> Student:
    """A freshly initialized student (torch seed ``seed``) with ``model``'s config and normalization:
    the floor a trained student is compared against. Eval mode."""
    torch.manual_seed(seed)
    fresh = Student(model.config)
    fresh.load_state_dict({k: v for k, v in model.state_dict().items()
                           if k.endswith(("_mean", "_std")) or k == "norm_fitted"}, strict=False)
    return fresh.eval()


# ----------------------------------------------------------------------------- save / load


def save_student(model: Student, path: str | Path) -> None:
    """Write ``{config, state_dict}`` with ``torch.save``; tensors and plain types only, so
    :func:`load_student` reads it with ``weights_only=True``."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save({"format": "tubenerf-student/1", "config": model.config.to_json(), "state_dict": state}, tmp)
    os.replace(tmp, path)


def load_student(path: str | Path, map_location: str | torch.device = "cpu") -> Student:
    """Read a file written by :func:`save_student` (``weights_only=True``); returns an eval-mode model."""
    blob = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != "tubenerf-student/1":
        raise PolicyConfigError(f"{path}: not a tubenerf-student/1 file; write it with policy.net.save_student")
    model = Student(StudentConfig.from_json(blob["config"]))
    model.load_state_dict(blob["state_dict"])
    return model.eval()
