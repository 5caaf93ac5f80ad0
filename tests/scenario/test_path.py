import numpy as np
import pytest

from drmpc.scenario.path import ReferencePath


def circle(r=4.0, n=200, clockwise=True, start_angle=-np.pi / 2):
    sign = -1.0 if clockwise else 1.0
    a = start_angle + sign * np.linspace(0.0, 2 * np.pi, n + 1)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def test_densified_spacing_and_length():
    p = ReferencePath([[0, 0], [1.0, 0], [1.0, 0.5]])
    assert p.length == pytest.approx(1.5)
    assert np.all(np.diff(p.arclength) <= 0.2 + 1e-12)
    assert np.allclose(p.nodes[0], [0, 0]) and np.allclose(p.nodes[-1], [1.0, 0.5])
    # Original vertices are kept as nodes, so corners are not cut.
    assert np.any(np.all(np.isclose(p.nodes, [1.0, 0.0]), axis=1))


def test_start_pose_heading_along_path():
    p = ReferencePath([[0, -4], [0, 4]])
    assert p.start_pose == pytest.approx((0.0, -4.0, np.pi / 2))


def test_localise_straight():
    p = ReferencePath([[0, 0], [10, 0]])
    loc = p.localise([3.3, 0.5])
    assert loc.s == pytest.approx(3.3)
    assert loc.distance == pytest.approx(0.5)
    assert loc.lateral == pytest.approx(0.5)
    assert loc.heading == pytest.approx(0.0)
    assert loc.node == round(3.3 / 0.2)
    assert p.localise([3.3, -0.5]).lateral == pytest.approx(-0.5)


def test_path_ends():
    p = ReferencePath([[0, 0], [10, 0]])
    before = p.localise([-1.0, 0.2])
    assert before.s == 0.0 and before.beyond_end == 0.0
    after = p.localise([10.7, 0.0])
    assert after.s == pytest.approx(10.0)
    assert after.beyond_end == pytest.approx(0.7)


def test_loop_start_and_end_do_not_jump():
    # A clockwise circle that ends where it starts: at the start the estimate must stay
    # near s = 0 and near the end it must stay near the full length.
    p = ReferencePath(circle())
    s = 0.0
    loc = p.localise(p.nodes[0] + [0.01, 0.0], hint_s=s)
    assert loc.s < 0.5
    # Walk the whole loop with hints: s increases monotonically to the length.
    prev = 0.0
    for node in p.nodes[::3]:
        loc = p.localise(node, hint_s=prev)
        assert loc.s >= prev - 1e-9
        prev = loc.s
    assert prev == pytest.approx(p.length, abs=0.7)
    # Back at the start point with a hint near the end: stays near the end.
    assert p.localise(p.nodes[0], hint_s=p.length - 0.3).s > p.length - 1.0


def test_closed_flag_appends_start():
    p = ReferencePath([[0, 0], [4, 0], [4, 4], [0, 4]], closed=True)
    assert np.allclose(p.nodes[-1], [0, 0])
    assert p.length == pytest.approx(16.0)


def test_hairpin_no_branch_jump():
    # Two parallel legs 0.6 m apart: with a hint the estimate stays on the current leg
    # even when the robot drifts toward the other one.
    p = ReferencePath([[0, 0], [5, 0], [5, 0.6], [0, 0.6]])
    loc = p.localise([2.0, 0.35], hint_s=2.0)
    assert loc.s == pytest.approx(2.0)
    assert loc.distance == pytest.approx(0.35)
    # Without a hint the globally closest branch wins.
    assert p.localise([2.0, 0.35]).s > 5.6


def test_pose_at_and_vectorised():
    p = ReferencePath([[0, 0], [2, 0], [2, 2]])
    assert p.pose_at(3.0) == pytest.approx((2.0, 1.0, np.pi / 2))
    assert p.pose_at(-1.0) == pytest.approx((0.0, 0.0, 0.0))
    poses = p.poses_at(np.array([0.5, 3.0, 10.0]))
    assert np.allclose(poses[0], [0.5, 0, 0]) and np.allclose(poses[1], [2, 1, np.pi / 2])
    assert np.allclose(poses[2, :2], [2, 2])


@pytest.mark.parametrize(
    "points", [[[0, 0]], [[0, 0], [0, 0]], [[0, 0], [np.nan, 1]], [[0, 0, 0], [1, 1, 1]]]
)
def test_bad_paths_rejected(points):
    with pytest.raises(ValueError):
        ReferencePath(points)


@pytest.mark.parametrize("hint", [-5.0, 0.0, 9.99, 10.0, 50.0])
def test_hint_outside_path_still_localises(hint):
    p = ReferencePath([[0, 0], [10, 0]])
    loc = p.localise([9.0, 0.1], hint_s=hint)
    assert 0.0 <= loc.s <= 10.0 and np.isfinite(loc.distance)


def test_localise_matches_brute_force_projection():
    rng = np.random.default_rng(0)
    p = ReferencePath(rng.uniform(-5, 5, size=(8, 2)))
    for xy in rng.uniform(-6, 6, size=(200, 2)):
        loc = p.localise(xy)
        # Brute force: densely sampled points of the path.
        s = np.linspace(0, p.length, 20001)
        pts = p.poses_at(s)[:, :2]
        d = np.hypot(*(pts - xy).T)
        assert loc.distance == pytest.approx(d.min(), abs=1e-3)
