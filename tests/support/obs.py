"""Observations built by hand for the safety tests (layout of docs/interfaces.md)."""

import numpy as np

DT = 0.25
H, L, F, M = 7, 5, 20, 6


def make_obs(humans=(), path_y=0.0, max_humans=M, mpc_action=(0.6, 0.0)):
    """An observation per docs/interfaces.md, robot at the origin heading +x.

    ``humans`` is a list of position histories, oldest first (1..H entries each); the path is
    a straight line of nodes 0.2 m apart along +x at ``y = path_y`` in the robot frame.
    """
    path = np.zeros((L + 1 + F, 4), np.float32)
    path[:, 0] = np.arange(-L, F + 1) * 0.2
    path[:, 1] = path_y
    path[:, 2] = 1.0
    hum = np.zeros((max_humans, H, 2), np.float32)
    lengths = np.zeros(max_humans, np.int64)
    for i, hist in enumerate(humans):
        hist = np.asarray(hist, np.float32).reshape(-1, 2)
        hum[i, : len(hist)] = hist
        lengths[i] = len(hist)
    return {
        "path": path,
        "robot_positions": np.zeros((H - 1, 2), np.float32),
        "robot_velocities": np.zeros((H - 1, 2), np.float32),
        "humans": hum,
        "human_lengths": lengths,
        "mpc_actions": np.tile(np.asarray(mpc_action, np.float32), (4, 1)),
    }


def walker(current, velocity, n=H):
    """History of a human now at ``current`` that walked at ``velocity``, oldest first."""
    k = np.arange(n - 1, -1, -1)[:, None]
    return np.asarray(current) - k * DT * np.asarray(velocity)
