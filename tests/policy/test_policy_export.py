import numpy as np
import onnx
import pytest
import torch

from tubenerf_flow.policy.controller import StudentController
from tubenerf_flow.policy.export import OnnxExportError, OnnxPolicy, compare_onnx, export_onnx, random_inputs
from tubenerf_flow.policy.net import Student, StudentConfig

from squares import square_samples


def _with_trained_like_state(model: Student, seed: int) -> Student:
    """Non-trivial BatchNorm statistics and normalization, as after training."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=g) * 0.2)
                m.running_var.copy_(torch.rand(m.running_var.shape, generator=g) + 0.5)
                m.weight.copy_(torch.rand(m.weight.shape, generator=g) + 0.5)
        model.u_std.copy_(torch.tensor([0.2, 0.3, 3.0]))
        model.u_mean.copy_(torch.tensor([0.01, -0.02, 0.5]))
        model.image_mean.copy_(torch.tensor([0.4, 0.5, 0.3]).reshape(3, 1, 1))
        model.image_std.copy_(torch.tensor([0.25, 0.2, 0.3]).reshape(3, 1, 1))
        model.x_des_mean.copy_(torch.randn(model.x_des_mean.shape, generator=g) * 0.3)
        model.x_des_std.copy_(torch.rand(model.x_des_std.shape, generator=g) + 0.2)
        model.o_other_mean.copy_(torch.randn(model.o_other_mean.shape, generator=g) * 0.3)
        model.o_other_std.copy_(torch.rand(model.o_other_std.shape, generator=g) + 0.2)
        model.x_std.copy_(torch.rand(model.x_std.shape, generator=g) + 0.2)
    return model.eval()


@pytest.mark.parametrize("arch,hw", [("squeezenet", (96, 128)), ("small", (48, 64))])
def test_onnx_matches_pytorch(arch, hw, tmp_path):
    model = _with_trained_like_state(Student(StudentConfig(arch=arch, image_hw=hw, horizon_points=31,
                                                           horizon_stride=3)), seed=1)
    path = tmp_path / f"{arch}.onnx"
    diff = export_onnx(model, path)
    assert diff <= 1e-4 and path.exists() and not path.with_name(path.name + ".tmp").exists()
    proto = onnx.load(str(path))
    assert [i.name for i in proto.graph.input] == ["image", "x_des", "o_other"]
    assert proto.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.UINT8
    ops = [n.op_type for n in proto.graph.node]
    assert "BatchNormalization" not in ops and ops.count("Concat") == 1  # folded; only the MLP input is concatenated
    # the pixel mean is in the unpadded SqueezeNet stem's bias; the small CNN's padded stem subtracts it
    assert ops.count("Sub") == (0 if arch == "squeezenet" else 1)
    # a larger batch than the export example: the batch axis is dynamic
    assert compare_onnx(model, path, batch=7, seed=5) <= 1e-4
    policy = OnnxPolicy(path)
    assert policy.config == model.config
    inp = random_inputs(model.config, 1, seed=2)
    u_onnx = policy(inp["image"][0], inp["x_des"][0], inp["o_other"][0])
    u_torch = StudentController(model)(inp["image"][0], inp["x_des"][0], inp["o_other"][0])
    np.testing.assert_allclose(u_onnx, u_torch, atol=1e-4)
    assert np.abs(u_torch).max() > 1e-3  # a non-trivial output was compared


def test_trained_model_exports_and_mismatch_raises(trained_small, tmp_path):
    model = trained_small.model
    assert export_onnx(model, tmp_path / "s.onnx") <= 1e-4
    s = square_samples(4, np.random.default_rng(1))
    u_onnx, x_onnx = OnnxPolicy(tmp_path / "s.onnx").run_batch(s["images"], s["x_des"], s["o_other"])
    with torch.no_grad():
        img = torch.from_numpy(s["images"]).permute(0, 3, 1, 2).float() / 255
        u_t, x_t = model(img, torch.from_numpy(s["x_des"]).float(), torch.from_numpy(s["o_other"]).float())
    np.testing.assert_allclose(u_onnx, u_t.numpy(), atol=1e-4)
    np.testing.assert_allclose(x_onnx, x_t.numpy(), atol=1e-4)
    with pytest.raises(OnnxExportError, match="differs from PyTorch"):
        export_onnx(model, tmp_path / "never.onnx", check_atol=-1.0)
    assert not (tmp_path / "never.onnx").exists()


def test_unfolded_export_matches_too(tmp_path):
    model = _with_trained_like_state(Student(StudentConfig(horizon_points=7, horizon_stride=2)), seed=4)
    assert export_onnx(model, tmp_path / "u.onnx", fold=False) <= 1e-4
    assert [n.op_type for n in onnx.load(str(tmp_path / "u.onnx")).graph.node].count("Concat") > 8


def test_dynamo_exporter_matches_too(tmp_path):
    model = _with_trained_like_state(Student(StudentConfig(arch="small", image_hw=(48, 64), horizon_points=4)), 3)
    assert export_onnx(model, tmp_path / "d.onnx", exporter="dynamo") <= 1e-4
    assert OnnxPolicy(tmp_path / "d.onnx").config == model.config
    with pytest.raises(OnnxExportError, match="exporter"):
        export_onnx(model, tmp_path / "x.onnx", exporter="tflite")
