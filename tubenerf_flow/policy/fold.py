"""The deployment graph of a trained student: the same function as ``Student.eval()``, with fewer ops.

:func:`fold_student` rewrites an eval-mode :class:`~tubenerf_flow.policy.net.Student` for export:

- every BatchNorm is folded into the convolution before it (``torch.nn.utils.fusion``);
- the image normalization ``(x / 255 - mean) / std`` becomes a rescaling of the first
  convolution's weights and, where that convolution pads nothing (the SqueezeNet's stem), a change
  of its bias: the graph feeds it the raw pixels. A padded first convolution (the small CNN's) gets
  one subtraction on the raw pixels (``x - 255 mean``) instead, so that its zero padding stays a
  zero of the normalized image;
- a fire module's two expand branches are never concatenated: the activation is kept as a list of
  channel blocks, and the next 1x1 conv is the sum of one conv per block (ONNX Runtime fuses that
  Add into the convolution), max-pooling runs per block;
- the horizon selection and the X_des / o_other normalization are folded into the first MLP layer,
  and the output de-normalization into the heads.

What each fold saves in ONNX Runtime is in ``benchmarks/NOTES.md`` (``benchmarks/policy.py`` measures it).
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from tubenerf_flow.policy.net import Fire, Student


def _fused(block: nn.Sequential) -> nn.Conv2d:
    """(Conv2d, BatchNorm2d, ReLU) -> one Conv2d with bias (the ReLU is applied by the caller)."""
    conv, bn = block[0], block[1]
    return fuse_conv_bn_eval(conv, bn)


class _BlockConv(nn.Module):
    """A conv over the channel concatenation of ``blocks``, computed as a sum of convs, then ReLU
    (one block out)."""

    def __init__(self, conv: nn.Conv2d, sizes: list[int]):
        super().__init__()
        self.convs = nn.ModuleList()
        start = 0
        for i, c in enumerate(sizes):
            part = nn.Conv2d(c, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, bias=i == 0)
            part.weight.data.copy_(conv.weight.data[:, start:start + c])
            if i == 0:
                part.bias.data.copy_(conv.bias.data)
            self.convs.append(part)
            start += c

    def forward(self, blocks: list[torch.Tensor]) -> list[torch.Tensor]:
        y = self.convs[0](blocks[0])
        for conv, x in zip(self.convs[1:], blocks[1:]):
            y = y + conv(x)
        return [torch.relu(y)]


class _BlockFire(nn.Module):
    """A fire module on channel blocks: returns [expand1, expand3] unconcatenated."""

    def __init__(self, fire: Fire, sizes: list[int]):
        super().__init__()
        self.squeeze = _BlockConv(_fused(fire.squeeze), sizes)
        self.expand1, self.expand3 = _fused(fire.expand1), _fused(fire.expand3)
        self.out_sizes = [self.expand1.out_channels, self.expand3.out_channels]

    def forward(self, blocks: list[torch.Tensor]) -> list[torch.Tensor]:
        [s] = self.squeeze(blocks)
        return [torch.relu(self.expand1(s)), torch.relu(self.expand3(s))]


class _BlockPool(nn.Module):
    def __init__(self, pool: nn.MaxPool2d):
        super().__init__()
        self.pool = pool

    def forward(self, blocks: list[torch.Tensor]) -> list[torch.Tensor]:
        return [self.pool(x) for x in blocks]


class FoldedStudent(nn.Module):
    """Inference-only student: raw uint8 (B, H, W, 3) image, x_des (B, N+1, 8), o_other (B, 6) ->
    raw (u (B, 3), x_hat (B, 8)), equal to ``Student.eval()`` up to float rounding."""

    def __init__(self, student: Student):
        super().__init__()
        s = copy.deepcopy(student).cpu().eval()
        self.config = s.config
        mean, std = s.image_mean.reshape(1, 3, 1, 1), s.image_std.reshape(1, 3, 1, 1)
        offset = 255.0 * mean  # becomes the pixel_offset buffer unless the stem's bias takes it
        layers: list[nn.Module] = []
        sizes: list[int] = [3]
        for i, m in enumerate(s.encoder):
            if isinstance(m, nn.Sequential):  # conv + BN + ReLU
                conv = _fused(m)
                if i == 0:  # (x/255 - mean)/std  ==  (x - 255 mean) * 1/(255 std)
                    conv.weight.data.mul_(1.0 / (255.0 * std.reshape(1, 3, 1, 1)))
                    if not any(conv.padding):  # W * (x - o) + b  ==  W * x + (b - sum(W o))
                        conv.bias.data.sub_((conv.weight.data * offset).sum(dim=(1, 2, 3)))
                        offset = None
                layers.append(_BlockConv(conv, sizes))
                sizes = [conv.out_channels]
            elif isinstance(m, Fire):
                fire = _BlockFire(m, sizes)
                layers.append(fire)
                sizes = fire.out_sizes
            elif isinstance(m, nn.MaxPool2d):
                layers.append(_BlockPool(m))
            else:
                raise TypeError(f"fold_student: unexpected encoder layer {type(m).__name__}")
        self.encoder = nn.ModuleList(layers)
        self.register_buffer("pixel_offset", offset)
        self.global_pool = s.config.global_pool
        self.mlp, self.head_u, self.head_x = self._fold_mlp(s)

    @staticmethod
    def _fold_mlp(s: Student) -> tuple[nn.Sequential, nn.Linear, nn.Linear]:
        linears = [m for m in s.mlp if isinstance(m, nn.Linear)]
        first = linears[0]
        n_points, nx = s.config.horizon_points, s.x_des_mean.shape[1]
        k = len(s.config.horizon_idx)
        n_feat = first.in_features - k * nx - s.o_other_mean.numel()
        w, b = first.weight.data, first.bias.data.clone()
        w_f, w_x, w_o = w[:, :n_feat], w[:, n_feat:n_feat + k * nx], w[:, n_feat + k * nx:]
        w_x = w_x / s.x_des_std.reshape(1, -1)
        w_o = w_o / s.o_other_std.reshape(1, -1)
        b -= w_x @ s.x_des_mean.reshape(-1) + w_o @ s.o_other_mean
        w_x_full = torch.zeros(w.shape[0], n_points, nx)  # the horizon selection as zero columns
        w_x_full[:, list(s.config.horizon_idx)] = w_x.reshape(w.shape[0], k, nx)
        new_first = nn.Linear(n_feat + n_points * nx + w_o.shape[1], w.shape[0])
        new_first.weight.data.copy_(torch.cat([w_f, w_x_full.reshape(w.shape[0], -1), w_o], dim=1))
        new_first.bias.data.copy_(b)
        layers: list[nn.Module] = [new_first, nn.ReLU()]
        for lin in linears[1:]:
            layers += [copy.deepcopy(lin), nn.ReLU()]
        heads = []
        for head, mean, std in ((s.head_u, s.u_mean, s.u_std), (s.head_x, s.x_mean, s.x_std)):
            h = copy.deepcopy(head)
            h.weight.data.mul_(std.reshape(-1, 1))
            h.bias.data.mul_(std).add_(mean)
            heads.append(h)
        return nn.Sequential(*layers), heads[0], heads[1]

    def forward(self, image: torch.Tensor, x_des: torch.Tensor,
                o_other: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = image.permute(0, 3, 1, 2).to(torch.float32)
        if self.pixel_offset is not None:
            x = x - self.pixel_offset
        blocks = [x]
        for layer in self.encoder:  # every layer maps a list of channel blocks to another
            blocks = layer(blocks)
        f = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1)
        f = f.mean(dim=(2, 3)) if self.global_pool else f.flatten(1)
        z = self.mlp(torch.cat([f, x_des.flatten(1), o_other], dim=1))
        return self.head_u(z), self.head_x(z)


def fold_student(student: Student) -> FoldedStudent:
    """The deployment graph of ``student`` (an eval-mode copy on CPU; ``student`` is not changed)."""
    return FoldedStudent(student).eval()
