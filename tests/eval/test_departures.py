"""Where a policy leaves the path tracker: departures from a_MPC by distance to people."""

import numpy as np

from drmpc.env.crowd_env import PathCrowdEnv
from drmpc.eval.policies import make_policy
from drmpc.eval.runner import DISTANCE_BANDS, distance_band, run_episode, summarise


class SlowerThanMPC:
    """a_MPC with 0.1 m/s less speed: departs at every step."""

    def reset(self) -> None:
        pass

    def act(self, obs, env):
        a = np.asarray(obs["mpc_actions"][0], dtype=np.float64).copy()
        a[0] = max(0.0, a[0] - 0.1)
        return a


def test_distance_bands_cover_every_distance_once():
    assert [distance_band(d) for d in (0.0, 0.99, 1.0, 1.99, 2.0, 3.99, 4.0, 50.0)] == [
        "<1 m", "<1 m", "1-2 m", "1-2 m", "2-4 m", "2-4 m", ">=4 m", ">=4 m",
    ]  # fmt: skip


def test_mpc_never_departs_and_a_shifted_policy_always_does():
    env = PathCrowdEnv("paper")
    mpc = run_episode(env, make_policy("mpc", env), seed=3, leg=1)
    shifted = run_episode(env, SlowerThanMPC(), seed=3, leg=1)
    for rec, expected in ((mpc, 0.0), (shifted, 1.0)):
        assert set(rec.departures) == set(DISTANCE_BANDS)
        assert sum(n for _, n in rec.departures.values()) == rec.steps
        shares = summarise([rec])["departs_from_mpc"]
        assert shares["all"] == expected
        for band in DISTANCE_BANDS:
            departed, steps = rec.departures[band]
            assert shares[band] == (departed / steps if steps else None)
