"""fly(): the closed loop shared by the demo, DAgger and evaluation stages."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.frames import GRAVITY_MS2, camera_extrinsic
from tubenerf_flow.world.renderer import default_camera, pybullet_render_fn
from tubenerf_flow.world.disturbances import SensingNoise
from tubenerf_flow.world.errors import WorldConfigError
from tubenerf_flow.world.multirotor import World
from tubenerf_flow.world.params import MultirotorParams
from tubenerf_flow.world.rollout import fly

LO = np.array([-5, -3, 0.3, -4.5, -4.5, -2, -0.7, -0.7])
HI = -LO
HI[2] = 3.0


def pd_controller(x_des: np.ndarray, kp: float = 2.0, kd: float = 2.5):
    """A cascaded PD position controller on the measurement (small-angle inversion)."""

    def controller(t, o_bar, image):
        e_p = x_des[t, :3] - o_bar[:3]
        e_v = x_des[t, 3:6] - o_bar[3:6]
        a = kp * e_p + kd * e_v
        u = np.array([-a[1] / GRAVITY_MS2, a[0] / GRAVITY_MS2, a[2]])
        return np.clip(u, [-0.5, -0.5, -4.0], [0.5, 0.5, 4.0]), {"t": t, "image": image is not None}

    return controller


def _hover_ref(steps: int, pos=(0.0, 0.0, 1.5)) -> np.ndarray:
    x = np.zeros((steps + 1, 8))
    x[:, :3] = pos
    return x


def test_hover_rollout_records_everything(client):
    world = World(MultirotorParams(), client)
    x_des = _hover_ref(20)
    r = fly(world, pd_controller(x_des), x_des, 20, np.random.default_rng(0), noise_scale=0.0,
            state_lo=LO, state_hi=HI)
    assert r.success and r.episode_length == 20 and r.violation is None
    assert r.xs.shape == (21, 8) and r.us.shape == (20, 3) and r.o_bars.shape == (20, 8)
    assert r.T_IBs.shape == (21, 4, 4) and np.allclose(r.t_s, np.arange(21) * 0.1)
    assert np.all(np.abs(r.x0 - x_des[0]) <= 0.1)  # x0 ~ x_des[0] + U(-0.1, 0.1)^8
    assert np.allclose(r.o_bars, r.xs[:-1])  # noise-free
    assert r.images is None and len(r.infos) == 20 and r.controller_ms.shape == (20,)
    assert np.all(r.position_rmse_m(x_des) < 0.1)


def test_same_seed_same_flight_and_noise_is_applied(client):
    world = World(MultirotorParams(), client)
    x_des = _hover_ref(10)
    a = fly(world, pd_controller(x_des), x_des, 10, np.random.default_rng(3), noise_scale=1.0)
    b = fly(world, pd_controller(x_des), x_des, 10, np.random.default_rng(3), noise_scale=1.0)
    assert np.array_equal(a.xs, b.xs) and np.array_equal(a.o_bars, b.o_bars)
    resid = a.o_bars - a.xs[:-1]
    assert np.all(np.abs(resid[:, 0]) > 0) and np.std(resid[:, 0]) > 0.05  # σ_px = 0.2 m
    assert np.all(np.abs(resid) <= 5 * SensingNoise().sigma)


def test_leaving_the_state_box_ends_the_episode(client):
    world = World(MultirotorParams(), client)
    x_des = _hover_ref(40)

    def runaway(t, o_bar, image):
        return np.array([0.0, 0.5, 0.0]), None  # pitch forward: accelerate along +x

    r = fly(world, runaway, x_des, 40, np.random.default_rng(0), noise_scale=0.0,
            x0=np.array([3.0, 0, 1.5, 0, 0, 0, 0, 0]), state_lo=LO, state_hi=HI)
    assert not r.success and r.violation.reason == "state" and r.violation.state_index == 0
    assert r.violation.value > 5.0 and r.xs[-1, 0] > 5.0 and np.all(r.xs[:-1, 0] <= 5.0)
    assert r.episode_length == r.violation.step - 1 == len(r.us) - 1 < 40


def test_wind_pushes_the_flight(client):
    world = World(MultirotorParams(), client)
    x_des = _hover_ref(15)
    x0 = x_des[0].copy()
    calm = fly(world, pd_controller(x_des), x_des, 15, np.random.default_rng(0), 0.0, None, x0)
    windy = fly(world, pd_controller(x_des), x_des, 15, np.random.default_rng(0), 0.0, np.array([0, 2.5, 0]), x0)
    assert np.max(windy.xs[:, 1] - calm.xs[:, 1]) > 0.1  # PD has no integrator: a steady offset


def test_controller_exceptions_end_the_episode_only_when_asked(client):
    world = World(MultirotorParams(), client)
    x_des = _hover_ref(10)

    class Infeasible(RuntimeError):
        pass

    def fails_at_4(t, o_bar, image):
        if t == 4:
            raise Infeasible("QP infeasible")
        return np.zeros(3), None

    r = fly(world, fails_at_4, x_des, 10, np.random.default_rng(0), stop_on=(Infeasible,))
    assert r.violation.reason == "Infeasible" and r.violation.step == 4 and r.episode_length == 4
    with pytest.raises(Infeasible):
        fly(world, fails_at_4, x_des, 10, np.random.default_rng(0))


def test_images_and_30_hz_mapping_frames(scene_client):
    cid, _ = scene_client
    world = World(MultirotorParams(), cid)
    try:
        cam = default_camera()
        x_des = _hover_ref(4)
        ctl = pd_controller(x_des)
        seen = []

        def controller(t, o_bar, image):
            seen.append(None if image is None else image.shape)
            return ctl(t, o_bar, image)

        r = fly(world, controller, x_des, 4, np.random.default_rng(0), noise_scale=0.0,
                render_fn=pybullet_render_fn(cid, cam.scaled(128, 96)), image_every=2,
                mapping_fn=pybullet_render_fn(cid, cam.scaled(160, 120)), mapping_per_step=3)
        assert seen == [(96, 128, 3), None, (96, 128, 3), None]
        assert list(r.image_steps) == [0, 2] and r.images.shape == (2, 96, 128, 3)
        assert np.allclose(r.T_ICs[1], r.T_IBs[2] @ camera_extrinsic(45.0))
        assert r.mapping_images.shape == (12, 120, 160, 3)
        assert np.allclose(np.diff(r.mapping_t_s), 1 / 30)
        assert np.allclose(r.mapping_T_ICs[::3], r.T_IBs[:4] @ camera_extrinsic(45.0))
        sparse = fly(world, ctl, x_des, 4, np.random.default_rng(0), noise_scale=0.0,
                     mapping_fn=pybullet_render_fn(cid, cam.scaled(32, 24)), mapping_per_step=1, mapping_every=3)
        assert np.allclose(sparse.mapping_t_s, [0.0, 0.3]) and sparse.mapping_images.shape == (2, 24, 32, 3)
    finally:
        world.remove()


def test_bad_arguments_are_refused(client):
    world = World(MultirotorParams(), client)
    x_des = _hover_ref(5)
    with pytest.raises(WorldConfigError, match="steps"):
        fly(world, pd_controller(x_des), x_des, 10, np.random.default_rng(0))
    with pytest.raises(WorldConfigError, match="mapping_per_step"):
        fly(world, pd_controller(x_des), x_des, 5, np.random.default_rng(0),
            mapping_fn=lambda T: np.zeros((2, 2, 3), np.uint8), mapping_per_step=5)
