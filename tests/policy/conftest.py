"""Fixtures of the policy tests; the synthetic data helpers live in squares.py."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from squares import HORIZON, HW, square_samples, write_square_set  # noqa: F401

@pytest.fixture(autouse=True)
def _one_thread():
    """One thread: on a shared 2-core machine, 2 OpenMP threads collapse under contention."""
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def square_set(tmp_path_factory) -> Path:
    return write_square_set(tmp_path_factory.mktemp("square") / "set", n=640, shard_size=160)


@pytest.fixture(scope="session")
def tiny_set(tmp_path_factory) -> Path:
    """Few samples, for tests of the training loop's mechanics rather than of learning."""
    return write_square_set(tmp_path_factory.mktemp("tiny") / "set", n=160, shard_size=64)


@pytest.fixture(scope="session")
def trained_small(square_set):
    """A small student trained briefly on the square task (shared by several tests)."""
    from tubenerf_flow.policy.net import StudentConfig
    from tubenerf_flow.policy.train import TrainConfig, train_student

    torch.set_num_threads(1)
    cfg = StudentConfig(arch="small", image_hw=HW, horizon_points=HORIZON, hidden=(128, 64))
    return train_student(square_set, cfg, TrainConfig(max_epochs=12, val_every=5, patience=12, seed=0))
