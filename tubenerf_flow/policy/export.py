"""ONNX export of the eval-mode student, checked against PyTorch, and a small ONNX Runtime runner.

The exported graph takes raw units (normalization is inside it):

=========  ==========================  ===============================================
input      type, shape                 meaning
=========  ==========================  ===============================================
image      uint8 (B, H, W, 3)          RGB camera image at StudentConfig.image_hw
x_des      float32 (B, N+1, 8)         reference X_des_t
o_other    float32 (B, 6)              [p_z, v_x, v_y, v_z, roll, pitch]
=========  ==========================  ===============================================

outputs ``u`` float32 (B, 3) and ``x_hat`` float32 (B, 8). uint8 HWC was picked for the image
because that is what a camera driver hands over: no conversion on the robot. B is dynamic.
The model's ``StudentConfig`` is stored as JSON in the ONNX metadata key ``student_config``.

What is exported is :func:`tubenerf_flow.policy.fold.fold_student` of the model: BatchNorm and the
input/output normalization folded into the weights, and no Concat inside the SqueezeNet (less
ONNX Runtime time: ``benchmarks/NOTES.md``). ``fold=False`` exports the module as written.

Exporter: the TorchScript exporter (``torch.onnx.export(..., dynamo=False)``) is the default: it
folds BatchNorm into the convolutions and is fast. ``exporter="dynamo"`` uses the torch.export-based
exporter (onnxscript, opset >= 18), with the same outputs, slower to export.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path
from typing import Literal

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from tubenerf_flow.policy.fold import fold_student
from tubenerf_flow.policy.net import N_OTHER, Student, StudentConfig

ONNX_INPUTS = ("image", "x_des", "o_other")
ONNX_OUTPUTS = ("u", "x_hat")


class OnnxExportError(RuntimeError):
    """The exported ONNX model disagrees with PyTorch, or cannot be built/loaded; the message says why."""


class _RawImagePolicy(nn.Module):
    """uint8 (B, H, W, 3) image -> the Student's float (B, 3, H, W) in [0, 1]."""

    def __init__(self, student: Student):
        super().__init__()
        self.student = student

    def forward(self, image: torch.Tensor, x_des: torch.Tensor, o_other: torch.Tensor):
        img = image.permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return self.student(img, x_des, o_other)


