"""The stress scenarios shipped with the package (issue 38)."""

import numpy as np
import pytest

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.scenario.spec import (
    STANDING_SCENARIOS,
    STRESS_SCENARIOS,
    ScenarioError,
    load_scenario,
    stress_scenario_file,
)


@pytest.mark.parametrize("name", STRESS_SCENARIOS)
def test_each_stress_scenario_loads_by_name_from_the_package(name):
    spec = load_scenario(name)
    assert spec.name == name and not spec.is_builtin
    file = stress_scenario_file(name)
    assert file.is_file() and file.parent.name == "scenarios" and spec.source == str(file)
    env = PathCrowdEnv(name)
    obs, _ = env.reset(seed=0)
    assert obs["path"].shape[0] == 26 and env.humans.num_slots > 0


def test_the_set_covers_what_the_issue_asks_for():
    specs = {n: load_scenario(n) for n in STRESS_SCENARIOS}
    models = {s.humans.model for s in specs.values()}
    assert models == {"orca", "social_force", "replay"}
    assert {s.humans.replay.stem for s in specs.values() if s.humans.replay} == {
        "eth",
        "hotel",
        "zara1",
    }
    assert min(s.corridor_width for s in specs.values()) < 3.2  # the narrow corridor
    assert max(s.humans.count for s in specs.values()) > 6  # the dense crowd
    counts = [len(specs[n].humans.static) for n in STANDING_SCENARIOS]
    assert counts == [1, 2, 2]
    for n in STANDING_SCENARIOS:
        # Every standing person is on the path: within the passing clearance (0.82 m) of it.
        path = specs[n].paths()[0]
        for p in specs[n].humans.static_array():
            assert path.localise(p).distance < 0.82
    sides = [load_scenario("stress-stand-sides").paths()[0].localise(p).lateral
             for p in specs["stress-stand-sides"].humans.static_array()]  # fmt: skip
    assert sides[0] > 0 > sides[1]  # on either side of the centreline


@pytest.mark.parametrize("name", [n for n in STRESS_SCENARIOS if "cross" in n])
def test_replayed_pedestrians_cross_the_path(name):
    env = PathCrowdEnv(name)
    env.reset(seed=0)
    path = env.path
    along = across = 0.0
    for _ in range(60):
        env.step(np.zeros(2))
        v = env.humans.velocities[env.humans.active]
        t = np.array([np.cos(path.start_pose[2]), np.sin(path.start_pose[2])])
        along += float(np.abs(v @ t).sum())
        across += float(np.abs(v[:, 0] * t[1] - v[:, 1] * t[0]).sum())
    assert across > 2.0 * along


def test_an_unknown_name_lists_the_stress_scenarios_too():
    with pytest.raises(ScenarioError, match="did you mean 'stress-stand-one'") as err:
        load_scenario("stress-stand-on")
    assert "stress-narrow" in str(err.value) and len(str(err.value).splitlines()) == 1
