"""Imitation beyond behaviour cloning of one demonstration (paper Sec. VI-A, "Method and baselines"
and "Evaluation details"): a NeRF-camera simulator, DAgger and domain-randomized data collection,
and Tube-NeRF augmentation of every collected rollout.

NeRF-camera simulator (the paper's numerical study: PyBullet dynamics, images from the NeRF)::

    x_{t+1} = f(x_t, u_t) + w_t              PyBullet multirotor, w_t the wind force (N)
    I_t     = NeRF(T_IB(x_t) · T_BC)          at the policy resolution, COLMAP intrinsics scaled

Methods (values of ``train.method``; :func:`parse_method`):

    bc            K expert demonstrations per round, BC on everything collected so far
    dagger        β = 1 in round 1 (the expert's demonstration), β = 0 after: the student flies,
                  the expert labels what it visits, aggregate and retrain
    dr-*          the same, under an external constant force from W_T during collection (DR)
    tn{50,100}-*  one demonstration (or DAgger rollout) per round plus tube-guided augmentation
                  of it; the previous policy is updated with the new data only

DAgger labels come from the expert in *shadow mode* (:func:`shadow_expert_controller`): it sees
the same measurements ō_t as the student; at each step it solves eq. ofrtmpc around its estimate
x̂_t and its label is u*_t = sat_U(ū*_t + K (x̂_t − x̄*_t)) (eq. ancillary_controller), while its
observer runs on the input actually applied (eq. estimator with u_t = π_θ(I_t, X^des_t, o_other,t)).

Tube-guided augmentation of a rollout (eq. tubempc_feedback_policy), per step t::

    x⁺ ~ U(x̄*_t ⊕ Z),  u⁺ = sat_U(ū*_t + K (x⁺ − x̄*_t)),  I⁺ = NeRF(T_IB(x⁺) · T̂_BC)
    real views: the rollout's own observations with x̂_t' ∈ x̄*_t ⊕ Z, N_real,t ≤ ⌊ε̄ N_samples⌋

Samples are written in the ``tubenerf-trainset/1`` format (:mod:`tubenerf_flow.policy.dataset`).
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Literal

import numpy as np
import pybullet as p

from tubenerf_flow.augment import n_real, o_other, real_candidates, tube_samples
from tubenerf_flow.camera import Camera
from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.expert import Expert, ExpertStep
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import NX
from tubenerf_flow.nerf.field import Field
from tubenerf_flow.nerf.render import render
from tubenerf_flow.policy.dataset import FORMAT, SOURCE_DEMO, SOURCE_REAL, SOURCE_SYNTHETIC, ShardWriter, read_index
from tubenerf_flow.world.disturbances import sample_wind_force_n
from tubenerf_flow.world.multirotor import World
from tubenerf_flow.world.params import MultirotorParams
from tubenerf_flow.world.rollout import Controller, Rollout, expert_controller, fly

METHODS = ("bc", "dagger", "dr-bc", "dr-dagger", "tn50-bc", "tn100-bc", "tn50-dagger", "tn100-dagger")
"""Every imitation method of the paper's Table (analysis at convergence)."""


class ImitationError(ValueError):
    """A method name, a collection setting or a data set does not fit; the message names the fix."""


# ------------------------------------------------------------------------------------ methods


