"""The nonlinear multirotor in PyBullet: rigid-body dynamics, drag, wind and the attitude loop.

The vehicle is one PyBullet rigid body with the mass and inertia of the authors' hexacopter
(andretag/mav_sim HX14) and *no* collision or visual shape: it never collides with the scene
(leaving the state box ends an episode, see :mod:`tubenerf_flow.world.rollout`) and it never
appears in the onboard camera, which shares the client with the scene.

Per physics step (``physics_hz``) the body receives, all in ``LINK_FRAME`` (the body frame B,
FLU; PyBullet's world-frame forces are unreliable):

    f_B = [0, 0, T] + f_drag,B + R_IBᵀ f_wind,I          (N)
    τ_B = τ_att - c_ω ω_B                                (N m)
    f_drag,B = -(c1 |v_B| + c2 |v_B|²) v_B / |v_B|        (mav_sim's isotropic drag)

The cascaded low level runs at ``attitude_hz`` and holds its outputs between ticks:

* attitude: :class:`AttitudeController`, the geometric controller of Lee et al. (CDC 2010)
  used by mav_sim, tracking a first-order reference model of the commanded roll and pitch
  (the expert model's tau_roll_s, tau_pitch_s, k_roll, k_pitch) with feedforward rates, so
  the closed-loop roll/pitch step response is the model's; yaw is held at 0.
* thrust: T = m (g + u_thrust) / (cos roll cos pitch) with tilt compensation (the default,
  so a_z = u_thrust as in the hover-linearized model), clipped to the thrust limits.

The high-level input u = [roll_cmd, pitch_cmd, thrust] is held for 1 / control_hz s.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from tubenerf_flow.frames import NU, NX, rot_rpy, rpy_from_rot
from tubenerf_flow.world.errors import WorldConfigError, WorldStateError
from tubenerf_flow.world.params import MultirotorParams


def _vee(m: np.ndarray) -> np.ndarray:
    """Vector (3,) of a skew-symmetric matrix (3, 3)."""
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


class AttitudeController:
    """Roll/pitch reference model plus geometric attitude tracking (Lee et al., CDC 2010).

    The reference model is the expert model's attitude dynamics,
    θ_ref' = (k θ_cmd - θ_ref) / tau for roll and pitch, integrated exactly over each tick;
    its rate and acceleration are the feedforward ω_d, ω̇_d of Lee's controller

        τ = -k_R e_R - k_ω e_ω + ω × J ω - J (ω^ Rᵀ R_d ω_d - Rᵀ R_d ω̇_d),
        e_R = ½ (R_dᵀ R - Rᵀ R_d)^∨,  e_ω = ω - Rᵀ R_d ω_d,

    with R_d = Rz(0) Ry(pitch_ref) Rx(roll_ref), so that the closed-loop roll and pitch follow
    the first-order model and yaw is held at 0.
    """

    def __init__(self, params: MultirotorParams):
        self.params = params
        self.k_r, self.k_w = params.attitude_gains()
        self.j = np.asarray(params.inertia_kgm2, dtype=float)
        self.ref_rad = np.zeros(2)
        """Reference-model state [roll_ref, pitch_ref] (rad)."""

    def reset(self, roll_rad: float, pitch_rad: float) -> None:
        """Start the reference model at the current attitude."""
        self.ref_rad = np.array([roll_rad, pitch_rad], dtype=float)

    def torque_nm(self, r_ib: np.ndarray, omega_b_rad_s: np.ndarray, roll_cmd_rad: float,
                  pitch_cmd_rad: float, dt_s: float) -> np.ndarray:
        """Body torque (3,) for this tick, then advance the reference model by dt_s.

        r_ib: (3, 3) current attitude R_IB; omega_b_rad_s: (3,) body rate.
        Clipped to ±``max_torque_nm``.
        """
        prm = self.params
        lim = prm.max_tilt_cmd_rad
        target = np.array([prm.k_roll * float(np.clip(roll_cmd_rad, -lim, lim)),
                           prm.k_pitch * float(np.clip(pitch_cmd_rad, -lim, lim))])
        tau = np.array([prm.tau_roll_s, prm.tau_pitch_s])
        (roll, pitch) = self.ref_rad
        (droll, dpitch) = (target - self.ref_rad) / tau  # Euler rates of the reference
        (ddroll, ddpitch) = -np.array([droll, dpitch]) / tau
        r_d = rot_rpy(roll, pitch, 0.0)
        cr, sr = np.cos(roll), np.sin(roll)
        # ZYX Euler rates (yaw rate 0) -> body rates of R_d, and their derivative
        w_d = np.array([droll, cr * dpitch, -sr * dpitch])
        dw_d = np.array([ddroll, cr * ddpitch - sr * droll * dpitch, -sr * ddpitch - cr * droll * dpitch])
        w = omega_b_rad_s
        r_rel = r_ib.T @ r_d
        e_r = 0.5 * _vee(r_d.T @ r_ib - r_ib.T @ r_d)
        e_w = w - r_rel @ w_d
        w_hat = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        feedforward = np.cross(w, self.j * w) - self.j * (w_hat @ r_rel @ w_d - r_rel @ dw_d)
        torque = -self.k_r * e_r - self.k_w * e_w + feedforward
        self.ref_rad = target + (self.ref_rad - target) * np.exp(-dt_s / tau)
        return np.clip(torque, -prm.max_torque_nm, prm.max_torque_nm)


def collective_thrust_n(params: MultirotorParams, r_ib: np.ndarray, thrust_ms2: float) -> float:
    """Collective thrust (N) along body z for u_thrust = thrust_ms2 (mass-normalized, minus g).

    With ``tilt_compensation`` the command is divided by cos(roll) cos(pitch) = R_IB[2, 2]
    (floored at 0.5, i.e. 60° of tilt) so the vertical acceleration is u_thrust.
    """
    t = params.mass_kg * (params.gravity_ms2 + float(thrust_ms2))
    if params.tilt_compensation:
        t /= max(float(r_ib[2, 2]), 0.5)
    return float(np.clip(t, params.min_thrust_to_weight * params.weight_n,
                         params.max_thrust_to_weight * params.weight_n))


def drag_force_b_n(params: MultirotorParams, v_b_ms: np.ndarray) -> np.ndarray:
    """Isotropic body drag (3,) in N: -(c1 |v| + c2 |v|²) v / |v| (mav_sim), v_b_ms: (3,)."""
    speed = float(np.linalg.norm(v_b_ms))
    if speed < 1e-6:
        return np.zeros(3)
    return -(params.lin_drag_ns_per_m + params.quad_drag_ns2_per_m2 * speed) * v_b_ms


class World:
    """One simulated multirotor in a PyBullet client (the client is owned by the caller).

    ``World(params, client)`` adds the vehicle body to ``client`` (a ``p.connect(p.DIRECT)``
    id), sets gravity and the time step. The dynamics are deterministic: the randomness of
    an episode (noise, wind, x0) is drawn by :func:`tubenerf_flow.world.rollout.fly` from the
    generator it is handed. Other bodies in the client (the scene) do not interact with it.
    """

    def __init__(self, params: MultirotorParams, client: int):
        if not p.isConnected(physicsClientId=client):
            raise WorldConfigError(f"PyBullet client {client!r} is not connected; create it with "
                                   "pybullet.connect(pybullet.DIRECT) and pass its id")
        self.params = params
        self.client = client
        p.setGravity(0.0, 0.0, -params.gravity_ms2, physicsClientId=client)
        p.setTimeStep(1.0 / params.physics_hz, physicsClientId=client)
        p.setPhysicsEngineParameter(numSubSteps=0, physicsClientId=client)
        self.body = p.createMultiBody(baseMass=params.mass_kg, baseCollisionShapeIndex=-1,
                                      baseVisualShapeIndex=-1, basePosition=[0.0, 0.0, 1.0],
                                      physicsClientId=client)
        p.changeDynamics(self.body, -1, linearDamping=0.0, angularDamping=0.0,
                         localInertiaDiagonal=list(params.inertia_kgm2), physicsClientId=client)
        self.attitude = AttitudeController(params)
        self.t_s = 0.0
        self._is_reset = False

    # --- state -----------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, yaw_rad: float = 0.0) -> None:
        """Place the vehicle at state x0 (8,) with zero body rates and time 0."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
            raise WorldConfigError(f"World.reset needs a finite state x0 of shape ({NX},), got {x0!r}")
        quat = Rotation.from_matrix(rot_rpy(x0[6], x0[7], yaw_rad)).as_quat()  # x, y, z, w
        p.resetBasePositionAndOrientation(self.body, x0[:3].tolist(), quat.tolist(), physicsClientId=self.client)
        p.resetBaseVelocity(self.body, x0[3:6].tolist(), [0.0, 0.0, 0.0], physicsClientId=self.client)
        self.attitude.reset(x0[6], x0[7])
        self.t_s = 0.0
        self._is_reset = True

    def _kinematics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_I (3,), R_IB (3, 3), v_I (3,), ω_B (3,)) of the base."""
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        vel, omega_i = p.getBaseVelocity(self.body, physicsClientId=self.client)
        r = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        return np.array(pos), r, np.array(vel), r.T @ np.array(omega_i)

    def state(self) -> np.ndarray:
        """True state x (8,): [p (m), v (m/s), roll, pitch (rad)] in the yaw-fixed frame.

        Roll and pitch are the Rz(yaw) Ry(pitch) Rx(roll) angles of R_IB, so they are
        measured in the yaw-fixed frame Ī whatever the (small) residual yaw.
        """
        pos, r, vel, _ = self._kinematics()
        roll, pitch, _ = rpy_from_rot(r)
        return np.concatenate([pos, vel, [roll, pitch]])

    def yaw_rad(self) -> float:
        """Residual yaw (rad); the attitude loop holds it near 0."""
        return rpy_from_rot(self._kinematics()[1])[2]

    def body_rates_rad_s(self) -> np.ndarray:
        """Body angular velocity ω_B (3,) in rad/s."""
        return self._kinematics()[3]

    def pose(self) -> np.ndarray:
        """The real body-to-world pose T_IB (4, 4), including the residual yaw."""
        pos, r, _, _ = self._kinematics()
        t = np.eye(4)
        t[:3, :3] = r
        t[:3, 3] = pos
        return t

    # --- stepping --------------------------------------------------------------------------
    def advance(self, u: np.ndarray, wind_force_n: np.ndarray | None, n_ticks: int) -> None:
        """Hold u (3,) for ``n_ticks`` attitude-loop ticks under a world-frame force (3,) in N."""
        if not self._is_reset:
            raise WorldStateError("World.advance called before World.reset(x0); reset the world first")
        u = np.asarray(u, dtype=float)
        if u.shape != (NU,) or not np.all(np.isfinite(u)):
            raise WorldConfigError(f"World.step needs a finite input u of shape ({NU},), got {u!r}")
        f_wind_i = np.zeros(3) if wind_force_n is None else np.asarray(wind_force_n, dtype=float)
        if f_wind_i.shape != (3,) or not np.all(np.isfinite(f_wind_i)):
            raise WorldConfigError(f"wind_force_n must be a finite (3,) world-frame force, got {wind_force_n!r}")
        prm, cid, body = self.params, self.client, self.body
        dt_tick_s = 1.0 / prm.attitude_hz
        for _ in range(n_ticks):
            kinematics = self._kinematics()
            _, r, _, omega_b = kinematics
            tau_att = self.attitude.torque_nm(r, omega_b, u[0], u[1], dt_tick_s)
            thrust = collective_thrust_n(prm, r, u[2])
            for k in range(prm.physics_per_tick):
                # the tick's first physics step starts from the state just read: no second query
                _, r, vel, omega_b = kinematics if k == 0 else self._kinematics()
                f_b = np.array([0.0, 0.0, thrust]) + drag_force_b_n(prm, r.T @ vel) + r.T @ f_wind_i
                tau_b = tau_att - prm.angular_drag_nms * omega_b
                p.applyExternalForce(body, -1, f_b.tolist(), [0.0, 0.0, 0.0], p.LINK_FRAME, physicsClientId=cid)
                p.applyExternalTorque(body, -1, tau_b.tolist(), p.LINK_FRAME, physicsClientId=cid)
                p.stepSimulation(physicsClientId=cid)
        self.t_s += n_ticks / prm.attitude_hz

    def step(self, u: np.ndarray, wind_force_n: np.ndarray | None = None) -> None:
        """Advance one control step (1 / control_hz s, the paper's Ts) holding u (3,)."""
        self.advance(u, wind_force_n, self.params.ticks_per_control)

    def remove(self) -> None:
        """Remove the vehicle body from the client (the client stays connected)."""
        p.removeBody(self.body, physicsClientId=self.client)
        self._is_reset = False
