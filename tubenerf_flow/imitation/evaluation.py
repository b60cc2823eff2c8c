"""Closed-loop evaluation of a student against the expert (paper Sec. VI-A).

Each episode flies the task reference for ``steps`` control steps from x0 ~ x^des_0 + U(−0.1, 0.1)^8
in PyBullet dynamics, the student seeing the built-in world's camera (the "real" one) or images
rendered from the NeRF (the paper's numerical study), with sensing noise and optionally a constant
wind force drawn from W_T. The same episode (same x0, noise and wind draws) is flown by the expert,
so the expert gap compares like with like:

    success        no violation of X for the whole episode
    episode length steps flown before the first violation
    stage cost     J = Σ_t ‖x_t − x^des_t‖²_Q + ‖u_t‖²_R
    expert gap     (J_student − J_expert) / J_expert

:func:`score_policy` is the score of the same two environments in the NeRF-camera simulator that
the train stage takes after every round (the paper's study: 10 episodes per environment).
"""

from __future__ import annotations

import contextlib
import weakref

import numpy as np

from tubenerf_flow.imitation.methods import ENVS, WIND_WEIGHT_FRAC, ImitationError
from tubenerf_flow.imitation.seeds import WIND_SEED


def stage_cost(xs: np.ndarray, us: np.ndarray, x_des: np.ndarray, q: np.ndarray, r: np.ndarray) -> float:
    """Σ_t ‖x_t − x^des_t‖²_Q + ‖u_t‖²_R over the flown steps (xs (L+1, 8), us (L, 3))."""
    n = len(us)
    e = xs[1:n + 1] - x_des[1:n + 1]
    return float(np.einsum("ti,ij,tj->", e, q, e) + np.einsum("ti,ij,tj->", us, r, us))


def expert_gap(student, expert, x_des: np.ndarray, design) -> float:
    """(J_student − J_expert) / J_expert over the steps both rollouts flew (NaN if none, or J_expert = 0)."""
    n = min(student.episode_length, expert.episode_length)
    j_s, j_e = (stage_cost(r.xs[:n + 1], r.us[:n], x_des, design.q, design.r) for r in (student, expert))
    return (j_s - j_e) / j_e if n > 0 and j_e > 0 else float("nan")


def env_wind(env: str, rng: np.random.Generator, weight_n: float,
             wind_weight_frac: tuple[float, float] = WIND_WEIGHT_FRAC) -> np.ndarray | None:
    """The constant force (3,) N of an episode of ``env`` (None without wind), drawn from ``rng``."""
    from tubenerf_flow.world.disturbances import sample_wind_force_n

    if env not in ENVS:
        raise ImitationError(f"environment {env!r}: use one of {ENVS}")
    return sample_wind_force_n(rng, weight_n, tuple(wind_weight_frac)) if env == "noise+wind" else None


def plan_episodes(envs, episodes: int, steps: int, x_des: np.ndarray, noise_scale: float,
                  wind_weight_frac: tuple[float, float], seed: int) -> list[dict]:
    """The evaluation episodes, as plain JSON for the executor: per environment ``episodes`` of
    them, episode k of env e seeded ``seed + WIND_SEED e' + k`` (e' = 1 with wind), winds drawn in
    order from generator ``seed``."""
    from tubenerf_flow.world.params import MultirotorParams

    rng = np.random.default_rng(seed)
    weight_n = MultirotorParams().weight_n
    eps = []
    for env in envs:
        for k in range(episodes):
            wind = env_wind(env, rng, weight_n, wind_weight_frac)
            eps.append({"env": env, "seed": int(seed + WIND_SEED * (env == "noise+wind") + k), "steps": steps,
                        "x_des": x_des.tolist(), "noise_scale": noise_scale,
                        "wind_force_n": None if wind is None else wind.tolist()})
    return eps


def evaluation_reference(design, trajectory: str | None, x_des_windows: np.ndarray, steps: int) -> tuple[np.ndarray, int]:
    """The reference ``x_des`` (≥ steps + 1 + N, 8) the episodes fly, and their step count.

    A named trajectory (the built-in world's) is rebuilt exactly and checked inside X̄
    (:func:`~tubenerf_flow.imitation.world_sim.task_reference`); any other (a user's flight) is the
    task's own windows X^des_t (T, N+1, 8), cut to at most T steps and its end held.
    """
    from tubenerf_flow.control.trajectories import TRAJECTORIES, extend_reference
    from tubenerf_flow.imitation.nerf_sim import reference_from_windows
    from tubenerf_flow.imitation.world_sim import task_reference

    if trajectory in TRAJECTORIES:
        return task_reference(design, trajectory, steps=steps), steps
    windows = np.asarray(x_des_windows, dtype=float)
    steps = min(steps, len(windows))
    return extend_reference(reference_from_windows(windows)[:steps + 1], windows.shape[1] - 1), steps