@dataclass(frozen=True)
class Method:
    """One imitation method: who flies during collection, what robustifies it, how data accumulate."""

    name: str
    """The method's name, one of :data:`METHODS`."""
    imitation: Literal["bc", "dagger"]
    """``bc``: the expert flies every new demonstration; ``dagger``: the student flies (β = 0)."""
    robustification: Literal["none", "dr", "tn"]
    """``dr``: wind from W_T during collection; ``tn``: Tube-NeRF augmentation of collected data."""

    @property
    def student_flies(self) -> bool:
        """True for DAgger rounds after the first (β = 0)."""
        return self.imitation == "dagger"

    @property
    def wind(self) -> bool:
        """True when collection flies under a constant force drawn from W_T (domain randomization)."""
        return self.robustification == "dr"

    @property
    def augments(self) -> bool:
        """True when collected rollouts are augmented inside the tube (Tube-NeRF)."""
        return self.robustification == "tn"

    @property
    def aggregates(self) -> bool:
        """True when each round trains on all data so far (BC, DAgger, DR); Tube-NeRF updates the
        previous policy with the newly collected, augmented data only (paper, footnote of Sec. VI-A)."""
        return self.robustification != "tn"

    @property
    def paper_demos_per_round(self) -> int:
        """The paper's K: 1 for Tube-NeRF, 10 otherwise."""
        return 1 if self.augments else 10


def parse_method(name: str) -> Method:
    """The :class:`Method` named ``name`` (``"dr-dagger"``, ``"tn50-bc"``, ...)."""
    if name not in METHODS:
        raise ImitationError(f"unknown method {name!r}; use one of {', '.join(METHODS)}")
    prefix, _, imitation = name.rpartition("-")
    robust = "none" if not prefix else ("dr" if prefix == "dr" else "tn")
    return Method(name, imitation, robust)  # type: ignore[arg-type]


# --------------------------------------------------------------------- NeRF-camera simulator


