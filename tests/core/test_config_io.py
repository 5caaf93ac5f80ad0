"""Configs as data: saved configs read back as the runs that wrote them ran."""

import pytest

from drmpc.core.config_io import from_dict, to_dict
from drmpc.env.config import EnvConfig
from drmpc.rl.trainer import ExperimentConfig
from drmpc.safety.detour import HeuristicOptions


def test_round_trip_is_exact():
    cfg = ExperimentConfig()
    assert from_dict(ExperimentConfig, to_dict(cfg)) == cfg
    assert from_dict(ExperimentConfig, to_dict(cfg), saved=True) == cfg


def test_a_field_missing_from_a_saved_config_takes_its_legacy_value():
    old = to_dict(EnvConfig())
    del old["heuristic"]["rule"]  # written before the rule was an option
    assert from_dict(EnvConfig, old, saved=True).heuristic.rule == HeuristicOptions.LEGACY["rule"]
    # A config a person writes leaves fields out to get the defaults.
    assert from_dict(EnvConfig, old).heuristic.rule == HeuristicOptions().rule
    assert HeuristicOptions.LEGACY["rule"] != HeuristicOptions().rule


def test_a_section_missing_from_a_saved_config_takes_its_legacy_values():
    old = to_dict(ExperimentConfig())
    del old["env"]["heuristic"]  # written before the section existed
    cfg = from_dict(ExperimentConfig, old, saved=True)
    assert cfg.env.heuristic.rule == "nearest"
    assert cfg.env.heuristic.detour == HeuristicOptions().detour


def test_a_saved_value_wins_over_the_legacy_one():
    saved = to_dict(EnvConfig())
    assert saved["heuristic"]["rule"] == "commit"
    assert from_dict(EnvConfig, saved, saved=True).heuristic.rule == "commit"


def test_unknown_fields_are_refused_in_saved_configs_too():
    bad = {**to_dict(EnvConfig()), "nonsense": 1}
    with pytest.raises(ValueError, match="unknown config field nonsense"):
        from_dict(EnvConfig, bad, saved=True)
