"""Tube-guided data augmentation (paper Sec. IV-B): extra states from the tube, their actions
from the ancillary controller, real views selected by the tube, camera poses for the NeRF.

    x⁺_{t,j} ~ Uniform(x̄*_t ⊕ Z)                                   (extra states)
    u⁺_{t,j} = sat_U(ū*_t + K (x⁺_{t,j} − x̄*_t))                   (eq. tubempc_feedback_policy)
    T⁺_IC = T_IB(x⁺_{t,j}) · T̂_BC,  T̂_BC a perturbed extrinsic      (synthetic observations)
    o⁺_other = S C x⁺_{t,j}
    real views: x̂_{t'} ∈ x̄*_t ⊕ Z, N_real,t = min(inside, ⌊ε̄ N_samples⌋)
"""

from __future__ import annotations

import numpy as np

from tubenerf_flow.frames import O_OTHER_IDX, T_IB, perturb_pose
from tubenerf_flow.imitation.augment_config import AugmentConfig  # noqa: F401 - trainset and rounds import it from here


def policy_images(log, width: int) -> np.ndarray:
    """(T, H, W, 3) uint8: the logged frame nearest each expert step, area-resized to the policy size."""
    import cv2

    from tubenerf_flow.logs.demo_log import decode_jpeg

    height = width * log.camera.height // log.camera.width
    idx = log.step_image_indices()
    out = np.empty((len(idx), height, width, 3), np.uint8)
    for k, i in enumerate(idx):
        out[k] = cv2.resize(decode_jpeg(log.images_jpeg[i]), (width, height), interpolation=cv2.INTER_AREA)
    return out


def real_candidates(x_hat: np.ndarray, x_bar: np.ndarray, u_bar: np.ndarray, design, seed: int):
    """For each step t: the observations t' whose x̂_t' lies in x̄*_t ⊕ Z, in a seeded random order.

    x_hat: (T', 8) database states; x_bar, u_bar: (T, 8), (T, 3) the task's x̄*, ū*.
    Returns CSR arrays (ptr (T+1,), idx (sum,), u (sum, 3)) with u the ancillary action of each.
    """
    from tubenerf_flow.control.rtmpc import ancillary

    lo, hi = design.z.lo, design.z.hi
    ptr, idx, acts = [0], [], []
    for t in range(len(x_bar)):
        dev = x_hat - x_bar[t]
        inside = np.flatnonzero(np.all((dev >= lo) & (dev <= hi), axis=1))
        inside = np.random.default_rng([seed, t]).permutation(inside)
        idx.append(inside)
        acts.append(ancillary(design, u_bar[t], x_bar[t], x_hat[inside]) if len(inside) else np.zeros((0, 3)))
        ptr.append(ptr[-1] + len(inside))
    return (np.array(ptr, np.int64), np.concatenate(idx).astype(np.int64) if idx else np.zeros(0, np.int64),
            np.concatenate(acts).reshape(-1, 3))


def n_real(counts: np.ndarray, n_samples: int, eps_bar: float) -> np.ndarray:
    """N_real,t = min(inside_t, ⌊ε̄ N_samples⌋), so N_real,t / N_samples ≤ ε̄."""
    return np.minimum(counts, int(np.floor(eps_bar * n_samples + 1e-9)))


def sample_tube_states(rng: np.random.Generator, x_bar: np.ndarray, design, n: int) -> np.ndarray:
    """(n, 8) states uniform in x̄*_t ⊕ Z for one step's x̄*_t (8,)."""
    return x_bar + rng.uniform(design.z.lo, design.z.hi, size=(n, len(x_bar)))


def synthetic_camera_poses(rng: np.random.Generator, xs: np.ndarray, T_BC: np.ndarray,
                           rot_sigma_rad: float, trans_sigma_m: float) -> np.ndarray:
    """(n, 4, 4) T_IC = T_IB(x⁺) · T̂_BC with T̂_BC = T_BC perturbed by Gaussian rotation/translation."""
    out = np.empty((len(xs), 4, 4))
    for j, x in enumerate(xs):
        t_bc = perturb_pose(T_BC, rng.normal(0, rot_sigma_rad, 3), rng.normal(0, trans_sigma_m, 3))
        out[j] = T_IB(x) @ t_bc
    return out


def tube_samples(rng: np.random.Generator, design, x_bar: np.ndarray, u_bar: np.ndarray, n: int, T_BC: np.ndarray,
                 rot_sigma_deg: float, trans_sigma_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step's n synthetic samples: states x⁺ (n, 8) ~ U(x̄*_t ⊕ Z), their actions u⁺ (n, 3) =
    sat_U(ū*_t + K (x⁺ − x̄*_t)), and camera poses (n, 4, 4) T_IB(x⁺) · T̂_BC, all drawn from ``rng``."""
    from tubenerf_flow.control.rtmpc import ancillary

    xs = sample_tube_states(rng, x_bar, design, n)
    return xs, ancillary(design, u_bar, x_bar, xs), synthetic_camera_poses(rng, xs, T_BC, np.deg2rad(rot_sigma_deg),
                                                                           trans_sigma_m)


def o_other(xs: np.ndarray) -> np.ndarray:
    """o_other = S C x (C = I): [pz, vx, vy, vz, roll, pitch], (n, 6)."""
    return np.asarray(xs)[:, list(O_OTHER_IDX)]
