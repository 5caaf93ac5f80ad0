import numpy as np
import pytest

from drmpc.rl.diagnostics import discounted_returns, horizon_steps


def test_horizon_at_the_paper_discount():
    assert horizon_steps(0.95) == 90  # 0.95 ** 90 = 0.0099
    assert 0.95 ** horizon_steps(0.95) <= 0.01 < 0.95 ** (horizon_steps(0.95) - 1)
    with pytest.raises(ValueError):
        horizon_steps(1.0)


def test_discounted_returns_by_hand():
    r = np.array([1.0, 2.0, 3.0, 4.0])
    d = np.array([0.0, 1.0, 0.0, 0.0])  # step 1 is terminal: nothing after it counts
    b = np.array([0.5, 0.5, 0.5, 0.5])  # bonus at s_{t+1}
    g, complete = discounted_returns(r, d, b, 0.5)
    # G1 = 2 (terminal); G0 = 1 + 0.5 (0.5 + 2); the stretch ends after step 3, whose
    # return keeps the known bonus of s_4: G3 = 4 + 0.5 * 0.5; G2 = 3 + 0.5 (0.5 + 4.25)
    assert g == pytest.approx([2.25, 2.0, 5.375, 4.25])
    assert complete.tolist() == [True, True, False, False]
    plain, _ = discounted_returns(r, d, np.zeros(4), 0.5)
    assert plain == pytest.approx([2.0, 2.0, 5.0, 4.0])
