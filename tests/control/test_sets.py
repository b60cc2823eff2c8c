import numpy as np
import pytest

from tubenerf_flow.control.errors import ControlError
from tubenerf_flow.control.sets import Box


def test_minkowski_and_pontryagin_are_inverse_for_boxes():
    a = Box([-2.0, 0.0], [3.0, 1.0])
    b = Box([-0.5, -0.1], [0.2, 0.3])
    assert a.pontryagin(b).minkowski(b) == a
    # c ∈ A ⊖ B ⇔ c + b ∈ A for all b ∈ B (check on B's corners)
    c = a.pontryagin(b)
    corners = np.array([[x, y] for x in (b.lo[0], b.hi[0]) for y in (b.lo[1], b.hi[1])])
    assert a.contains(c.hi + corners).all() and a.contains(c.lo + corners).all()
    assert not a.contains(c.hi + np.array([0.01, 0.0]) + corners).all()


def test_pontryagin_can_be_empty():
    assert Box([0.0], [1.0]).pontryagin(Box([-0.6], [0.6])).is_empty()
    with pytest.raises(ControlError, match="empty"):
        Box([0.0], [-1.0]).sample(np.random.default_rng(0), 3)


def test_linear_map_is_the_tight_outer_box(rng):
    s = Box([-1.0, -2.0, 0.0], [1.0, 0.5, 3.0])
    m = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, -1.0]])
    img = s.linear_map(m)
    pts = s.sample(rng, 20000) @ m.T
    assert img.contains(pts).all()
    # tight: a vertex of s reaches each face of the image
    verts = np.array(np.meshgrid(*[[lo, hi] for lo, hi in zip(s.lo, s.hi)])).reshape(3, -1).T @ m.T
    np.testing.assert_allclose(verts.max(0), img.hi)
    np.testing.assert_allclose(verts.min(0), img.lo)


def test_contains_clip_and_json(rng):
    b = Box([0.0, -1.0], [1.0, 1.0])
    x = rng.uniform(-3, 3, size=(100, 2))
    assert b.contains(b.clip(x)).all()
    assert b.contains(np.array([0.5, 0.0])) and not b.contains(np.array([1.5, 0.0]))
    assert Box.from_json(b.to_json()) == b
    with pytest.raises(ControlError, match="same shape"):
        Box([0.0], [1.0, 2.0])
