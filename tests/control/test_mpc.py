"""Tests of the path-tracking MPC (a_MPC): bounds, robustness, goal behaviour, tracking."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drmpc.control.mpc import MPCTracker
from drmpc.control.mpc_config import MPCConfig, MPCResult
from drmpc.core.config import RobotConfig
from drmpc.core.geometry import unicycle_arc, wrap_scalar
from drmpc.scenario.path import ReferencePath

DT = 0.25
GOAL_RADIUS = 0.3  # env success region (TerminationConfig.goal_radius)
GOAL_HEADING = 0.5  # env heading threshold at the goal (TerminationConfig.goal_heading)


# ---------------------------------------------------------------- paths


def circle(center: tuple[float, float], radius: float, start_angle: float, ccw: bool, n: int = 200):
    """Closed circle polyline of ``n`` segments starting at ``start_angle`` (radians)."""
    sign = 1.0 if ccw else -1.0
    t = start_angle + sign * np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.column_stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)])


def arc(center, radius, a0, a1, n=60):
    t = np.linspace(a0, a1, n + 1)
    return np.column_stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)])


def s_curve() -> ReferencePath:
    """2 m straight, left quarter arc r=2, right quarter arc r=2, 2 m straight."""
    pts = np.vstack(
        [
            [[0.0, 0.0]],
            arc((2.0, 2.0), 2.0, -np.pi / 2, 0.0),
            arc((6.0, 2.0), 2.0, np.pi, np.pi / 2)[1:],
            [[8.0, 4.0]],
        ]
    )
    return ReferencePath(pts)


def hairpin() -> ReferencePath:
    """5 m straight, half circle of radius 1 m (= v_max / w_max), 5 m straight back."""
    pts = np.vstack([[[-2.0, -1.0]], arc((3.0, 0.0), 1.0, -np.pi / 2, np.pi / 2), [[-2.0, 1.0]]])
    return ReferencePath(pts)


# name -> (path, arclength intervals that are straight)
def tracking_paths() -> dict[str, tuple[ReferencePath, list[tuple[float, float]]]]:
    cw = ReferencePath(circle((0.0, 0.0), 4.0, -np.pi / 2, ccw=False))  # from (0,-4), heading pi
    ccw = ReferencePath(circle((0.0, 0.0), 4.0, np.pi / 2, ccw=True))  # from (0,4), heading pi
    up = ReferencePath([[0.0, -4.0], [0.0, 4.0]])
    down = ReferencePath([[0.0, 4.0], [0.0, -4.0]])
    s = s_curve()
    hp = hairpin()
    loop = ReferencePath([[0.0, 0.0], [5.0, 0.0], [5.0, 3.0], [0.0, 3.0]], closed=True)
    return {
        "paper_circle_cw": (cw, []),
        "paper_straight_up": (up, [(0.0, up.length)]),
        "paper_circle_ccw": (ccw, []),
        "paper_straight_down": (down, [(0.0, down.length)]),
        "s_curve": (s, [(0.0, 2.0), (2.0 + 2.0 * np.pi, s.length)]),
        "hairpin": (hp, [(0.0, 5.0), (5.0 + np.pi, hp.length)]),
        "closed_loop": (loop, [(0.0, loop.length)]),
    }


# ---------------------------------------------------------------- closed loop


@dataclasses.dataclass
class Run:
    success: bool
    steps: int
    nnt: float
    deviations: np.ndarray  # per step (after the move)
    arclengths: np.ndarray
    actions: np.ndarray
    results: list[MPCResult]
    max_beyond_end: float
    outcome: str
    poses: np.ndarray


def at_goal(path: ReferencePath, pose: np.ndarray, s: float) -> bool:
    d = float(np.hypot(*(pose[:2] - path.end_point)))
    he = abs(wrap_scalar(float(pose[2]) - path.end_heading))
    # The progress condition keeps a closed loop's start (which is its goal) from counting.
    return d < GOAL_RADIUS and he < GOAL_HEADING and s > path.length - 2 * GOAL_RADIUS


def closed_loop(
    path: ReferencePath,
    start: tuple[float, float, float] | None = None,
    tracker: MPCTracker | None = None,
    max_steps: int | None = None,
    steps_after_goal: int = 0,
) -> Run:
    """Simulate: solve, apply a_MPC with the exact arc, localise with the previous s as hint.

    Success as in the env: inside the goal region; passing the last node before that fails.
    """
    mpc = tracker if tracker is not None else MPCTracker(MPCConfig(), RobotConfig())
    pose = np.array(start if start is not None else path.start_pose, dtype=np.float64)
    # Hint at the start: on a closed path the start is also the end.
    s = path.localise(pose[:2], hint_s=0.0).s
    if max_steps is None:
        max_steps = int(4 * path.length / DT) + 100
    devs, arcs, acts, results, poses = [], [], [], [], []
    success_step = -1
    max_beyond = 0.0
    outcome = "timeout"
    k = 0
    while k < max_steps:
        res = mpc.solve(pose, path, s)
        results.append(res)
        v, w = res.actions[0]
        acts.append((v, w))
        nx, ny, nth = unicycle_arc(pose[0], pose[1], pose[2], v, w, DT)
        pose = np.array([float(nx), float(ny), float(nth)])
        loc = path.localise(pose[:2], hint_s=s)
        s = loc.s
        devs.append(loc.distance)
        arcs.append(s)
        poses.append(pose.copy())
        k += 1
        if success_step < 0:
            if at_goal(path, pose, s):
                success_step = k
                outcome = "success"
                max_steps = k + steps_after_goal
            elif loc.beyond_end > 0.0 and s > path.length - 2 * GOAL_RADIUS:
                outcome = "end_deviation"
                break
        else:
            max_beyond = max(max_beyond, loc.beyond_end)
    steps = success_step if success_step > 0 else k
    return Run(
        success=success_step > 0,
        steps=steps,
        nnt=steps * DT / path.length,
        deviations=np.asarray(devs),
        arclengths=np.asarray(arcs),
        actions=np.asarray(acts),
        results=results,
        max_beyond_end=max_beyond,
        outcome=outcome,
        poses=np.asarray(poses),
    )


def assert_in_bounds(actions: np.ndarray, robot: RobotConfig) -> None:
    assert np.all(np.isfinite(actions))
    assert np.all(actions[:, 0] >= robot.v_min)
    assert np.all(actions[:, 0] <= robot.v_max)
    assert np.all(np.abs(actions[:, 1]) <= robot.w_max)


# ---------------------------------------------------------------- config and API


def test_config_defaults_follow_the_reference() -> None:
    cfg = MPCConfig()
    assert cfg.horizon == 4
    assert cfg.dt == 0.25
    assert cfg.ref_speed_ratio == 0.99
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.horizon = 5  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"horizon": 0},
        {"dt": 0.0},
        {"ref_speed_ratio": 1.5},
        {"max_iterations": 0},
        {"position_weight": -1.0},
        {"heading_weight": float("nan")},
        {"position_weight": 0.0, "heading_weight": 0.0},
        {"stop_decel": 0.0},
        {"stall_lead": -1.0},
    ],
)
def test_config_rejects_invalid_values(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        MPCConfig(**kwargs)


def test_result_shapes_and_states_are_the_exact_arc_rollout() -> None:
    path = s_curve()
    mpc = MPCTracker()
    pose = np.array([0.3, 0.2, 0.4])
    res = mpc.solve(pose, path, path.localise(pose[:2]).s)
    n = MPCConfig().horizon
    assert res.actions.shape == (n, 2)
    assert res.states.shape == (n + 1, 3)
    assert not res.fallback
    assert res.status in ("converged", "iteration_limit")
    assert 1 <= res.iterations <= MPCConfig().max_iterations
    assert res.solve_time > 0
    assert math.isfinite(res.cost)
    np.testing.assert_allclose(res.states[0], pose)
    x, y, th = pose
    for k in range(n):
        x, y, th = unicycle_arc(x, y, th, res.actions[k, 0], res.actions[k, 1], DT)
        np.testing.assert_allclose(res.states[k + 1, :2], [x, y], atol=1e-9)
        assert abs(wrap_scalar(float(res.states[k + 1, 2] - th))) < 1e-9


@pytest.mark.parametrize(
    ("pose", "s"),
    [
        ((np.nan, 0.0, 0.0), 0.0),
        ((0.0, np.inf, 0.0), 0.0),
        ((0.0, 0.0, -np.inf), 0.0),
        ((0.0, 0.0, 0.0), np.nan),
        ((0.0, 0.0, 0.0), np.inf),
        ((0.0, 0.0), 0.0),
    ],
)
def test_non_finite_or_malformed_inputs_are_rejected(pose: tuple, s: float) -> None:
    mpc = MPCTracker()
    with pytest.raises(ValueError):
        mpc.solve(np.array(pose), s_curve(), s)


def test_heading_is_taken_modulo_two_pi() -> None:
    path = hairpin()
    a = MPCTracker().solve((0.0, -0.8, 0.3), path, 2.0)
    b = MPCTracker().solve((0.0, -0.8, 0.3 + 4 * np.pi), path, 2.0)
    np.testing.assert_allclose(a.actions, b.actions, atol=1e-6)


def test_jacobian_matches_finite_differences() -> None:
    # The SQP's quality rests on the analytic linearisation of the exact-arc rollout.
    rng = np.random.default_rng(3)
    path = s_curve()
    mpc = MPCTracker()
    for _ in range(20):
        x0, y0, th0 = rng.uniform(-1, 3), rng.uniform(-1, 3), rng.uniform(-np.pi, np.pi)
        ref = mpc._references(path, rng.uniform(0, path.length))
        u = np.column_stack([rng.uniform(0, 1, 4), rng.uniform(-1, 1, 4)]).reshape(-1)
        ev = mpc._evaluate(x0, y0, th0, u, ref, jacobian=True)
        assert ev is not None
        jac = ev[2].copy()
        num = np.empty_like(jac)
        eps = 1e-6
        for i in range(u.size):
            up, um = u.copy(), u.copy()
            up[i] += eps
            um[i] -= eps
            rp = mpc._evaluate(x0, y0, th0, up, ref, jacobian=False)
            rm = mpc._evaluate(x0, y0, th0, um, ref, jacobian=False)
            assert rp is not None and rm is not None
            num[:, i] = (rp[1] - rm[1]) / (2 * eps)
        np.testing.assert_allclose(jac, num, atol=1e-6)


# ---------------------------------------------------------------- bounds and robustness


@pytest.mark.parametrize(
    "robot",
    [
        RobotConfig(),
        RobotConfig(v_max=0.5, w_max=2.0),
        RobotConfig(v_min=0.1, v_max=1.5, w_max=0.5),
    ],
)
def test_bounds_always_respected_on_random_poses_and_paths(robot: RobotConfig) -> None:
    rng = np.random.default_rng(11)
    mpc = MPCTracker(MPCConfig(), robot)
    path = ReferencePath([[0.0, 0.0], [1.0, 0.0]])
    for i in range(600):
        if i % 12 == 0:
            pts = np.cumsum(rng.normal(size=(int(rng.integers(2, 8)), 2)) * 2.0, axis=0)
            path = ReferencePath(pts, closed=bool(rng.integers(0, 2)))
        if i % 40 == 0:
            mpc.reset()
        scale = 50.0 if i % 7 == 0 else 6.0  # some poses far off the path
        pose = np.array([*rng.uniform(-scale, scale, 2), rng.uniform(-10, 10)])
        s = rng.uniform(-1.0, path.length + 1.0)  # out-of-range s is clamped
        res = mpc.solve(pose, path, s)
        assert_in_bounds(res.actions, robot)
        assert np.all(np.isfinite(res.states))
        assert not res.fallback, res.status


def test_unsolved_qp_falls_back_within_bounds(monkeypatch: pytest.MonkeyPatch) -> None:
    robot = RobotConfig()
    path = hairpin()
    mpc = MPCTracker(MPCConfig(), robot)

    def unsolved(q, px, x, y):  # noqa: ANN001, ANN202 - test double
        return np.full_like(x, np.nan), y, False, "qp maximum iterations reached"

    monkeypatch.setattr(mpc, "_solve_qp", unsolved)
    run = closed_loop(path, tracker=mpc, max_steps=30)
    assert all(r.fallback and r.status.startswith("fallback:qp") for r in run.results)
    for r in run.results:
        assert_in_bounds(r.actions, robot)
        assert np.all(np.isfinite(r.states))
        assert r.iterations == 0
    # Without a previous plan the fallback is pure pursuit, which still makes progress.
    assert run.arclengths[-1] > 3.0


def test_osqp_iteration_cap_never_breaks_bounds() -> None:
    # One ADMM iteration rarely meets the tolerance: a mix of fallbacks and solutions.
    robot = RobotConfig()
    run = closed_loop(s_curve(), tracker=MPCTracker(MPCConfig(osqp_max_iter=1), robot))
    assert any(r.fallback for r in run.results)
    for r in run.results:
        assert_in_bounds(r.actions, robot)
        assert np.all(np.isfinite(r.states))


def test_solver_exception_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    path = s_curve()
    mpc = MPCTracker()
    first = mpc.solve(path.start_pose, path, 0.0)
    assert not first.fallback

    def broken(*args: object) -> None:
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(mpc, "_solve_qp", broken)
    res = mpc.solve(path.start_pose, path, 0.0)
    assert res.fallback
    assert "RuntimeError" in res.status
    # The previous plan, shifted by one step.
    np.testing.assert_allclose(res.actions[:-1], first.actions[1:])
    assert_in_bounds(res.actions, RobotConfig())


def test_public_osqp_api_gives_the_same_plan() -> None:
    path = hairpin()
    fast, public = MPCTracker(), MPCTracker()
    public._raw = None  # force the documented OSQP.update/solve path
    pose = np.array(path.start_pose)
    s = 0.0
    for _ in range(15):
        a, b = fast.solve(pose, path, s), public.solve(pose, path, s)
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-8)
        x, y, th = unicycle_arc(pose[0], pose[1], pose[2], a.actions[0, 0], a.actions[0, 1], DT)
        pose = np.array([float(x), float(y), float(th)])
        s = path.localise(pose[:2], hint_s=s).s


def test_new_path_drops_the_warm_start() -> None:
    p1, p2 = s_curve(), hairpin()
    mpc = MPCTracker()
    closed_loop(p1, tracker=mpc, max_steps=10)
    pose = (0.0, -1.2, 0.2)
    a = mpc.solve(pose, p2, 2.0)
    b = MPCTracker().solve(pose, p2, 2.0)
    np.testing.assert_allclose(a.actions, b.actions, atol=1e-12)


# ---------------------------------------------------------------- warm start


@pytest.mark.parametrize("name", ["s_curve", "hairpin", "paper_circle_cw"])
def test_warm_start_needs_fewer_iterations_than_cold(name: str) -> None:
    path = tracking_paths()[name][0]
    cfg = MPCConfig(max_iterations=30, tolerance=1e-6)
    warm, cold = MPCTracker(cfg), MPCTracker(cfg)
    pose = np.array(path.start_pose)
    s = 0.0
    it_warm, it_cold = [], []
    for k in range(60):
        rw = warm.solve(pose, path, s)
        cold.reset()
        rc = cold.solve(pose, path, s)
        # Both reach the same optimum; only the effort differs.
        assert abs(rw.cost - rc.cost) <= 1e-6 * (1.0 + rc.cost)
        if k > 0:
            it_warm.append(rw.iterations)
            it_cold.append(rc.iterations)
        x, y, th = unicycle_arc(pose[0], pose[1], pose[2], rw.actions[0, 0], rw.actions[0, 1], DT)
        pose = np.array([float(x), float(y), float(th)])
        s = path.localise(pose[:2], hint_s=s).s
    assert sum(it_warm) < sum(it_cold)


def test_warm_start_lowers_the_one_iteration_cost_on_the_hairpin() -> None:
    path = hairpin()
    cfg = MPCConfig(max_iterations=1)
    warm, cold, exact = MPCTracker(cfg), MPCTracker(cfg), MPCTracker(MPCConfig(max_iterations=30))
    pose = np.array(path.start_pose)
    s = 0.0
    gap_warm, gap_cold = 0.0, 0.0
    for _ in range(50):
        best = exact.solve(pose, path, s)
        cold.reset()
        gap_warm += warm.solve(pose, path, s).cost - best.cost
        gap_cold += cold.solve(pose, path, s).cost - best.cost
        x, y, th = unicycle_arc(
            pose[0], pose[1], pose[2], best.actions[0, 0], best.actions[0, 1], DT
        )
        pose = np.array([float(x), float(y), float(th)])
        s = path.localise(pose[:2], hint_s=s).s
    assert gap_warm < gap_cold


# ---------------------------------------------------------------- closed-loop tracking


@pytest.mark.parametrize("name", list(tracking_paths()))
def test_closed_loop_tracking(name: str) -> None:
    path, straights = tracking_paths()[name]
    run = closed_loop(path)
    assert run.success, run.outcome
    assert run.nnt <= 1.1, run.nnt
    assert not any(r.fallback for r in run.results)
    assert_in_bounds(run.actions, RobotConfig())
    assert float(np.mean(run.deviations)) <= 0.1
    if straights:
        on_straight = np.zeros(run.arclengths.shape, dtype=bool)
        for a, b in straights:
            on_straight |= (run.arclengths >= a) & (run.arclengths <= b)
        assert float(np.mean(run.deviations[on_straight])) <= 0.05
    else:
        assert float(np.mean(run.deviations)) <= 0.05


def test_paper_path_cycle_with_one_tracker() -> None:
    # The reference task cycles the four paths; each starts where the previous ended, with a
    # 90 degree heading change, and the tracker is reused (a new Path drops the warm start).
    paths = tracking_paths()
    mpc = MPCTracker()
    pose: tuple[float, float, float] | None = None
    for name in ["paper_circle_cw", "paper_straight_up", "paper_circle_ccw", "paper_straight_down"]:
        path = paths[name][0]
        run = closed_loop(path, start=pose, tracker=mpc)
        assert run.success, (name, run.outcome)
        last = run.poses[-1]
        pose = (float(last[0]), float(last[1]), float(last[2]))


# ---------------------------------------------------------------- goal behaviour


@pytest.mark.parametrize("name", list(tracking_paths()))
def test_stops_at_the_goal_without_passing_it(name: str) -> None:
    path = tracking_paths()[name][0]
    run = closed_loop(path, steps_after_goal=40)
    assert run.success, run.outcome
    after = slice(run.steps, None)
    for pose in run.poses[after]:
        assert np.hypot(*(pose[:2] - path.end_point)) < GOAL_RADIUS
        assert abs(wrap_scalar(float(pose[2]) - path.end_heading)) < GOAL_HEADING
    assert run.max_beyond_end < 1e-3
    # It comes to rest on the goal.
    assert np.all(np.abs(run.actions[-10:]) < 1e-3)
    final = run.poses[-1]
    assert np.hypot(*(final[:2] - path.end_point)) < 0.02


@pytest.mark.parametrize("lateral", [-0.25, 0.0, 0.2])
@pytest.mark.parametrize("heading", [-0.4, 0.0, 0.3])
def test_short_path_from_offset_start_stops_on_the_goal(lateral: float, heading: float) -> None:
    path = ReferencePath([[0.0, 0.0], [2.5, 0.0]])
    run = closed_loop(path, start=(0.0, lateral, heading), steps_after_goal=30)
    assert run.success, run.outcome
    assert run.max_beyond_end < 1e-3
    final = run.poses[-1]
    assert np.hypot(*(final[:2] - path.end_point)) < 0.1
    assert abs(wrap_scalar(float(final[2]))) < 0.1


def test_plan_near_the_goal_ends_on_the_goal() -> None:
    path = ReferencePath([[0.0, 0.0], [3.0, 0.0]])
    res = MPCTracker().solve((2.4, 0.0, 0.0), path, 2.4)
    # The reference clamps at the goal, so the plan brakes to stop on it.
    assert np.all(res.states[:, 0] <= 3.0 + 1e-3)
    assert abs(res.states[-1, 0] - 3.0) < 0.02
    assert res.actions[-1, 0] < 0.05


def test_deceleration_limit_brakes_gradually() -> None:
    robot = RobotConfig(max_linear_accel=1.0)
    path = ReferencePath([[0.0, 0.0], [6.0, 0.0]])
    run = closed_loop(path, tracker=MPCTracker(MPCConfig(), robot), steps_after_goal=20)
    assert run.success
    assert run.max_beyond_end < 1e-3
    dv = np.diff(run.actions[:, 0])
    # Braking in steps of about a * dt (the reference profile), not in one step.
    assert dv.min() > -2.0 * 1.0 * DT


# ---------------------------------------------------------------- paths behind the robot


@pytest.mark.parametrize(
    ("path_name", "start"),
    [
        # Facing away at the first node.
        ("paper_straight_up", (0.0, -4.0, -np.pi / 2)),
        # Placed 1 m past the first node, facing back towards it.
        ("paper_straight_up", (0.0, -3.0, -np.pi / 2)),
        # Beside the start, facing away from the path direction, on the paper's circle.
        ("paper_circle_cw", (0.3, -4.2, 0.0)),
        # Past the start of the S-curve, turned 120 degrees away.
        ("s_curve", (1.0, 0.2, 2.1)),
    ],
)
def test_path_starting_behind_the_robot(path_name: str, start: tuple[float, float, float]) -> None:
    path = tracking_paths()[path_name][0]
    robot = RobotConfig()
    loc = path.localise(start[:2], hint_s=0.0)
    heading_error = abs(wrap_scalar(start[2] - loc.heading))
    run = closed_loop(path, start=start)
    assert run.success, run.outcome
    assert_in_bounds(run.actions, robot)  # v >= 0: it turns, never reverses
    # Time to turn around on the spot at w_max, plus the NNT bound on what is left.
    budget = 1.1 * (path.length - loc.s) + heading_error / robot.w_max
    assert run.steps * DT <= budget, (run.steps * DT, budget)
    assert float(np.max(run.deviations)) < 1.0  # well inside the 1.6 m corridor


@pytest.mark.parametrize(
    "points",
    [
        [[0.0, 0.0], [4.0, 0.0], [0.5, 1.5], [4.5, 3.0]],  # two corners of about 160 degrees
        [[3.19, -0.13], [6.54, -2.36], [2.26, -3.06]],  # one of about 137 degrees
    ],
)
def test_sharp_corner_does_not_stall(points: list[list[float]]) -> None:
    # Near a sharp corner the nearest references pull the heading both ways and standing
    # still is a fixed point of a tracker re-anchored at the robot's arclength.
    path = ReferencePath(points)
    stuck = closed_loop(path, tracker=MPCTracker(MPCConfig(stall_lead=0.0)))
    assert not stuck.success  # the failure the stall guard exists for
    run = closed_loop(path)
    assert run.success, run.outcome
    idle = int(np.sum(np.all(np.abs(run.actions) < 1e-3, axis=1)))
    assert idle == 0


def test_random_paths_are_completed() -> None:
    rng = np.random.default_rng(5)
    failures = []
    for i in range(25):
        pts = np.cumsum(rng.normal(size=(int(rng.integers(2, 6)), 2)) * 3.0, axis=0)
        path = ReferencePath(pts)
        sx, sy, sth = path.start_pose
        start = (sx + 0.3 * rng.normal(), sy + 0.3 * rng.normal(), sth + rng.uniform(-np.pi, np.pi))
        run = closed_loop(path, start=start)
        if not run.success:
            failures.append((i, run.outcome))
    assert not failures


def test_reset_tracker_plans_exactly_like_a_new_one():
    from drmpc.core.geometry import unicycle_arc as arc

    path = ReferencePath([[0.0, 0.0], [4.0, 0.0], [6.0, 2.0], [6.0, 6.0]])

    def rollout(tracker):
        pose, s, out = np.array(path.start_pose), 0.0, []
        for _ in range(40):
            r = tracker.solve(pose, path, s)
            out.append(r.actions.copy())
            x, y, th = arc(*pose, *r.actions[0], 0.25)
            pose = np.array([float(x), float(y), float(th)])
            s = path.localise(pose[:2], hint_s=s).s
        return np.array(out)

    used = MPCTracker(MPCConfig(), RobotConfig())
    rollout(used)
    used.reset()
    assert np.array_equal(rollout(used), rollout(MPCTracker(MPCConfig(), RobotConfig())))
