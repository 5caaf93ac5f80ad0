"""Safety-human raises split by whose motion closed the gap (fair scoring with recorded people)."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.policies import make_policy
from drmpc.eval.runner import (
    STOPPED_SPEED,
    EpisodeRecord,
    raise_cause,
    run_episodes,
    summarise,
)


def scene(person_xy, person_velocity, robot_xy=(0.0, 0.0)):
    humans = SimpleNamespace(
        positions=np.array([person_xy, (9.0, 9.0)], dtype=np.float64),
        velocities=np.array([person_velocity, (-1.0, -1.0)], dtype=np.float64),
        active=np.array([True, True]),
    )
    return SimpleNamespace(humans=humans, pose=np.array([*robot_xy, 0.0]))


def test_a_person_walking_into_a_waiting_robot_is_the_persons_doing():
    walking_in = scene((0.7, 0.0), (-1.0, 0.0))
    assert raise_cause(walking_in, 0.0) == "stopped"
    assert raise_cause(walking_in, STOPPED_SPEED) == "stopped"
    # Creeping at the slowest backup speed still counts as waiting; the next one does not.
    assert raise_cause(walking_in, 0.05) == "stopped"
    assert raise_cause(walking_in, 0.15) == "moving"
    # A person standing or walking away: the stopped robot got there by itself.
    assert raise_cause(scene((0.7, 0.0), (0.0, 0.0)), 0.0) == "moving"
    assert raise_cause(scene((0.7, 0.0), (1.0, 0.5)), 0.0) == "moving"
    # The nearest person decides, not the one far away walking at the robot.
    assert raise_cause(scene((0.7, 0.0), (0.0, 1.0)), 0.0) == "moving"


def test_the_split_sums_to_shrr():
    base = EpisodeRecord("s", 0, 0, "success", 10, 2.5, 2.5, 1.0, 0.1, 1.0, 1.0, 0.5, False)
    records = [
        base,
        dataclasses.replace(base, outcome="safety_human", nnt=None, human_raise="stopped"),
        dataclasses.replace(base, outcome="safety_human", nnt=None, human_raise="moving"),
        dataclasses.replace(base, outcome="safety_human", nnt=None, human_raise="moving"),
    ]
    s = summarise(records)
    assert (s["shrr"], s["shrr_stopped"], s["shrr_moving"]) == (0.75, 0.25, 0.5)
    assert summarise([base])["shrr_stopped"] == 0.0


def test_episodes_record_the_cause_of_their_raise_only():
    env = PathCrowdEnv("stress-stand-one")
    records = run_episodes(env, make_policy("mpc", env), episodes=3)
    for r in records:
        assert (r.human_raise is not None) == (r.outcome == "safety_human")
    # MPC drives into the standing person at full speed.
    assert [r.human_raise for r in records] == ["moving"] * 3
    assert summarise(records)["shrr_moving"] == pytest.approx(1.0)
