"""The voxel field's pieces: box, interpolation, compositing, losses, configuration."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tubenerf_flow.nerf.field import Field, GradSink, NerfError, SceneBox, ray_box, scene_box
from tubenerf_flow.nerf.march import distortion_loss, segment_first
from tubenerf_flow.nerf.rays import Rays
from tubenerf_flow.nerf.render import psnr, ssim
from tubenerf_flow.nerf.train import NerfConfig, add_tv_grad_


def test_scene_box_spans_cameras_and_robust_point_extent():
    cams = np.array([[0.0, 0.0, 1.5], [2.0, 1.0, 1.5]])
    rng = np.random.default_rng(0)
    pts = rng.uniform([-5, -3, 0], [6, 3, 3], (2000, 3))
    pts[0] = [500.0, 0.0, 0.0]  # one stray triangulation
    box = scene_box(cams, pts, margin_m=0.2)
    assert box.hi[0] < 7.0 and box.lo[0] < -4.8 and box.hi[2] > 3.0 and box.lo[2] < 0.0
    only_cams = scene_box(cams, None, margin_m=1.0)
    assert only_cams.lo == (-1.0, -1.0, 0.5) and only_cams.hi == (3.0, 2.0, 2.5)
    with pytest.raises(NerfError, match="-1"):
        scene_box(cams, None, margin_m=-1)


def test_ray_box_slabs():
    rays = Rays(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    t0, t1 = ray_box(rays, torch.tensor([-1.0, -1.0, -2.0]), torch.tensor([3.0, 1.0, 1.0]), near_m=0.05)
    assert torch.allclose(t0, torch.tensor([0.05, 0.05])) and torch.allclose(t1, torch.tensor([3.0, 2.0]))


def _random_field(hi_m: tuple[float, float, float], occ_cell_m: float) -> Field:
    """A dense 10 cm field over [0, hi_m] with seeded random vertex values."""
    field = Field.dense(SceneBox((0.0, 0.0, 0.0), hi_m), 0.1, occ_cell_m, 1e-3, 0.05)
    torch.manual_seed(0)
    with torch.no_grad():
        field.table[1:] = torch.randn(field.n_rows, 4)
    return field


def test_gather_trilinear_matches_grid_sample_values_and_gradients():
    field = _random_field((1.0, 0.6, 0.4), occ_cell_m=0.2)
    pts = torch.rand(300, 3) * torch.tensor([1.0, 0.6, 0.4])
    ours = field.raw(pts)
    nx, ny, nz = field.vert_shape
    grid = field.table[1:].detach().T.reshape(1, 4, nx, ny, nz).clone().requires_grad_(True)
    norm = (pts / torch.tensor([(nx - 1) * 0.1, (ny - 1) * 0.1, (nz - 1) * 0.1])) * 2 - 1
    ref = F.grid_sample(grid, norm.flip(-1).view(1, -1, 1, 1, 3), align_corners=True)
    ref = ref.view(4, -1).T
    assert torch.allclose(ours, ref, atol=1e-5)
    g = torch.randn(300, 4)
    (ours * g).sum().backward()
    (ref * g).sum().backward()
    assert torch.allclose(field.table.grad[1:], grid.grad.reshape(4, -1).T, atol=1e-4)
    dense = field.table.grad.clone()
    field.grad_sink = sink = GradSink(field.table.detach())  # training's row-wise gradient: the same values
    (field.raw(pts) * g).sum().backward()
    assert torch.allclose(sink.grad, dense, atol=1e-5)
    assert torch.equal(field.table.grad, dense)  # the sunk backward left autograd's gradient alone


def test_distortion_loss_matches_quadratic_definition():
    torch.manual_seed(1)
    ray = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2, 2])
    w = torch.rand(9)
    t = torch.cat([torch.sort(torch.rand(3))[0], torch.sort(torch.rand(2))[0], torch.sort(torch.rand(4))[0]])
    ours = distortion_loss(w, t, segment_first(ray), 3, step_m=0.1)
    ref = 0.0
    for r in range(3):
        m = ray == r
        wr, tr = w[m], t[m]
        ref += (wr[:, None] * wr[None, :] * (tr[:, None] - tr[None, :]).abs()).sum() + (wr ** 2).sum() * 0.1 / 3
    assert torch.allclose(ours, ref / 3, atol=1e-6)


def test_psnr_and_ssim():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (2, 32, 40, 3), dtype=np.uint8)
    b = a.astype(int)
    b[..., 0] += np.where(b[..., 0] < 255, 1, -1)
    assert psnr(a, b.astype(np.uint8)) == pytest.approx(10 * np.log10(3 * 255 ** 2), abs=1e-3)
    assert ssim(a, a) == pytest.approx(1.0, abs=1e-6)
    noisy = np.clip(a + rng.normal(0, 20, a.shape), 0, 255).astype(np.uint8)
    blurred = np.clip(a + rng.normal(0, 60, a.shape), 0, 255).astype(np.uint8)
    assert 0 < ssim(a, blurred) < ssim(a, noisy) < 1
    assert ssim(a, noisy) == pytest.approx(ssim(noisy, a), abs=1e-6)


def test_config_validation_quotes_the_bad_value():
    with pytest.raises(NerfError, match=r"\(0.1, 0.2\)"):
        NerfConfig(voxel_m=(0.1, 0.2), steps=(1, 1))
    with pytest.raises(NerfError, match="steps"):
        NerfConfig(voxel_m=(0.1,), steps=(1, 2))
    with pytest.raises(NerfError, match="0"):
        NerfConfig(batch_rays=0)
    cfg = NerfConfig(voxel_m=(0.2, 0.1), steps=(3, 4))
    assert NerfConfig.from_json(cfg.to_json()) == cfg


def test_closed_form_tv_gradient_matches_autograd():
    field = _random_field((0.5, 0.4, 0.3), occ_cell_m=0.1)
    sink = GradSink(field.table.detach())
    value = add_tv_grad_(field, sink, torch.Generator().manual_seed(5), 40, 0.3, 0.7)
    # the same pairs through autograd
    rows = torch.randint(1, field.n_rows + 1, (40,), generator=torch.Generator().manual_seed(5))
    v = field.vertices[rows - 1]
    nx, ny, nz = field.vert_shape
    table = field.table.detach().clone().requires_grad_(True)
    ref = 0.0
    for c, st, sz in zip((v // (ny * nz), (v // nz) % ny, v % nz), (ny * nz, nz, 1), (nx, ny, nz)):
        nb = field.index[(v + st).clamp(max=field.index.numel() - 1)].long()
        ok = ((c < sz - 1) & (nb > 0)).float()
        d = (table[nb] - table[rows]) ** 2 * ok[:, None]
        ref = ref + (0.3 * d[:, 0].sum() + 0.7 * d[:, 1:].mean(-1).sum()) / ok.sum()
    ref.backward()
    assert value == pytest.approx(float(ref.detach()), rel=1e-5)
    assert torch.allclose(sink.grad, table.grad, atol=1e-6)
    sink.clear()  # the next step starts from zero
    assert not sink.grad.any()
