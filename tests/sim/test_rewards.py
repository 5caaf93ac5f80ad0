import numpy as np
import pytest

from drmpc.core.config import RewardConfig, TerminationConfig
from drmpc.scenario.path import ReferencePath
from drmpc.sim.rewards import (
    REWARD_TERMS,
    StepFacts,
    assess_step,
    compute_rewards,
    first_outcome,
    goal_flags,
    human_changes,
)


def facts(**kw):
    base = dict(
        progress=0.0,
        deviation=0.0,
        heading_error=0.0,
        end_deviation=False,
        corridor_raise=False,
        actuation=False,
        human_raise=False,
        human_speed_change=np.zeros(0),
        human_heading_change=np.zeros(0),
        human_edge_distance=np.zeros(0),
    )
    base.update(kw)
    return StepFacts(**base)


C = RewardConfig()


def test_all_seven_terms_named():
    assert set(REWARD_TERMS) == {
        "path_advancement",
        "deviation",
        "goal",
        "corridor_collision",
        "actuation",
        "human_collision",
        "disturbance",
    }


def test_path_advancement():
    assert compute_rewards(facts(progress=0.2), C)["path_advancement"] == pytest.approx(1.0)


def test_deviation_paper_weights():
    r = compute_rewards(facts(deviation=0.4, heading_error=-0.5), C)["deviation"]
    assert r == pytest.approx(-(0.5 * 0.4 + 0.03 * 0.5))


def test_terminal_terms():
    r = compute_rewards(
        facts(end_deviation=True, corridor_raise=True, actuation=True, human_raise=True), C
    )
    assert r["goal"] == -5.0
    assert r["corridor_collision"] == -10.0
    assert r["actuation"] == -20.0
    assert r["human_collision"] == -15.0
    quiet = compute_rewards(facts(), C)
    assert all(
        quiet[k] == 0.0 for k in ("goal", "corridor_collision", "actuation", "human_collision")
    )


def test_disturbance_paper_sum_over_humans():
    f = facts(
        human_speed_change=np.array([0.1, 0.0]),
        human_heading_change=np.array([0.2, 0.5]),
        human_edge_distance=np.array([0.5, 9.0]),
    )
    expected = -(5.6 * 0.1 + 3.5 * 0.2 + 3.5 * 0.5)
    assert compute_rewards(f, C)["disturbance"] == pytest.approx(expected)


def test_disturbance_reference_proximity_weighting():
    f = facts(
        human_speed_change=np.array([0.1, 1.0]),
        human_heading_change=np.array([0.0, 0.0]),
        human_edge_distance=np.array([0.5, 2.0]),
    )
    # Reference: only humans within 1.5 m count, weighted by 1 - d / 1.5.
    expected = -(1 - 0.5 / 1.5) * 5.6 * 0.1
    assert compute_rewards(f, RewardConfig.reference())["disturbance"] == pytest.approx(expected)


def test_zero_scale_removes_term():
    c = RewardConfig(path_advancement=0.0)
    assert compute_rewards(facts(progress=1.0), c)["path_advancement"] == 0.0


def test_human_changes_against_counterfactual():
    v = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.5]])
    cf = np.array([[1.0, 0.0], [0.0, 0.8], [0.5, 0.0]])
    dv, dth = human_changes(v, cf)
    assert np.allclose(dv, [0.0, 0.8, 0.0])
    # A standing human has no heading: only the speed change counts.
    assert np.allclose(dth, [0.0, 0.0, np.pi / 2])


# ------------------------------------------------------------- step assessment (shared)

LINE = ReferencePath([[0.0, 0.0], [10.0, 0.0]])
TERM = TerminationConfig()  # goal radius 0.3 m, heading 0.5 rad, corridor margin 0.2 m


def _goal(x, y, th):
    pose = np.array([x, y, th])
    return goal_flags(pose, LINE.localise(pose[:2]), LINE, TERM)


def test_goal_flags_success_heading_and_overshoot():
    assert _goal(9.9, 0.0, 0.0) == (True, True, False)  # 0.1 m from the end, aligned
    assert _goal(9.9, 0.0, 0.6) == (True, False, True)  # at the goal, heading off by 0.6
    assert _goal(9.0, 0.0, 0.0) == (False, False, False)  # 1 m short: still running
    assert _goal(10.5, 0.0, 0.0) == (False, False, True)  # past the end, outside the radius


def _assess(pose, nearest=float("inf"), actuation=False):
    pose = np.array(pose)
    empty = np.zeros(0)
    return assess_step(
        pose=pose,
        loc=LINE.localise(pose[:2]),
        path=LINE,
        termination=TERM,
        progress=0.25,
        nearest_centre=nearest,
        raise_centre=0.82,
        corridor_half_width=1.6,
        actuation=actuation,
        human_speed_change=empty,
        human_heading_change=empty,
        human_edge_distance=empty,
    )


def test_assess_step_facts_and_flags():
    facts_, flags = _assess([5.0, 0.3, 0.1])
    assert facts_.progress == 0.25
    assert facts_.deviation == pytest.approx(0.3)
    assert facts_.heading_error == pytest.approx(0.1)
    assert not any(flags.values()) and first_outcome(flags) is None
    # corridor raise at more than 1.6 - 0.2 = 1.4 m from the path
    assert _assess([5.0, 1.41, 0.0])[1]["safety_corridor"]
    assert not _assess([5.0, 1.39, 0.0])[1]["safety_corridor"]
    # human raise strictly below the raise distance
    assert _assess([5.0, 0.0, 0.0], nearest=0.81)[1]["safety_human"]
    assert not _assess([5.0, 0.0, 0.0], nearest=0.82)[1]["safety_human"]


def test_first_outcome_puts_safety_before_the_goal():
    _, flags = _assess([9.9, 0.0, 0.0], nearest=0.5)
    assert flags["success"] and flags["safety_human"]
    assert first_outcome(flags) == "safety_human"
    _, flags = _assess([9.9, 0.0, 0.0], actuation=True)
    assert first_outcome(flags) == "actuation"
    assert first_outcome(_assess([9.9, 0.0, 0.0])[1]) == "success"