@dataclass
class NerfCameraSim:
    """PyBullet multirotor dynamics with the onboard camera rendered by a NeRF.

    Built by :func:`open_nerf_sim`, which owns the PyBullet client. ``camera`` is the policy-size
    camera (the NeRF's COLMAP intrinsics scaled to the training set's images).
    """

    field: Field
    camera: Camera
    """Intrinsics of the rendered images (policy resolution)."""
    T_BC: np.ndarray
    """(4, 4) camera extrinsic used for every image."""
    client: int
    """The PyBullet DIRECT client id holding the vehicle (no scene: the NeRF is the scene)."""
    world: World
    supersample: int = 1
    """Render at this multiple of the policy resolution and area-average down."""

    def render(self, T_IC: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 NeRF image from camera pose T_IC (4, 4) (OpenCV, robot world frame)."""
        return self.render_batch(np.asarray(T_IC)[None])[0]

    def render_batch(self, T_ICs: np.ndarray) -> np.ndarray:
        """(B, H, W, 3) uint8 NeRF images from poses T_ICs (B, 4, 4)."""
        return render(self.field, T_ICs, self.camera, supersample=self.supersample)

    def fly(self, controller: Controller, x_des: np.ndarray, steps: int, rng: np.random.Generator,
            design: TubeDesign, noise_scale: float = 1.0, wind_force_n: np.ndarray | None = None) -> Rollout:
        """Fly ``controller`` along x_des (≥ steps + 1, 8) with NeRF images at every step.

        The episode ends when the state leaves X (``design.x``) or the expert's QP is infeasible
        (both recorded in the Rollout's ``violation``).
        """
        return fly(self.world, controller, x_des, steps, rng, noise_scale=noise_scale, wind_force_n=wind_force_n,
                   render_fn=self.render, T_BC=self.T_BC, state_lo=design.x.lo, state_hi=design.x.hi,
                   stop_on=(InfeasibleMPCError,), camera=self.camera)


@contextlib.contextmanager
def open_nerf_sim(field: Field, camera: Camera, T_BC: np.ndarray, image_hw: tuple[int, int],
                  params: MultirotorParams = MultirotorParams(), supersample: int = 1) -> Iterator[NerfCameraSim]:
    """A :class:`NerfCameraSim` rendering (H, W) = ``image_hw`` images with ``camera`` (any
    resolution, e.g. COLMAP's, scaled here); the PyBullet client is disconnected on exit."""
    h, w = (int(v) for v in image_hw)
    if h < 1 or w < 1 or supersample < 1:
        raise ImitationError(f"image_hw {image_hw!r} and supersample {supersample!r} must be positive")
    client = p.connect(p.DIRECT)
    try:
        world = World(params, client)
        yield NerfCameraSim(field, camera.scaled(w, h), np.asarray(T_BC, dtype=float), client, world, supersample)
    finally:
        p.disconnect(physicsClientId=client)


def reference_from_windows(x_des_windows: np.ndarray) -> np.ndarray:
    """The task reference (T+N+1, 8) behind the demonstration's windows X^des_t (T, N+1, 8).

    Window t is x_des[t : t+N+1] of a reference whose last state is held (``extend_reference``),
    so the reference is the windows' first points, then the last window's tail, then its end held
    once more. An :class:`Expert` on it acts for t = 0 … T-1, like the demonstrator.
    """
    w = np.asarray(x_des_windows, dtype=float)
    if w.ndim != 3 or w.shape[2] != NX or len(w) < 1:
        raise ImitationError(f"x_des windows must be (T, N+1, {NX}), got {w.shape}")
    return np.concatenate([w[:, 0], w[-1, 1:], w[-1, -1:]])


# ----------------------------------------------------------------------------- controllers


def shadow_expert_controller(student: Controller, expert: Expert) -> Controller:
    """The student flies (DAgger's β = 0) while the expert labels every step in shadow mode.

    At step t the student gives u_t from (t, ō_t, I_t); the expert solves eq. ofrtmpc around
    its estimate x̂_t (x̂_0 = ō_0) and returns the :class:`ExpertStep` whose ``u`` is the label
    u*_t, then its observer takes the applied input: x̂_{t+1} = A x̂_t + B u_t + L (ō_t − C x̂_t).
    Each step calls ``expert.reset(x̂_t)`` before ``expert.act``, so a label is exactly
    ``Expert.act`` on (x̂_t, ō_t) from a cold QP start (a test replays it). The info returned
    beside u_t is that ExpertStep.
    """
    d = expert.design
    x_hat: list[np.ndarray] = []

    def controller(t: int, o_bar: np.ndarray, image: np.ndarray | None) -> tuple[np.ndarray, ExpertStep]:
        if t == 0:
            x_hat[:] = [np.asarray(o_bar, dtype=float).copy()]
        u, _ = student(t, o_bar, image)
        u = np.asarray(u, dtype=float)
        expert.reset(x_hat[0])
        label = expert.act(t, o_bar)
        x_hat[0] = d.a @ x_hat[0] + d.b @ u + d.l @ (np.asarray(o_bar, dtype=float) - d.c @ x_hat[0])
        return u, label

    return controller


def student_policy_controller(policy, x_des: np.ndarray, horizon_points: int) -> Controller:
    """``policy(image, X^des_t (N+1, 8), o_other (6,)) -> u (3,)`` as a world controller on x_des."""
    from tubenerf_flow.frames import O_OTHER_IDX

    def controller(t: int, o_bar: np.ndarray, image: np.ndarray | None):
        return policy(image, x_des[t:t + horizon_points], np.asarray(o_bar)[list(O_OTHER_IDX)]), None

    return controller


# ----------------------------------------------------------------------------- collection


@dataclass(frozen=True)
class CollectConfig:
    """How one demonstration (expert or DAgger rollout) is collected in the simulator."""

    steps: int
    """Control steps per rollout (the task length T of the demonstration, or fewer)."""
    noise_scale: float = 1.0
    """Sensing noise as a multiple of the paper's σ (the source domain's)."""
    wind_weight_frac: tuple[float, float] = (0.10, 0.19)
    """W_T: range of the wind force magnitude as fractions of the weight (paper: 10–19 %)."""

    def __post_init__(self):
        if self.steps < 1:
            raise ImitationError(f"CollectConfig.steps={self.steps!r}: must be >= 1")
        if not np.isfinite(self.noise_scale) or self.noise_scale < 0:
            raise ImitationError(f"CollectConfig.noise_scale={self.noise_scale!r}: must be >= 0")
        lo, hi = self.wind_weight_frac
        if not 0 <= lo <= hi < 1:
            raise ImitationError(f"CollectConfig.wind_weight_frac={self.wind_weight_frac!r}: need 0 <= lo <= hi < 1")


def weight_n(params: MultirotorParams = MultirotorParams()) -> float:
    """The vehicle's weight m g (N), the scale of W_T."""
    return params.mass_kg * params.gravity_ms2


def collect(sim: NerfCameraSim, design: TubeDesign, x_des: np.ndarray, method: Method, cfg: CollectConfig,
            seed: int | tuple[int, ...], student=None) -> Rollout:
    """One new demonstration for ``method``: the expert flies (BC) or the student flies and the
    expert labels (DAgger, ``student`` a ``StudentController``); under DR, a constant force from W_T.

    Generators are derived from ``seed``: ``[seed, 0]`` draws x0 and the sensing noise,
    ``[seed, 1]`` the wind, so a DR rollout and a no-wind one with the same seed share x0 and
    noise. The infos of the Rollout are the expert's :class:`ExpertStep` (the labels).
    """
    seq = [seed] if isinstance(seed, int) else list(seed)
    rng, rng_wind = np.random.default_rng([*seq, 0]), np.random.default_rng([*seq, 1])
    wind = sample_wind_force_n(rng_wind, weight_n(sim.world.params), tuple(cfg.wind_weight_frac)) if method.wind else None
    expert = Expert(design, x_des)
    if cfg.steps > expert.n_steps + 1:
        raise ImitationError(f"collect steps {cfg.steps} exceed the reference's {expert.n_steps + 1} steps")
    if method.student_flies:
        if student is None:
            raise ImitationError(f"method {method.name!r}: DAgger rounds need the current student policy")
        ctl = shadow_expert_controller(student_policy_controller(student, x_des, student.config.horizon_points), expert)
    else:
        ctl = expert_controller(expert)
    r = sim.fly(ctl, x_des, cfg.steps, rng, design, cfg.noise_scale, wind)
    r.extras.update(seed=seq, method=method.name)
    return r


def rollout_samples(rollout: Rollout, demo: int) -> dict[str, np.ndarray]:
    """Training rows (``tubenerf-trainset/1`` fields, source 0) of every labelled step of a rollout.

    Row t: the image I_t, o_other of ō_t, X^des_t, the expert's u*_t, its x̂_t (auxiliary label).
    """
    infos = [s for s in rollout.infos if isinstance(s, ExpertStep)]
    n = len(infos)
    if n != len(rollout.infos):
        raise ImitationError("rollout infos must all be ExpertStep labels; fly it with collect()")
    cam = rollout.camera
    h, w = rollout.images.shape[1:3] if rollout.images is not None else (cam.height, cam.width)
    return {
        "images": rollout.images[:n] if n else np.zeros((0, h, w, 3), np.uint8),
        "o_other": o_other(rollout.o_bars[:n]).reshape(n, -1),
        "x_des": np.array([s.x_des_horizon for s in infos]).reshape(n, -1, NX),
        "u": np.array([s.u for s in infos]).reshape(n, 3),
        "x": np.array([s.x_hat for s in infos]).reshape(n, NX),
        "source": np.full(n, SOURCE_DEMO, np.uint8),
        "step": np.arange(n, dtype=np.int32),
        "demo": np.full(n, demo, np.int32),
    }


@dataclass(frozen=True)
class AugmentConfig:
    """Tube-guided augmentation settings (the render stage's, applied to a collected rollout)."""

    n_samples: int
    """N_samples per step, real and synthetic together."""
    eps_bar: float = 0.2
    """ε̄: at most this fraction of a step's samples are real views."""
    rot_sigma_deg: float = 1.0
    """Spread of the extrinsic's rotation perturbation (deg, Gaussian per axis)."""
    trans_sigma_m: float = 0.01
    """Spread of the extrinsic's translation perturbation (m, Gaussian per axis)."""

    def __post_init__(self):
        if self.n_samples < 0 or not 0 < self.eps_bar <= 1 or self.rot_sigma_deg < 0 or self.trans_sigma_m < 0:
            raise ImitationError(f"AugmentConfig n_samples={self.n_samples!r} >= 0, eps_bar={self.eps_bar!r} in (0, 1], "
                                 f"sigmas >= 0 ({self.rot_sigma_deg!r}, {self.trans_sigma_m!r}) required")


def augment_rows(sim: NerfCameraSim, design: TubeDesign, base: dict[str, np.ndarray], steps: np.ndarray,
                 cfg: AugmentConfig, seed: tuple[int, ...], candidates: tuple | None = None) -> dict[str, np.ndarray]:
    """Tube-guided samples (source 1 real, 2 synthetic) for ``steps`` of one labelled rollout.

    ``base`` are the rollout's rows (:func:`rollout_samples`) plus ``x_bar`` (L, 8) and
    ``u_bar`` (L, 3), the expert's x̄*_t and ū*_t. Per step: the first N_real,t of the rollout's
    observations with x̂ ∈ x̄*_t ⊕ Z (seeded order) labelled by the ancillary controller, and
    N_samples − N_real,t states x⁺ ~ U(x̄*_t ⊕ Z) with u⁺ = sat_U(ū*_t + K (x⁺ − x̄*_t)) and
    NeRF images from T_IB(x⁺) · T̂_BC. Step t draws from generator ``[*seed, t]``.
    ``candidates``: :func:`tubenerf_flow.augment.real_candidates` of the rollout, if already computed.
    """
    ptr, idx, cand_u = candidates or real_candidates(base["x"], base["x_bar"], base["u_bar"], design, seed[0])
    k_all = n_real(np.diff(ptr), cfg.n_samples, cfg.eps_bar)
    parts = []
    for t in np.asarray(steps, dtype=int):
        k = int(k_all[t])
        sel = idx[ptr[t]:ptr[t] + k]
        n_syn = cfg.n_samples - k
        xs, us, poses = tube_samples(np.random.default_rng([*seed, int(t)]), design, base["x_bar"][t], base["u_bar"][t],
                                     n_syn, sim.T_BC, cfg.rot_sigma_deg, cfg.trans_sigma_m)
        parts.append({
            "images": np.concatenate([base["images"][sel], sim.render_batch(poses)]),
            "o_other": np.concatenate([base["o_other"][sel], o_other(xs).reshape(n_syn, -1)]),
            "x_des": np.repeat(base["x_des"][t][None], k + n_syn, axis=0),
            "u": np.concatenate([cand_u[ptr[t]:ptr[t] + k], us.reshape(n_syn, 3)]),
            "x": np.concatenate([base["x"][sel], xs.reshape(n_syn, NX)]),
            "source": np.r_[np.full(k, SOURCE_REAL, np.uint8), np.full(n_syn, SOURCE_SYNTHETIC, np.uint8)],
            "step": np.full(k + n_syn, t, np.int32),
            "demo": np.full(k + n_syn, base["demo"][0] if len(base["demo"]) else 0, np.int32),
        })
    return concat_rows(parts, base)


def concat_rows(parts: list[dict[str, np.ndarray]], like: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Row-wise concatenation of training-row dicts (``like`` gives the fields and empty shapes)."""
    keys = ("images", "o_other", "x_des", "u", "x", "source", "step", "demo")
    if not parts:
        return {k: like[k][:0] for k in keys}
    return {k: np.concatenate([q[k] for q in parts]) for k in keys}


def labelled_rows(rollout: Rollout, demo: int) -> dict[str, np.ndarray]:
    """:func:`rollout_samples` plus the expert's x̄*_t (L, 8) and ū*_t (L, 3) for augmentation."""
    rows = rollout_samples(rollout, demo)
    n = len(rows["u"])
    rows["x_bar"] = np.array([s.x_bar for s in rollout.infos[:n]]).reshape(n, NX)
    rows["u_bar"] = np.array([s.u_bar for s in rollout.infos[:n]]).reshape(n, 3)
    return rows


def write_round(folder: str | Path, sim: NerfCameraSim, design: TubeDesign, rollouts: list[Rollout],
                first_demo: int, horizon: int, augment: AugmentConfig | None, n_shards: int,
                seed: tuple[int, ...], randomize=None) -> dict:
    """Write one round's data (the rollouts' labelled steps, plus their tube-guided augmentation
    when ``augment`` is given) as a training set in ``folder``; returns counts per source.

    Step t of every rollout goes to shard t mod ``n_shards`` (rows shuffled inside a shard), so
    a batch of the streaming loader mixes the whole flight. ``randomize`` is an optional
    :class:`~tubenerf_flow.vision.randomize.RandomizeConfig` applied to every image (the
    randomize stage's image-space robustification).
    """
    if n_shards < 1:
        raise ImitationError(f"n_shards={n_shards!r}: must be >= 1")
    bases = [labelled_rows(r, first_demo + j) for j, r in enumerate(rollouts)]
    cands = [real_candidates(b["x"], b["x_bar"], b["u_bar"], design, seed[0]) if augment else None for b in bases]
    writer = ShardWriter(folder, shard_size=10**9, image_hw=(sim.camera.height, sim.camera.width), horizon=horizon,
                         meta={"collected": True, "demos": [first_demo + j for j in range(len(rollouts))],
                               "n_samples": augment.n_samples if augment else 0})
    counts = {SOURCE_DEMO: 0, SOURCE_REAL: 0, SOURCE_SYNTHETIC: 0}
    for s in range(n_shards):
        parts = []
        for j, base in enumerate(bases):
            steps = np.arange(s, len(base["u"]), n_shards)
            parts.append({k: base[k][steps] for k in ("images", "o_other", "x_des", "u", "x", "source", "step", "demo")})
            if augment is not None and augment.n_samples and len(steps):
                parts.append(augment_rows(sim, design, base, steps, augment, (*seed, j), cands[j]))
        batch = concat_rows(parts, bases[0]) if bases else None
        if batch is None or len(batch["u"]) == 0:
            continue
        rng = np.random.default_rng([*seed, 1_000_000 + s])
        order = rng.permutation(len(batch["u"]))
        batch = {k: v[order] for k, v in batch.items()}
        if randomize is not None:
            from tubenerf_flow.vision.randomize import randomize_images

            batch["images"] = randomize_images(batch["images"], randomize, rng)
        for src in counts:
            counts[src] += int(np.sum(batch["source"] == src))
        writer.add(**batch)
        writer.end_shard()
    if writer.n == 0:
        raise ImitationError(f"{folder}: the round collected no labelled step (every rollout failed at once)")
    writer.close()
    return {"samples": sum(counts.values()), "demo_samples": counts[SOURCE_DEMO],
            "real_samples": counts[SOURCE_REAL], "synthetic_samples": counts[SOURCE_SYNTHETIC]}


def combine_trainsets(folders: list[str | Path], out: str | Path) -> Path:
    """A training set in ``out`` whose shards are those of ``folders`` (symbolic links, no copy):
    DAgger's aggregate of every round so far. Returns ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=False)
    indices = [read_index(f) for f in folders]
    if not indices:
        raise ImitationError("combine_trainsets needs at least one training set")
    hw, hz = indices[0].image_hw, indices[0].horizon
    shards = []
    for i, idx in enumerate(indices):
        if idx.image_hw != hw or idx.horizon != hz:
            raise ImitationError(f"{idx.folder}: images {idx.image_hw} / horizon {idx.horizon} differ from "
                                 f"{indices[0].folder}: {hw} / {hz}; collect at the same resolution")
        for file, n in idx.shards:
            name = f"set{i:03d}-{file}"
            os.symlink(Path(idx.folder, file).resolve(), out / name)
            shards.append({"file": name, "n": n})
    index = {"format": FORMAT, "n": sum(s["n"] for s in shards), "image_hw": list(hw), "horizon": hz,
             "shards": shards, "meta": {"combined": [str(f) for f in folders]}}
    tmp = out / "index.json.tmp"
    tmp.write_text(json.dumps(index, indent=1))
    os.replace(tmp, out / "index.json")
    return out


# ----------------------------------------------------------------------------- scoring


def score_policy(sim: NerfCameraSim, design: TubeDesign, student, x_des: np.ndarray, horizon_points: int,
                 envs: tuple[str, ...], episodes: int, steps: int, seed: int, noise_scale: float = 1.0,
                 wind_weight_frac: tuple[float, float] = (0.10, 0.19)) -> dict[str, dict]:
    """Quick closed-loop score of a student in the NeRF-camera simulator, per environment
    (``"noise"``, ``"noise+wind"``): success rate and mean episode length over ``episodes``
    episodes of ``steps`` steps (episode k of an environment uses generators ``[seed, e, k, …]``)."""
    out = {}
    for e, env in enumerate(envs):
        if env not in ("noise", "noise+wind"):
            raise ImitationError(f"score env {env!r}: use 'noise' or 'noise+wind'")
        lengths, succ = [], []
        for k in range(episodes):
            rng = np.random.default_rng([seed, e, k, 0])
            wind = (sample_wind_force_n(np.random.default_rng([seed, e, k, 1]), weight_n(sim.world.params),
                                        tuple(wind_weight_frac)) if env == "noise+wind" else None)
            r = sim.fly(student_policy_controller(student, x_des, horizon_points), x_des, steps, rng, design,
                        noise_scale, wind)
            lengths.append(r.episode_length)
            succ.append(r.success)
        out[env] = {"success_rate": float(np.mean(succ)), "episode_length_mean": float(np.mean(lengths)),
                    "episodes": episodes, "steps": steps}
    return out


# ----------------------------------------------------------------------------- plots


def plot_rounds(rounds_log: list[dict], curves: dict, path: str | Path, title: str) -> Path:
    """PNG: per-epoch losses across rounds (round boundaries marked) and, per environment, the
    quick score's episode length against demonstrations and against training wall time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 3.6), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots(1, 3)
    ep = np.arange(1, len(curves["train_loss"]) + 1)
    ax[0].plot(ep, curves["train_loss"], ".-", label="train")
    if np.any(np.isfinite(curves["val_loss"])):
        ax[0].plot(ep, curves["val_loss"], ".-", label="validation")
    for b in np.flatnonzero(np.diff(curves["round"])) + 1.5:
        ax[0].axvline(b, color="0.6", ls=":", lw=1)
    ax[0].set(yscale="log", xlabel="epoch (all rounds)", ylabel="loss", title=title)
    ax[0].legend(fontsize=7)
    envs = sorted({e for r in rounds_log for e in r.get("score", {})})
    for env in envs:
        demos = [r["demos"] for r in rounds_log if env in r.get("score", {})]
        wall = [r["wall_s"] for r in rounds_log if env in r.get("score", {})]
        length = [r["score"][env]["episode_length_mean"] for r in rounds_log if env in r.get("score", {})]
        ax[1].plot(demos, length, "o-", label=env)
        ax[2].plot(wall, length, "o-", label=env)
    ax[1].set(xlabel="demonstrations", ylabel="episode length (steps)", title="NeRF-camera simulator score")
    ax[2].set(xlabel="collection + training wall time (s)", ylabel="episode length (steps)")
    for a in ax[1:]:
        a.grid(alpha=0.3)
        if envs:
            a.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    return path


def load_field(folder: str | Path, device: str) -> Field:
    """The NeRF in a nerf artifact folder, on ``device`` (inference only)."""
    from tubenerf_flow.nerf.io import load

    field = load(folder, device)
    field.requires_grad_(False)
    return field

