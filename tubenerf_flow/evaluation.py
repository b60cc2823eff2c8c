"""Closed-loop evaluation of a student against the expert (paper Sec. VI-A).

Each episode flies the task reference for ``steps`` control steps from x0 ~ x^des_0 + U(−0.1, 0.1)^8
in the PyBullet world, whose camera is the "real" one, with sensing noise and optionally a constant
wind force drawn from W_T. The same episode (same x0, noise and wind draws) is flown by the expert,
so the expert gap compares like with like:

    success        no violation of X for the whole episode
    episode length steps flown before the first violation
    stage cost     J = Σ_t ‖x_t − x^des_t‖²_Q + ‖u_t‖²_R
    expert gap     (J_student − J_expert) / J_expert
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubenerf_flow.frames import O_OTHER_IDX


@dataclass(frozen=True)
class Episode:
    env: str
    seed: int
    wind_force_n: list | None


def stage_cost(xs: np.ndarray, us: np.ndarray, x_des: np.ndarray, q: np.ndarray, r: np.ndarray) -> float:
    """Σ_t ‖x_t − x^des_t‖²_Q + ‖u_t‖²_R over the flown steps (xs (L+1, 8), us (L, 3))."""
    n = len(us)
    e = xs[1:n + 1] - x_des[1:n + 1]
    return float(np.einsum("ti,ij,tj->", e, q, e) + np.einsum("ti,ij,tj->", us, r, us))


def student_controller(policy, x_des: np.ndarray, horizon: int):
    """Adapts ``policy(image, X_des_t, o_other) -> u`` to the world's ``controller(t, ō, image)``."""

    def controller(t: int, o_bar: np.ndarray, image: np.ndarray | None):
        return policy(image, x_des[t:t + horizon + 1], o_bar[list(O_OTHER_IDX)]), None

    return controller


def summarize(rows: list[dict], env: str, steps: int) -> dict:
    mine = [r for r in rows if r["env"] == env]
    gaps = [r["expert_gap"] for r in mine if np.isfinite(r["expert_gap"])]
    return {
        "env": env,
        "episodes": len(mine),
        "success_rate": float(np.mean([r["success"] for r in mine])),
        "episode_length_mean": float(np.mean([r["episode_length"] for r in mine])),
        "expert_success_rate": float(np.mean([r["expert_success"] for r in mine])),
        "expert_gap": float(np.mean(gaps)) if gaps else float("nan"),
        "rmse_m": np.mean([r["rmse_m"] for r in mine], axis=0).round(4).tolist(),
        "expert_rmse_m": np.mean([r["expert_rmse_m"] for r in mine], axis=0).round(4).tolist(),
        "steps": steps,
        **({"untrained_episode_length_mean": float(np.mean([r["untrained_episode_length"] for r in mine])),
            "untrained_rmse_m": np.mean([r["untrained_rmse_m"] for r in mine], axis=0).round(4).tolist()}
           if mine and "untrained_episode_length" in mine[0] else {}),
    }
