import cv2
import numpy as np
import pytest
import torch

from tubenerf_flow.policy.controller import StudentController
from tubenerf_flow.policy.loader import ShardDataset
from tubenerf_flow.policy.net import PolicyConfigError, StudentConfig
from tubenerf_flow.policy.train import TrainConfig, fit_norm_stats, plot_curves, train_student

from squares import HORIZON, HW, square_samples, write_square_set

SMALL = StudentConfig(arch="small", image_hw=HW, horizon_points=HORIZON, hidden=(128, 64))


def _constant_predictor_val_loss(folder, val_every: int) -> float:
    """Loss of predicting the training-set mean (0 in normalized units) on the validation split."""
    train = fit_norm_stats(ShardDataset(folder, "train", val_every))
    b = next(ShardDataset(folder, "val", val_every, shuffle=False).batches(10_000))
    std = lambda s: np.maximum(s, SMALL.std_floor)  # noqa: E731
    mse_u = np.mean(((b["u"] - train.u_mean) / std(train.u_std)) ** 2)
    mse_x = np.mean(((b["x"] - train.x_mean) / std(train.x_std)) ** 2)
    return float(mse_u + mse_x)


def test_learns_the_square_task_and_beats_a_constant(trained_small, square_set):
    r = trained_small
    assert r.n_train == 512 and r.n_val == 128 and r.epochs_run == 12
    const = _constant_predictor_val_loss(square_set, 5)
    assert const > 1.5
    assert r.val_loss[r.best_epoch] < 0.5 * r.val_loss[0]
    assert r.val_loss[r.best_epoch] < 0.3 * const
    assert r.train_loss[-1] < 0.2 * r.train_loss[0]
    # in raw units the xy estimate from the image is far better than a constant (std 0.58 m)
    b = next(ShardDataset(square_set, "val", 5, shuffle=False).batches(128))
    ctrl = StudentController(r.model)
    xy = np.stack([ctrl.step(im, xd, oo)[1][:2] for im, xd, oo in zip(b["images"], b["x_des"], b["o_other"])])
    rmse = float(np.sqrt(np.mean((xy - b["x"][:, :2]) ** 2)))
    assert rmse < 0.3, rmse


def test_training_is_deterministic_per_seed(tiny_set):
    cfg = TrainConfig(max_epochs=2, val_every=5, seed=3)
    a = train_student(tiny_set, SMALL, cfg)
    b = train_student(tiny_set, SMALL, cfg)
    c = train_student(tiny_set, SMALL, TrainConfig(max_epochs=2, val_every=5, seed=4))
    assert a.train_loss == b.train_loss and a.val_loss == b.val_loss
    for k, v in a.model.state_dict().items():
        assert torch.equal(v, b.model.state_dict()[k]), k
    assert a.train_loss != c.train_loss


def test_early_stopping_triggers_and_restores_best(tiny_set):
    calls = []
    # nothing after epoch 1 counts as an improvement: stops after 1 + patience epochs
    r = train_student(tiny_set, SMALL, TrainConfig(max_epochs=20, patience=2, min_delta=1e9, val_every=5),
                      progress=lambda *a: calls.append(a))
    assert r.stopped_early and r.epochs_run == 3 and r.best_epoch == 0
    assert [c[0] for c in calls] == [1, 2, 3] and all(c[1] == 20 for c in calls)
    assert calls[2][3] == r.val_loss[2]


def test_continue_from_state_keeps_what_was_learned(trained_small, square_set, tmp_path):
    prev = trained_small
    more = write_square_set(tmp_path / "more", n=160, shard_size=80, seed=9)
    state = prev.model.state_dict()
    cont = train_student(more, SMALL, TrainConfig(max_epochs=1, val_every=5, lr=1e-5), init_state=state)
    fresh = train_student(more, SMALL, TrainConfig(max_epochs=1, val_every=5, lr=1e-5))
    assert cont.val_loss[0] < 0.5 * fresh.val_loss[0]
    torch.testing.assert_close(cont.model.u_std, prev.model.u_std)  # kept the previous statistics
    with pytest.raises(PolicyConfigError, match="init_state"):
        train_student(more, StudentConfig(arch="squeezenet", image_hw=HW, horizon_points=HORIZON),
                      TrainConfig(max_epochs=1), init_state=state)


