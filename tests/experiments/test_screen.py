import json

import pytest

from drmpc.cli import main
from drmpc.experiments.screen import parse_variant


def test_variants_are_typed_like_command_line_options():
    v = parse_variant("minq:agent.dsac.actor_q=min; agent.drmpc.cells.v_edges=0,0.5,1")
    assert v.name == "minq"
    assert v.overrides == {
        "agent.dsac.actor_q": "min",
        "agent.drmpc.cells.v_edges": (0.0, 0.5, 1.0),
    }
    assert parse_variant("paper").overrides == {}
    with pytest.raises(ValueError, match="unknown config field agent.nope"):
        parse_variant("x:agent.nope=1")
    with pytest.raises(ValueError, match="not key=value"):
        parse_variant("x:agent.dsac.actor_q")
    with pytest.raises(ValueError, match="name"):
        parse_variant("a b:agent.dsac.actor_q=min")


def test_screen_trains_evaluates_pairs_and_continues(tmp_path, capsys):
    out = tmp_path / "screen"
    argv = [
        "screen", "--variant", "paper", "--variant", "minq:agent.dsac.actor_q=min",
        "--seeds", "0", "--steps", "30", "--episodes", "2", "--compare", "mpc",
        "--workers", "0", "--out", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    md = capsys.readouterr().out
    assert "| paper | 1 |" in md and "| minq | 1 |" in md and "Return - mpc" in md
    ev = json.loads((out / "minq-seed0/screen_eval.json").read_text())
    assert ev["paired"]["mpc"]["episodes"] == 2
    assert (
        json.loads((out / "minq-seed0/config.json").read_text())["agent"]["dsac"]["actor_q"]
        == "min"
    )
    # The same call again trains nothing and evaluates nothing: the files stay as they are.
    stamp = (out / "minq-seed0/screen_eval.json").stat().st_mtime_ns
    assert main(argv) == 0
    assert (out / "minq-seed0/screen_eval.json").stat().st_mtime_ns == stamp
    assert main([*argv[:-2], "--out", str(out), "--variant", "paper"]) == 2  # duplicate name
