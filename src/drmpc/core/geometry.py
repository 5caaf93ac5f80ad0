"""Small SE(2) helpers shared by the simulator, the observation builder and the MPC."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def raise_centre_distance(robot_radius: float, human_radius: float, edge_distance: float) -> float:
    """The centre-to-centre distance at which a robot and a person are ``edge_distance`` apart.

    The paper states the safety-human raise as an edge-to-edge distance; the simulator, the
    CVMM check, the heuristic's detour and the runtime's experience stream compare centre
    distances, and all turn the one into the other here.
    """
    return robot_radius + human_radius + edge_distance


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Wrap an array of angles to [-pi, pi)."""
    return np.asarray((np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def wrap_scalar(angle: float) -> float:
    """Wrap one angle to [-pi, pi)."""
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


def to_frame(points: FloatArray, x: float, y: float, theta: float) -> FloatArray:
    """Express world points ``(..., 2)`` in the frame of a pose ``(x, y, theta)``."""
    c, s = np.cos(theta), np.sin(theta)
    dx = points[..., 0] - x
    dy = points[..., 1] - y
    out = np.empty(points.shape, dtype=np.float64)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    return out


def from_frame(points: FloatArray, x: float, y: float, theta: float) -> FloatArray:
    """Inverse of :func:`to_frame`: frame points ``(..., 2)`` back to the world."""
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty(points.shape, dtype=np.float64)
    out[..., 0] = x + c * points[..., 0] - s * points[..., 1]
    out[..., 1] = y + s * points[..., 0] + c * points[..., 1]
    return out


def unicycle_arc(
    x: FloatArray | float,
    y: FloatArray | float,
    theta: FloatArray | float,
    v: FloatArray | float,
    w: FloatArray | float,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Integrate unicycle kinematics exactly over ``dt`` with constant ``(v, w)``.

    The robot moves on a circular arc of radius ``v / w`` (a straight line when ``w`` is
    near zero, where the series limit is used to stay accurate). Works element-wise on
    arrays, so the MPC and the CVMM check can roll out many candidates at once.

    Returns:
        ``(x', y', theta')`` with ``theta'`` wrapped to [-pi, pi).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    dth = w * dt
    small = np.abs(dth) < 1e-6
    # sin(th + dth) - sin(th) = 2 cos(th + dth/2) sin(dth/2); the sinc form is exact and
    # continuous through w = 0.
    half = 0.5 * dth
    sinc = np.where(small, 1.0 - half * half / 6.0, np.sin(half) / np.where(small, 1.0, half))
    chord = v * dt * sinc
    mid = theta + half
    nx = x + chord * np.cos(mid)
    ny = y + chord * np.sin(mid)
    nth = (theta + dth + np.pi) % (2.0 * np.pi) - np.pi
    return nx, ny, nth


def unicycle_arc_scalar(
    x: float, y: float, theta: float, v: float, w: float, dt: float
) -> tuple[float, float, float]:
    """:func:`unicycle_arc` for one pose, with ``math`` instead of numpy (the env's hot path)."""
    half = 0.5 * w * dt
    sinc = 1.0 - half * half / 6.0 if abs(half) < 5e-7 else math.sin(half) / half
    chord = v * dt * sinc
    mid = theta + half
    nth = (theta + 2.0 * half + math.pi) % (2.0 * math.pi) - math.pi
    return x + chord * math.cos(mid), y + chord * math.sin(mid), nth
