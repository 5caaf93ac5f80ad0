"""Configuration ranges: every bounded field refuses what cannot run, in one line naming it."""

from __future__ import annotations

import dataclasses
import math

import pytest

from drmpc.cli import main
from drmpc.control.mpc_config import MPCConfig
from drmpc.core import config as core_config
from drmpc.core.bounds import Bound, ConfigValueError, check_bounds, positive
from drmpc.core.config_io import apply_overrides, from_dict
from drmpc.env.config import EnvConfig
from drmpc.policy import config as policy_config
from drmpc.rl import config as rl_config
from drmpc.rl.config import ExperimentConfig, TrainConfig, validate
from drmpc.safety.ood import OODConfig

BOUNDED = [
    core_config.RobotConfig,
    core_config.OrcaConfig,
    core_config.SocialForceConfig,
    core_config.CrowdConfig,
    core_config.ObservationConfig,
    core_config.PerceptionConfig,
    core_config.RewardConfig,
    core_config.TerminationConfig,
    MPCConfig,
    EnvConfig,
    policy_config.ActionCellsConfig,
    policy_config.NetworkConfig,
    policy_config.DRMPCConfig,
    policy_config.NaiveDRLConfig,
    policy_config.ResidualDRLConfig,
    OODConfig,
    TrainConfig,
]


def _outside(bound: Bound) -> list[object]:
    """Values that ``bound`` must refuse."""
    bad: list[object] = [math.nan, -math.inf, "1", True]
    if not bound.allow_inf:
        bad.append(math.inf)
    if not bound.optional:
        bad.append(None)
    if math.isfinite(bound.lo):
        bad.append(bound.lo if bound.lo_open else bound.lo - 1)
    if math.isfinite(bound.hi):
        bad.append(bound.hi * 10 + 1)
    if bound.integer:
        bad.append(max(bound.lo, 0) + 1.5)
    return bad


@pytest.mark.parametrize("cls", BOUNDED, ids=lambda c: c.__name__)
def test_every_bounded_field_refuses_values_outside_its_range(cls):
    default = cls()
    check_bounds(default)  # the defaults lie inside their own ranges
    assert cls.BOUNDS and set(cls.BOUNDS) <= {f.name for f in dataclasses.fields(cls)}
    for name, bound in cls.BOUNDS.items():
        for value in _outside(bound):
            if bound.max_items:
                value = (value,)
            with pytest.raises(ConfigValueError) as err:
                dataclasses.replace(default, **{name: value})
            message = str(err.value)
            assert message.startswith(f"{cls.__name__}.{name} must ") and "\n" not in message


def test_ranges_read_as_words():
    assert positive(10.0).describe() == "in (0, 10]"
    assert positive(1000, integer=True).describe() == "an integer in [1, 1000]"
    assert positive(allow_inf=True).describe() == "> 0 or inf"
    assert positive(5.0, optional=True).describe() == "in (0, 5] or null"
    assert Bound(0.0, 1.0, hi_open=True).describe() == "in [0, 1)"
    assert positive(allow_inf=True).admits(math.inf) and not positive().admits(math.inf)


def test_errors_name_the_field_by_its_place_in_the_whole_config():
    with pytest.raises(ValueError, match=r"^env\.robot\.dt must be in \(0, 10\], got 0\.0$"):
        from_dict(EnvConfig, {"robot": {"dt": 0}}, where="env")
    with pytest.raises(ValueError, match=r"^env\.crowd\.orca\.max_neighbors must be an integer"):
        apply_overrides(ExperimentConfig(), {"env.crowd.orca.max_neighbors": 0})
    # A relation between fields names the field of the class that holds both.
    with pytest.raises(ValueError, match=r"^env\.robot\.v_min must be below v_max = 1\.0"):
        apply_overrides(ExperimentConfig(), {"env.robot.v_min": 2.0})
    with pytest.raises(ValueError, match=r"^env\.obs\.mpc_actions must be at most mpc\.horizon"):
        apply_overrides(ExperimentConfig(), {"env.obs.mpc_actions": 5})


def test_a_buffer_larger_than_the_machine_is_refused_before_it_is_allocated(monkeypatch):
    monkeypatch.setattr(rl_config, "physical_memory", lambda: 2**30)
    validate(ExperimentConfig())  # the paper's 37,500 transitions need about 70 MB
    big = apply_overrides(ExperimentConfig(), {"train.buffer_capacity": 2_000_000})
    with pytest.raises(ValueError, match=r"train\.buffer_capacity = 2,000,000 .* GiB, more than"):
        validate(big)


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (["--env.robot.dt", "0"], "env.robot.dt must be in (0, 10], got 0.0"),
        (["--env.robot.max_linear_accel", "0"], "env.robot.max_linear_accel must be in (0"),
        (["--agent.network.gru_hidden", "0"], "agent.network.gru_hidden must be an integer"),
        (["--env.mpc.horizon", "1000000"], "env.mpc.horizon must be an integer in [1, 200]"),
        (["--train.threads", "1000000"], "train.threads must be an integer in [0, 256]"),
        (["--env.mpc.osqp_eps_abs", "-1"], "env.mpc.osqp_eps_abs must be in [0, 1]"),
        (["--agent.drmpc.beta_clamp", "-1"], "agent.drmpc.beta_clamp must be in (0, 1] or null"),
        (["--env.crowd.count", "-3"], "env.crowd.count must be an integer in [0, 1000]"),
        (["--env.robot.radius", "inf"], "env.robot.radius must be in (0, 10], got inf"),
        (["--seed", "-1"], "--seed must be an integer in [0, 4,294,967,295], got -1"),
        (["--out", ""], "--out must name a folder, got ''"),
    ],
)
def test_bad_training_options_are_one_line_and_exit_2(argv, expect, capsys, tmp_path):
    out = [] if "--out" in argv else ["--out", str(tmp_path / "run")]
    assert main(["train", "--steps", "3", "--quiet", *out, *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"drmpc: error: {expect}" or (err.startswith("drmpc: error: ") and expect in err)
    assert "\n" not in err
    assert not (tmp_path / "run").exists()


def test_evaluation_episode_and_seed_ranges(capsys):
    assert main(["evaluate", "--policy", "mpc", "--episodes", str(10**19)]) == 2
    assert "--episodes must be in [1, 1,000,000]" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "mpc", "--seed", "-1"]) == 2
    assert "--seed must be in [0, " in capsys.readouterr().err


def test_huge_integers_are_compared_exactly():
    big = 10**400
    assert not positive(1000, integer=True).admits(big)
    assert not positive(1e6).admits(big) and positive(allow_inf=True).admits(big)
    with pytest.raises(ConfigValueError, match=r"train\.steps must be an integer in"):
        apply_overrides(ExperimentConfig(), {"train.steps": big})
