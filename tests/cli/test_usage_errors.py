"""Usage errors (a mistyped value, an unknown subcommand) are one line and exit 2."""

from __future__ import annotations

import pytest

from drmpc.cli import main


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (["train", "--steps", "abc"], "drmpc train: error: argument --steps: invalid int value"),
        (["evaluate", "--policy", "mpc", "--episodes", "x"], "argument --episodes: invalid int"),
        (["bogus"], "drmpc: error: argument command: invalid choice: 'bogus'"),
        (["simulate", "--env.robot.dt", "fast"], "argument --env.robot.dt"),
    ],
)
def test_usage_errors_are_one_line(argv, expect, capsys):
    with pytest.raises(SystemExit) as code:
        main(argv)
    assert code.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("drmpc") and expect in err
    assert err.endswith("--help)")


def test_env_options_are_named_as_typed(capsys):
    assert main(["simulate", "--episodes", "1", "--env.crowd.max_speed", "inf"]) == 2
    assert capsys.readouterr().err.strip() == (
        "drmpc: error: env.crowd.max_speed must be in (0, 20], got inf"
    )
