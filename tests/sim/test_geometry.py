import numpy as np
import pytest

from drmpc.core.geometry import from_frame, to_frame, unicycle_arc, wrap_angle


def test_straight_line_when_w_zero():
    x, y, th = unicycle_arc(1.0, 2.0, np.pi / 2, 0.8, 0.0, 0.25)
    assert np.allclose([x, y, th], [1.0, 2.2, np.pi / 2])


def test_exact_arc_matches_circle_geometry():
    # v = 1, w = 1: radius 1 circle about (0, 1) starting at the origin heading +x.
    v, w, dt = 1.0, 1.0, 0.25
    x, y, th = unicycle_arc(0.0, 0.0, 0.0, v, w, dt)
    assert np.isclose(x, np.sin(w * dt))
    assert np.isclose(y, 1.0 - np.cos(w * dt))
    assert np.isclose(th, w * dt)
    # Four quarter-circle steps of pi/2 each bring the robot back around the circle.
    px, py, pth = 0.0, 0.0, 0.0
    for _ in range(4):
        px, py, pth = unicycle_arc(px, py, pth, np.pi / 2, np.pi / 2, 1.0)
    assert np.allclose([px, py], [0.0, 0.0], atol=1e-12)


def test_arc_is_continuous_through_zero_turn_rate():
    a = np.array(unicycle_arc(0.0, 0.0, 0.3, 1.0, 1e-7, 0.25))
    b = np.array(unicycle_arc(0.0, 0.0, 0.3, 1.0, 0.0, 0.25))
    assert np.allclose(a, b, atol=1e-7)


def test_arc_vectorised():
    v = np.array([0.0, 0.5, 1.0])
    w = np.array([1.0, -0.5, 0.0])
    x, y, th = unicycle_arc(np.zeros(3), np.zeros(3), np.zeros(3), v, w, 0.25)
    for i in range(3):
        xi, yi, ti = unicycle_arc(0.0, 0.0, 0.0, v[i], w[i], 0.25)
        assert np.allclose([x[i], y[i], th[i]], [xi, yi, ti])


@pytest.mark.parametrize("theta", [0.0, 1.0, -2.5, 3.1])
def test_frame_round_trip(theta):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5, 2))
    local = to_frame(pts, 1.0, -2.0, theta)
    assert np.allclose(from_frame(local, 1.0, -2.0, theta), pts)


def test_to_frame_axes():
    # A point straight ahead of a robot facing +y is at +x in its frame.
    assert np.allclose(to_frame(np.array([[0.0, 1.0]]), 0.0, 0.0, np.pi / 2), [[1.0, 0.0]])


def test_wrap_angle():
    assert np.allclose(wrap_angle(np.array([3 * np.pi, -3 * np.pi + 0.1])), [-np.pi, -np.pi + 0.1])


@pytest.mark.parametrize("w", [0.0, 1e-9, 0.3, -1.0])
def test_scalar_arc_matches_vectorised(w):
    from drmpc.core.geometry import unicycle_arc_scalar

    a = np.array(unicycle_arc(0.5, -1.0, 2.0, 0.7, w, 0.25), dtype=float)
    b = np.array(unicycle_arc_scalar(0.5, -1.0, 2.0, 0.7, w, 0.25))
    assert np.allclose(a, b, atol=1e-12)