def training_views(align_json: dict, holdout_every: int) -> np.ndarray:
    """(M, 3) centres of the cameras the NeRF was fitted on (the nerf stage's held-out frames left out)."""
    from tubenerf_flow.nerf.evaluate import holdout_mask

    T = np.asarray(align_json["T_IC"], dtype=float)
    return T[~holdout_mask(len(T), holdout_every), :3, 3]


class EpisodeWorker:
    """Once per executor worker: the vehicle and the student's camera, the trained student and,
    optionally, an untrained one of the same architecture.

    ``job["camera"]`` "world": the built-in world (PyBullet client and room) renders the images;
    "nerf": the NeRF-camera simulator (:mod:`.nerf_sim`) does, at the student's resolution. The
    clients are disconnected when the worker is dropped or its process exits."""

    def __init__(self, job: dict):
        import torch

        from tubenerf_flow.control.tube import TubeDesign
        from tubenerf_flow.policy.controller import StudentController
        from tubenerf_flow.policy.net import load_student, untrained_like

        torch.set_num_threads(1)
        stack = contextlib.ExitStack()
        weakref.finalize(self, stack.close)
        trained = load_student(job["student"])
        self.policy = StudentController(trained, job["device"])
        self.untrained = StudentController(untrained_like(trained), job["device"]) if job["untrained"] else None
        self.design = TubeDesign.from_json(job["design"])
        self.views_xyz, self.far_m = None, None
        if job["camera"] == "world":
            from tubenerf_flow.imitation.world_sim import WorldSpec, open_world

            sim = stack.enter_context(open_world(WorldSpec.from_json(job["world"])))
            self.camera = sim.spec.policy_camera()
            self.world, self.T_BC, self.render_fn = sim.world, sim.spec.T_BC, sim.renderer(self.camera)
        else:
            from tubenerf_flow.imitation.nerf_sim import load_field, open_nerf_sim
            from tubenerf_flow.nerf.io import load_camera

            sim = stack.enter_context(open_nerf_sim(load_field(job["nerf"], job["device"]), load_camera(job["nerf"]),
                                                    np.array(job["T_BC"]), trained.config.image_hw,
                                                    supersample=job["supersample"]))
            self.camera, self.world, self.T_BC, self.render_fn = sim.camera, sim.world, sim.T_BC, sim.render
            self.views_xyz, self.far_m = np.array(job["views_xyz"]), float(job["far_m"])

    def fly_student(self, policy, ep: dict):
        from tubenerf_flow.imitation.collect import student_controller

        return self._fly(student_controller(policy, np.array(ep["x_des"])), ep, render=True)

    def fly_expert(self, ep: dict):
        from tubenerf_flow.control.expert import Expert
        from tubenerf_flow.world.rollout import expert_controller

        return self._fly(expert_controller(Expert(self.design, np.array(ep["x_des"]))), ep, render=False)

    def _fly(self, controller, ep: dict, render: bool):
        from tubenerf_flow.control.errors import InfeasibleMPCError
        from tubenerf_flow.world.rollout import fly

        design = self.design
        return fly(self.world, controller, np.array(ep["x_des"]), ep["steps"], np.random.default_rng(ep["seed"]),
                   noise_scale=ep["noise_scale"], wind_force_n=_wind(ep), render_fn=self.render_fn if render else None,
                   T_BC=self.T_BC, state_lo=design.x.lo, state_hi=design.x.hi, camera=self.camera if render else None,
                   stop_on=() if render else (InfeasibleMPCError,))

    def far_share(self, rollout) -> dict:
        """NeRF camera: the share of the rendered frames whose camera centre is farther than ``far_m``
        from every training view, and the farthest distance (m)."""
        if self.views_xyz is None or not len(rollout.T_ICs):
            return {}
        centres = rollout.T_ICs[:, :3, 3]
        d = np.min(np.linalg.norm(centres[:, None] - self.views_xyz[None], axis=2), axis=1)
        return {"nerf_far_share": round(float(np.mean(d > self.far_m)), 4), "nerf_far_max_m": round(float(d.max()), 3)}


def _wind(ep: dict) -> np.ndarray | None:
    return None if ep["wind_force_n"] is None else np.array(ep["wind_force_n"])


