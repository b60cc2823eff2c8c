import numpy as np
import pytest
import torch

from tubenerf_flow.policy.net import (Fire, NormStats, PolicyConfigError, Student, StudentConfig, load_student,
                                      save_student)


def _stats(horizon: int, rng: np.random.Generator) -> NormStats:
    return NormStats(image_mean=rng.uniform(0.2, 0.6, 3), image_std=rng.uniform(0.1, 0.3, 3),
                     x_des_mean=rng.normal(size=(horizon, 8)), x_des_std=rng.uniform(0.001, 2, (horizon, 8)),
                     o_other_mean=rng.normal(size=6), o_other_std=rng.uniform(0.1, 2, 6),
                     u_mean=rng.normal(size=3), u_std=rng.uniform(0.1, 2, 3),
                     x_mean=rng.normal(size=8), x_std=rng.uniform(0.1, 2, 8), n=10)


def _inputs(cfg: StudentConfig, b: int = 3):
    g = torch.Generator().manual_seed(0)
    return (torch.rand(b, 3, *cfg.image_hw, generator=g), torch.randn(b, cfg.horizon_points, 8, generator=g),
            torch.randn(b, 6, generator=g))


def test_fire_module_concatenates_batchnormed_expands():
    fire = Fire(64, 16, 64, 32)
    out = fire(torch.randn(2, 64, 9, 11))
    assert out.shape == (2, 96, 9, 11)
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in fire.modules()) == 3


@pytest.mark.parametrize("arch,hw,fmap", [("squeezenet", (96, 128), (5, 7)), ("small", (48, 64), (3, 4))])
def test_shapes_and_raw_unit_outputs(arch, hw, fmap):
    cfg = StudentConfig(arch=arch, image_hw=hw, horizon_points=31, horizon_stride=5)
    model = Student(cfg)
    assert model.feature_hw == fmap
    stats = _stats(31, np.random.default_rng(1))
    model.set_normalization(stats)
    model.eval()
    inp = _inputs(cfg)
    u, x_hat = model(*inp)
    u_n, x_n = model.forward_normalized(*inp)
    assert u.shape == (3, 3) and x_hat.shape == (3, 8)
    torch.testing.assert_close(u, u_n * torch.tensor(stats.u_std, dtype=torch.float32)
                               + torch.tensor(stats.u_mean, dtype=torch.float32))
    # the std floor protects near-constant features
    idx = list(cfg.horizon_idx)
    assert torch.all(model.x_des_std >= cfg.std_floor)
    np.testing.assert_allclose(model.x_des_mean.numpy(), stats.x_des_mean[idx], rtol=1e-6)
    # the input X_des points that are not read do not change the output
    x_des2 = inp[1].clone()
    x_des2[:, 1] += 10.0
    torch.testing.assert_close(model(inp[0], x_des2, inp[2])[0], u)
    x_des2[:, 30] += 10.0
    assert not torch.allclose(model(inp[0], x_des2, inp[2])[0], u)


def test_horizon_subsample_keeps_last_point():
    assert StudentConfig(horizon_points=31, horizon_stride=7).horizon_idx == (0, 7, 14, 21, 28, 30)
    assert StudentConfig(horizon_points=31, horizon_stride=1).horizon_idx == tuple(range(31))
    assert StudentConfig(horizon_points=1).horizon_idx == (0,)


def test_config_validation_quotes_the_value():
    with pytest.raises(PolicyConfigError, match="'resnet'"):
        StudentConfig(arch="resnet")
    with pytest.raises(PolicyConfigError, match=r"\(20, 128\)"):
        StudentConfig(image_hw=(20, 128))
    with pytest.raises(PolicyConfigError, match="horizon_stride=40"):
        StudentConfig(horizon_points=31, horizon_stride=40)
    cfg = StudentConfig(arch="small", image_hw=(48, 64), hidden=(64,))
    assert StudentConfig.from_json(cfg.to_json()) == cfg
    model = Student(StudentConfig(arch="small", image_hw=(48, 64), horizon_points=4))
    with pytest.raises(PolicyConfigError, match="resize"):
        model(torch.rand(1, 3, 96, 128), torch.zeros(1, 4, 8), torch.zeros(1, 6))
    with pytest.raises(PolicyConfigError, match="horizon_points"):
        model.set_normalization(_stats(31, np.random.default_rng(0)))


def test_state_dict_holds_batchnorm_and_normalization_and_loads_weights_only(tmp_path):
    cfg = StudentConfig(arch="small", image_hw=(48, 64), horizon_points=4)
    model = Student(cfg)
    model.set_normalization(_stats(4, np.random.default_rng(2)))
    model.train()
    with torch.no_grad():
        model(*_inputs(cfg, 8))  # updates BatchNorm running statistics
    keys = model.state_dict().keys()
    assert {"u_mean", "u_std", "x_mean", "image_std", "x_des_mean", "o_other_std", "norm_fitted"} <= set(keys)
    bn = [k for k in keys if k.endswith("running_var")]
    assert len(bn) == 5
    assert not torch.allclose(model.state_dict()[bn[0]], torch.ones_like(model.state_dict()[bn[0]]))
    model.eval()
    save_student(model, tmp_path / "student.pt")
    blob = torch.load(tmp_path / "student.pt", weights_only=True)
    assert blob["config"]["arch"] == "small"
    loaded = load_student(tmp_path / "student.pt")
    assert not loaded.training and bool(loaded.norm_fitted)
    inp = _inputs(cfg)
    torch.testing.assert_close(loaded(*inp), model(*inp), rtol=0, atol=0)
