"""The raise-incentive check: discounted return-to-go against terminal penalties."""

import numpy as np

from drmpc.eval.termination import raise_incentive, return_to_go


def test_return_to_go_matches_hand_computation():
    g = return_to_go([1.0, -2.0, 4.0], 0.5)
    # G_2 = 4; G_1 = -2 + 0.5 * 4 = 0; G_0 = 1 + 0.5 * 0 = 1
    np.testing.assert_allclose(g, [1.0, 0.0, 4.0])


def test_return_to_go_of_an_empty_episode_is_empty():
    assert return_to_go([], 0.95).shape == (0,)


def test_raise_incentive_counts_steps_below_each_penalty():
    # A crowd costs -6 per step for three steps, then the path pays +1 per step.
    rewards = [-6.0, -6.0, -6.0, 1.0, 1.0]
    g = return_to_go(rewards, 0.9)
    counts = raise_incentive(rewards, {"safety_human": -15.0, "safety_corridor": -10.0}, 0.9)
    assert counts == {
        "safety_human": int(np.sum(g < -15.0)),
        "safety_corridor": int(np.sum(g < -10.0)),
    }
    # G_4 = 1, G_3 = 1.9, G_2 = -4.29, G_1 = -9.861, G_0 = -14.8749: only the first step
    # is worth ending with a corridor raise, none with a human raise.
    np.testing.assert_allclose(g, [-14.8749, -9.861, -4.29, 1.9, 1.0])
    assert counts == {"safety_human": 0, "safety_corridor": 1}


def test_no_incentive_when_every_reward_is_positive():
    assert raise_incentive([0.5] * 50, {"safety_human": -15.0}, 0.95) == {"safety_human": 0}