def test_continue_with_refit_takes_the_statistics_of_a_wider_set(trained_small, tmp_path):
    """A later imitation round (wind) visits states and actions far outside the first demonstration's
    spread: refit_normalization continues from the weights on the new set's own statistics, where
    the previous statistics put the targets many standard deviations out."""
    from tubenerf_flow.policy.dataset import ShardWriter

    rng = np.random.default_rng(11)
    with ShardWriter(tmp_path / "wide", 80, HW, HORIZON, meta={"task": "square, 5x the spread"}) as wr:
        for start in range(0, 160, 40):
            s = square_samples(40, rng, HW)
            s["u"], s["x"] = 5 * s["u"], 5 * s["x"]
            wr.add(**s, source=np.zeros(40, np.uint8), step=np.arange(start, start + 40), demo=0)
    state = trained_small.model.state_dict()
    cfg = TrainConfig(max_epochs=1, val_every=5)
    kept = train_student(tmp_path / "wide", SMALL, cfg, init_state=state)
    refit = train_student(tmp_path / "wide", SMALL, TrainConfig(max_epochs=1, val_every=5, refit_normalization=True),
                          init_state=state)
    stats = fit_norm_stats(ShardDataset(tmp_path / "wide", "train", 5))
    np.testing.assert_allclose(refit.model.u_std.numpy().ravel(), np.maximum(stats.u_std, SMALL.std_floor), rtol=1e-5)
    assert refit.train_loss[0] < 3 < 10 < kept.train_loss[0], (refit.train_loss, kept.train_loss)


def test_curves_png(trained_small, tmp_path):
    path = plot_curves(trained_small, tmp_path / "curves.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def test_controller_resizes_with_inter_area(trained_small):
    rng = np.random.default_rng(0)
    s = square_samples(1, rng, hw=(96, 128))
    big = s["images"][0]
    ctrl = StudentController(trained_small.model)
    small = cv2.resize(big, (HW[1], HW[0]), interpolation=cv2.INTER_AREA)
    u_big = ctrl(big, s["x_des"][0], s["o_other"][0])
    u_small = ctrl(small, s["x_des"][0], s["o_other"][0])
    assert u_big.shape == (3,) and u_big.dtype == np.float64
    np.testing.assert_array_equal(u_big, u_small)
    with pytest.raises(PolicyConfigError, match="uint8"):
        ctrl(big.astype(np.float32), s["x_des"][0], s["o_other"][0])


def test_training_resizes_dataset_images_like_inter_area():
    from tubenerf_flow.policy.net import Student
    from tubenerf_flow.policy.train import _inputs

    s = square_samples(2, np.random.default_rng(4), hw=(96, 128))
    batch = {k: torch.from_numpy(np.asarray(v, dtype=np.float32 if k != "images" else np.uint8))
             for k, v in s.items()}
    img, _, _ = _inputs(Student(SMALL), batch)
    ref = np.stack([cv2.resize(im, (HW[1], HW[0]), interpolation=cv2.INTER_AREA) for im in s["images"]])
    np.testing.assert_allclose(img.permute(0, 2, 3, 1).numpy() * 255, ref, atol=0.51)  # cv2 rounds to uint8


def test_in_memory_and_streamed_training_are_deterministic_and_see_the_same_rows(tiny_set):
    """The default holds the splits in memory (one permutation of the whole split per epoch);
    in_memory=False streams the shards. Both are deterministic, and the memory set holds the streamed rows."""
    from tubenerf_flow.policy.train import MemorySet

    mem = train_student(tiny_set, SMALL, TrainConfig(max_epochs=2, val_every=5, lr_schedule="cosine"))
    again = train_student(tiny_set, SMALL, TrainConfig(max_epochs=2, val_every=5, lr_schedule="cosine"))
    disk = train_student(tiny_set, SMALL, TrainConfig(max_epochs=2, val_every=5, in_memory=False))
    assert mem.train_loss == again.train_loss and np.isfinite(disk.train_loss).all()
    assert mem.n_train == disk.n_train and mem.n_val == disk.n_val
    val = MemorySet(ShardDataset(tiny_set, "val", 5), HW, shuffle=False)
    b = next(val.batches(1000))
    ref = np.concatenate([r["images"] for r in ShardDataset(tiny_set, "val", 5, shuffle=False).batches(1000)])
    assert b["images"].dtype == torch.float32 and tuple(b["images"].shape[1:]) == (3, *HW)
    np.testing.assert_array_equal((b["images"] * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy(), ref)
    with pytest.raises(PolicyConfigError, match="lr_schedule"):
        TrainConfig(lr_schedule="step")