def episode(worker: EpisodeWorker, ep: dict) -> dict:
    """One episode flown by the student and by the expert (and the untrained student, if any)."""
    design, x_des = worker.design, np.array(ep["x_des"])
    r = worker.fly_student(worker.policy, ep)
    e = worker.fly_expert(ep)
    extra = worker.far_share(r)
    if worker.untrained is not None:
        r0 = worker.fly_student(worker.untrained, ep)
        extra["untrained_episode_length"] = int(r0.episode_length)
        extra["untrained_rmse_m"] = r0.position_rmse_m(x_des).tolist()
    return {**extra, "env": ep["env"], "seed": ep["seed"], "success": bool(r.success), "episode_length": int(r.episode_length),
            "expert_success": bool(e.success), "expert_episode_length": int(e.episode_length),
            "expert_gap": expert_gap(r, e, x_des, design),
            "rmse_m": r.position_rmse_m(x_des).tolist(), "expert_rmse_m": e.position_rmse_m(x_des).tolist(),
            "xy": r.xs[:, :2].tolist(), "expert_xy": e.xs[:, :2].tolist(),
            "violation": r.violation.message if r.violation else ""}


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
        **({"nerf_far_share_mean": round(float(np.mean([r["nerf_far_share"] for r in mine])), 4),
            "nerf_far_share_max": float(max(r["nerf_far_share"] for r in mine)),
            "nerf_far_max_m": float(max(r["nerf_far_max_m"] for r in mine))}
           if mine and "nerf_far_share" in mine[0] else {}),
    }


def score_policy(sim, design, student, x_des: np.ndarray, envs: tuple[str, ...], episodes: int, steps: int,
                 seed: int, noise_scale: float = 1.0,
                 wind_weight_frac: tuple[float, float] = WIND_WEIGHT_FRAC, experts: dict | None = None) -> dict[str, dict]:
    """Closed-loop score of a student in the NeRF-camera simulator ``sim``, per environment: success
    rate, mean episode length and mean expert gap over ``episodes`` episodes of ``steps`` steps
    (episode k of environment e uses generators ``[seed, e, k, 0]`` for x0 and noise, ``[seed, e, k, 1]``
    for the wind), the expert flying the same episodes (no images). The student's episodes of every
    environment are flown side by side (:func:`~tubenerf_flow.imitation.lockstep.fly_lockstep`: one
    batched render a step). ``experts`` caches the expert's flights by (env, k) across calls with the
    same episodes (every round of the train stage)."""
    from tubenerf_flow.control.errors import InfeasibleMPCError
    from tubenerf_flow.control.expert import Expert
    from tubenerf_flow.imitation.collect import student_controller
    from tubenerf_flow.imitation.lockstep import fly_lockstep
    from tubenerf_flow.world.rollout import expert_controller, fly

    experts = {} if experts is None else experts
    plan = [(e, env, k, env_wind(env, np.random.default_rng([seed, e, k, 1]), sim.world.params.weight_n,
                                 wind_weight_frac))
            for e, env in enumerate(envs) for k in range(episodes)]

    def student_flight(e: int, k: int, wind):
        return lambda own: own.fly(student_controller(student, x_des), x_des, steps,
                                   np.random.default_rng([seed, e, k, 0]), design, noise_scale, wind)

    flown = fly_lockstep(sim, [student_flight(e, k, wind) for e, _, k, wind in plan])
    rows = {env: [] for env in envs}
    for (e, env, k, wind), r in zip(plan, flown):
        if (env, k) not in experts:
            experts[(env, k)] = fly(sim.world, expert_controller(Expert(design, x_des)), x_des, steps,
                                    np.random.default_rng([seed, e, k, 0]), noise_scale=noise_scale, wind_force_n=wind,
                                    T_BC=sim.T_BC, state_lo=design.x.lo, state_hi=design.x.hi,
                                    stop_on=(InfeasibleMPCError,))
        rows[env].append((r, experts[(env, k)]))
    out = {}
    for env, pairs in rows.items():
        gaps = [g for g in (expert_gap(r, x, x_des, design) for r, x in pairs) if np.isfinite(g)]
        out[env] = {"success_rate": float(np.mean([r.success for r, _ in pairs])),
                    "episode_length_mean": float(np.mean([r.episode_length for r, _ in pairs])),
                    "expert_gap": round(float(np.mean(gaps)), 5) if gaps else float("nan"),
                    "expert_success_rate": float(np.mean([x.success for _, x in pairs])), "episodes": episodes,
                    "steps": steps}
    return out