def random_inputs(config: StudentConfig, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random raw-unit inputs for the ONNX graph (used by the check and the benchmark)."""
    rng = np.random.default_rng(seed)
    h, w = config.image_hw
    return {"image": rng.integers(0, 256, size=(batch, h, w, 3), dtype=np.uint8),
            "x_des": rng.normal(0.0, 1.0, size=(batch, config.horizon_points, 8)).astype(np.float32),
            "o_other": rng.normal(0.0, 0.5, size=(batch, N_OTHER)).astype(np.float32)}


def export_onnx(model: Student, path: str | Path, opset: int = 17, check_atol: float = 1e-4,
                check_batch: int = 4, seed: int = 0,
                exporter: Literal["torchscript", "dynamo"] = "torchscript", fold: bool = True) -> float:
    """Export ``model`` (an eval-mode copy on CPU) to ``path``, then check it with ONNX Runtime.

    Returns the max abs difference between ONNX Runtime and PyTorch outputs on ``check_batch``
    random inputs; raises :class:`OnnxExportError` when it exceeds ``check_atol``.
    The file is written to a temporary name and renamed only after the check passes.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    cpu_model = copy.deepcopy(model).cpu().eval()
    wrapper = fold_student(cpu_model) if fold else _RawImagePolicy(cpu_model).eval()
    example = random_inputs(cpu_model.config, 2, seed)
    args = tuple(torch.from_numpy(example[k]) for k in ONNX_INPUTS)
    if exporter not in ("torchscript", "dynamo"):
        raise OnnxExportError(f"exporter={exporter!r}: use 'torchscript' or 'dynamo'")
    try:
        _torch_export(wrapper, args, tmp, opset, exporter)
        proto = onnx.load(str(tmp))
        onnx.checker.check_model(proto)
        entry = proto.metadata_props.add()
        entry.key, entry.value = "student_config", json.dumps(cpu_model.config.to_json())
        onnx.save(proto, str(tmp))
    except Exception as e:  # exporter failures surface as many types; one typed error for the caller
        tmp.unlink(missing_ok=True)
        raise OnnxExportError(f"ONNX export of the student failed: {type(e).__name__}: {e}") from e
    try:
        diff = compare_onnx(cpu_model, tmp, batch=check_batch, seed=seed + 1)
        if not diff <= check_atol:
            raise OnnxExportError(f"{path}: ONNX Runtime differs from PyTorch by {diff:.3g} > {check_atol:g}; "
                                  f"try another opset (now {opset})")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return diff


def _torch_export(wrapper: nn.Module, args: tuple[torch.Tensor, ...], tmp: Path, opset: int, exporter: str) -> None:
    names = {"input_names": list(ONNX_INPUTS), "output_names": list(ONNX_OUTPUTS)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter announces its removal
        warnings.simplefilter("ignore", UserWarning)  # dynamo: "axis name batch will not be used"
        warnings.simplefilter("ignore", FutureWarning)  # dynamo: pytree LeafSpec deprecation
        if exporter == "torchscript":
            axes = {k: {0: "batch"} for k in (*ONNX_INPUTS, *ONNX_OUTPUTS)}
            torch.onnx.export(wrapper, args, str(tmp), dynamo=False, dynamic_axes=axes, opset_version=opset,
                              do_constant_folding=True, **names)
        else:
            batch = torch.export.Dim("batch")
            torch.onnx.export(wrapper, args, str(tmp), dynamo=True, dynamic_shapes=({0: batch},) * len(args),
                              opset_version=max(opset, 18), verbose=False, external_data=False, **names)


@torch.no_grad()
def compare_onnx(model: Student, path: str | Path, batch: int = 4, seed: int = 1) -> float:
    """Max abs difference of (u, x_hat) between ONNX Runtime and the eval-mode PyTorch ``model``."""
    cpu_model = copy.deepcopy(model).cpu().eval()
    inputs = random_inputs(cpu_model.config, batch, seed)
    ref = _RawImagePolicy(cpu_model)(*(torch.from_numpy(inputs[k]) for k in ONNX_INPUTS))
    got = OnnxPolicy(path).run_batch(**inputs)
    return float(max(np.abs(r.numpy() - g).max() for r, g in zip(ref, got)))


def cpu_session(path: str | Path, threads: int = 2) -> ort.InferenceSession:
    """An ONNX Runtime CPU session: ``threads`` intra-op threads, one inter-op, every graph optimization."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


class OnnxPolicy:
    """Run an exported student with ONNX Runtime on CPU."""

    def __init__(self, path: str | Path, threads: int = 2):
        try:
            self.session = cpu_session(path, threads)
        except Exception as e:
            raise OnnxExportError(f"{path}: ONNX Runtime cannot load it ({e}); re-export with policy.export") from e
        meta = self.session.get_modelmeta().custom_metadata_map
        if "student_config" not in meta:
            raise OnnxExportError(f"{path}: no student_config metadata; export it with policy.export.export_onnx")
        self.config = StudentConfig.from_json(meta["student_config"])

    def run_batch(self, image: np.ndarray, x_des: np.ndarray, o_other: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """image (B,H,W,3) uint8, x_des (B,N+1,8), o_other (B,6) -> (u (B,3), x_hat (B,8)) float32."""
        feeds = {"image": np.ascontiguousarray(image, dtype=np.uint8),
                 "x_des": np.ascontiguousarray(x_des, dtype=np.float32),
                 "o_other": np.ascontiguousarray(o_other, dtype=np.float32)}
        u, x_hat = self.session.run(list(ONNX_OUTPUTS), feeds)
        return u, x_hat

    def __call__(self, image: np.ndarray, x_des: np.ndarray, o_other: np.ndarray) -> np.ndarray:
        """One step: image (H,W,3) uint8 at config.image_hw, x_des (N+1,8), o_other (6,) -> u (3,)."""
        u, _ = self.run_batch(image[None], np.asarray(x_des)[None], np.asarray(o_other)[None])
        return u[0].astype(np.float64)
