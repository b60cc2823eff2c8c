"""Tiny synthetic demonstration logs: 20 textured 64x48 JPEGs, 10 expert steps, horizon N = 3."""

from __future__ import annotations

import cv2
import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import T_IB_batch, camera_extrinsic
from tubenerf_flow.logs.demo_log import DemoLog

N_IMAGES, N_STEPS, HORIZON = 20, 10, 3
W, H = 64, 48


def make_log(seed: int = 0, ground_truth: bool = True) -> DemoLog:
    """A flight whose values are random (so a swapped or dropped field cannot go unnoticed)."""
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(N_IMAGES):
        bgr = cv2.resize(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), (W, H), interpolation=cv2.INTER_LINEAR)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        images.append(buf.tobytes())
    # times on the 1 ns grid (as the demo stage produces them): ns / 1e9
    image_t_s = (1_000_000_000 + np.arange(N_IMAGES) * 33_333_333 + rng.integers(0, 1000, N_IMAGES)) / 1e9
    step_t_s = (1_000_000_000 + np.arange(N_STEPS) * 100_000_000) / 1e9
    x = rng.normal(scale=[1, 1, 0.5, 1, 1, 1, 0.2, 0.2], size=(N_STEPS, 8))
    x_true = x + rng.normal(scale=0.01, size=x.shape)
    cam = Camera(W, H, fx=52.123456789, fy=51.987654321, cx=32.25, cy=23.875, dist=(-0.1234, 0.0456, 1e-4, -2e-4))
    return DemoLog(
        camera=cam,
        T_BC=camera_extrinsic(45.0),
        image_t_s=image_t_s,
        images_jpeg=images,
        est_t_s=step_t_s.copy(),
        est_T_IB=T_IB_batch(x),
        step_t_s=step_t_s,
        o_bar=x_true + rng.normal(scale=0.1, size=x.shape),
        u=rng.normal(size=(N_STEPS, 3)),
        u_bar=rng.normal(size=(N_STEPS, 3)),
        x_bar=rng.normal(size=(N_STEPS, 8)),
        x_des=rng.normal(size=(N_STEPS, HORIZON + 1, 8)),
        x_hat=x,
        solve_ms=rng.uniform(0.2, 3.0, N_STEPS),
        gt_t_s=step_t_s.copy() if ground_truth else None,
        gt_T_IB=T_IB_batch(x_true) if ground_truth else None,
        x_true=x_true if ground_truth else None,
        meta={"trajectory": "lemniscate", "seed": seed, "world": {"scene_seed": 7, "wind_n": [0.1, 0.0, 0.0]}},
    )
