"""Foxglove encodings: quaternions against scipy, the calibration pixel convention, message parsers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tubenerf_flow.camera import Camera
from tubenerf_flow.logs import foxglove as fx
from tubenerf_flow.logs import read_json as rj


def test_quaternions_match_scipy_and_invert() -> None:
    rots = Rotation.random(500, random_state=1)
    # near 180° the trace-based formula loses accuracy: Shepperd's pivoting must not
    flips = Rotation.from_rotvec([[np.pi - 1e-9, 0, 0], [0, np.pi, 0], [0, 0, -np.pi], np.full(3, np.pi / np.sqrt(3))])
    for r in (rots, flips):
        R = r.as_matrix()
        q = fx.quat_xyzw_from_rot(R)
        ref = r.as_quat()  # scalar-last (x, y, z, w)
        ref = ref * np.where(ref[:, 3:] < 0, -1.0, 1.0)
        np.testing.assert_allclose(np.abs(np.sum(q * ref, axis=1)), 1.0, atol=1e-12)
        assert np.all(q[:, 3] >= 0)
        np.testing.assert_allclose(fx.rot_from_quat_xyzw(q), R, atol=2e-15)


def test_quaternion_of_a_known_rotation() -> None:
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(fx.quat_xyzw_from_rot(Rz90), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)


def test_calibration_uses_the_ros_pixel_convention_and_inverts() -> None:
    cam = Camera(128, 96, 100.5, 101.25, 64.0, 48.0, (-0.2, 0.05, 1e-3, -1e-3))
    msg = fx.camera_calibration_msg(5, cam, "camera")
    assert msg["K"][2] == 63.5 and msg["K"][5] == 47.5  # COLMAP centre 64 is ROS pixel 63.5
    assert msg["P"][2] == 63.5 and msg["D"] == [-0.2, 0.05, 1e-3, -1e-3, 0.0]
    t_ns, frame, back = rj.parse_camera_calibration(msg)
    assert (t_ns, frame, back) == (5, "camera", cam)


def test_calibration_without_distortion_coefficients_is_pinhole() -> None:
    msg = fx.camera_calibration_msg(0, Camera(64, 48, 50, 50, 32, 24), "camera")
    msg["D"] = []
    assert rj.parse_camera_calibration(msg)[2].dist == (0.0, 0.0, 0.0, 0.0)
    msg["K"][1] = 0.3
    with pytest.raises(rj.MessageFieldError, match="no skew"):
        rj.parse_camera_calibration(msg)


def test_pose_and_time_round_trip() -> None:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.2, -0.3, 1.0]).as_matrix()
    T[:3, 3] = [1.5, -2.0, 0.25]
    t_ns = 12 * 10**9 + 345
    msg = fx.pose_in_frame_msg(t_ns, "world", T)
    assert msg["timestamp"] == {"sec": 12, "nsec": 345}
    t_back, frame, T_back = rj.parse_pose_in_frame(msg)
    assert (t_back, frame) == (t_ns, "world")
    np.testing.assert_allclose(T_back, T, atol=2e-15)
    tf = fx.frame_transform_msg(t_ns, "base_link", "camera", T)
    np.testing.assert_allclose(rj.parse_frame_transform(tf)[3], T, atol=2e-15)


def test_json_encoding_refuses_nan() -> None:
    with pytest.raises(ValueError):
        fx.encode_message({"x": float("nan")})


@pytest.mark.parametrize(
    ("msg", "needle"),
    [
        ({}, "'timestamp' is missing"),
        ({"timestamp": {"sec": True, "nsec": 0}}, "'timestamp.sec' is True, expected an integer"),
        ({"timestamp": {"sec": 1, "nsec": -1}}, "nsec < 1e9"),
    ],
)
def test_time_errors_name_the_field(msg: dict, needle: str) -> None:
    with pytest.raises(rj.MessageFieldError, match=needle):
        rj.parse_time_ns(msg)
