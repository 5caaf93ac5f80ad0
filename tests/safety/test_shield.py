import subprocess
import sys

import numpy as np
import pytest

from drmpc.core.config import RobotConfig, TerminationConfig
from drmpc.safety.cvmm import cvmm_check
from drmpc.safety.heuristic import REFERENCE_BACKUP_ACTIONS, HeuristicPolicy
from drmpc.safety.ood import KNNOODDetector, OODConfig
from drmpc.safety.shield import SafetyShield, make_heuristic, threshold_progress
from support.obs import make_obs, walker

D = 64
HEAD_ON = [walker((3.0, 0.0), (-1.0, 0.0))]


def _detector() -> tuple[KNNOODDetector, np.ndarray, np.ndarray]:
    """A detector fitted on a tight cluster; one embedding inside it and one far away."""
    rng = np.random.default_rng(0)
    centre = np.zeros(D, np.float32)
    centre[0] = 1.0
    s = (centre + 0.01 * rng.normal(size=(300, D))).astype(np.float32)
    det = KNNOODDetector(OODConfig(k=5))
    step = rng.normal(size=(300, D))
    step *= 0.3 / np.linalg.norm(step, axis=1, keepdims=True)  # (s, s') pairs 0.3 apart
    det.fit(s, (s + step).astype(np.float32))
    far = np.zeros(D, np.float32)
    far[5] = 1.0
    return det, s[0], far


def test_without_a_detector_every_proposal_executes():
    out = SafetyShield(None, None).step(make_obs(humans=HEAD_ON), np.array([1.0, 0.0]), None, 0.5)
    assert out.action.tolist() == [1.0, 0.0]
    assert out.in_distribution is None and not out.overridden


def test_in_distribution_proposals_execute_even_when_unsafe():
    det, near, _ = _detector()
    obs = make_obs(humans=HEAD_ON)
    unsafe = np.array([1.0, 0.0])
    assert not cvmm_check(obs, [unsafe])[0]
    out = SafetyShield(det, HeuristicPolicy()).step(obs, unsafe, near, 1.0)
    assert out.in_distribution is True and not out.overridden
    assert out.action.tolist() == unsafe.tolist()


def test_out_of_distribution_unsafe_proposal_is_replaced_by_a_safe_backup():
    det, _, far = _detector()
    obs = make_obs(humans=HEAD_ON)
    out = SafetyShield(det, HeuristicPolicy()).step(obs, np.array([1.0, 0.0]), far, 1.0)
    assert out.in_distribution is False and out.overridden
    assert tuple(out.action.tolist()) in REFERENCE_BACKUP_ACTIONS
    assert cvmm_check(obs, [out.action])[0]


def test_out_of_distribution_safe_proposal_executes():
    det, _, far = _detector()
    out = SafetyShield(det, HeuristicPolicy()).step(make_obs(), np.array([0.3, 0.1]), far, 1.0)
    assert out.in_distribution is False and not out.overridden
    assert out.action.tolist() == [0.3, 0.1]


def test_the_heuristic_stays_close_to_the_given_mpc_action():
    det, _, far = _detector()
    obs = make_obs(humans=HEAD_ON)
    shield = SafetyShield(det, HeuristicPolicy())
    left = shield.step(obs, np.array([1.0, 0.0]), far, 1.0, a_mpc=np.array([0.6, 0.8]))
    right = shield.step(obs, np.array([1.0, 0.0]), far, 1.0, a_mpc=np.array([0.6, -0.8]))
    assert left.action[1] > 0 > right.action[1]


def test_a_detector_needs_a_heuristic_and_an_embedding():
    det, _, _ = _detector()
    with pytest.raises(ValueError, match="needs a heuristic"):
        SafetyShield(det, None)
    with pytest.raises(ValueError, match="embedding"):
        SafetyShield(det, HeuristicPolicy()).step(make_obs(), np.zeros(2), None, 1.0)


def test_threshold_progress_runs_over_the_training_and_is_one_when_deployed():
    assert threshold_progress(0, 101) == 0.0
    assert threshold_progress(50, 101) == 0.5
    assert threshold_progress(100, 101) == 1.0
    assert threshold_progress(0, 1) == 0.0
    assert threshold_progress(7, None) == 1.0


def test_make_heuristic_takes_its_margins_from_the_settings():
    robot = RobotConfig(radius=0.4)
    h = make_heuristic(robot, 0.25, TerminationConfig(), corridor_width=2.0)
    assert h.config.robot_radius == 0.4 and h.config.human_radius == 0.25
    assert h.config.corridor_half_width == 1.0 and h.config.dt == robot.dt


def test_module_does_not_import_torch():
    code = "import sys, drmpc.safety.shield; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
