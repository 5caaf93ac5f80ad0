"""Learner settings outside their range are refused in one line naming field and range."""

import dataclasses

import pytest

from drmpc.cli import main
from drmpc.rl.dsac import DSACConfig, SACConfig


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("discount", 1.0, "agent.dsac.discount must be in (0, 1), got 1.0"),
        ("discount", 0.0, "agent.dsac.discount must be in (0, 1), got 0.0"),
        ("tau", 0.0, "agent.dsac.tau must be in (0, 1], got 0.0"),
        ("actor_lr", -1e-4, "agent.dsac.actor_lr must be >= 0, got -0.0001"),
        ("weight_decay", -1.0, "agent.dsac.weight_decay must be >= 0, got -1.0"),
        ("init_temperature", 0.0, "agent.dsac.init_temperature must be > 0, got 0.0"),
        ("q_clip", 0.0, "agent.dsac.q_clip must be > 0 (or null), got 0.0"),
        ("beta_decay_factor", 1.5, "beta_decay_factor in (0, 1], got 0 and 1.5"),
    ],
)
def test_dsac_settings_out_of_range_are_refused(field, value, message):
    with pytest.raises(ValueError) as err:
        dataclasses.replace(DSACConfig(), **{field: value})
    assert message in str(err.value)


def test_a_zero_learning_rate_freezes_and_is_allowed():
    assert DSACConfig(beta_lr=0.0).beta_lr == 0.0
    assert SACConfig(temperature_lr=0.0).temperature_lr == 0.0


def test_sac_settings_are_checked_too():
    with pytest.raises(ValueError, match=r"agent.sac.tau must be in \(0, 1\], got 2.0"):
        SACConfig(tau=2.0)


def test_the_command_line_reports_a_bad_learner_setting_in_one_line(tmp_path, capsys):
    argv = ["train", "--agent.dsac.discount", "1.5", "--steps", "5", "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == "drmpc: error: agent.dsac.discount must be in (0, 1), got 1.5"
    assert not (tmp_path / "r").exists()
