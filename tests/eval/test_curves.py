import json

import numpy as np
import pytest

from drmpc.eval.curves import (
    CVMM_KEYS,
    OUTCOME_KEYS,
    cvmm_check,
    load_run,
    plot_training_curves,
    training_return,
)
from drmpc.experiments.tables import (
    TableRow,
    cvmm_checks,
    format_cvmm,
    format_returns,
    training_returns,
)


def write_run(folder, windows, window=100, log_every=50):
    """A run folder whose log holds ``windows`` as (reward, successes, safety_human raises)."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"train": {"model": "m", "window": window}}))
    zero = {f"outcomes/{o}": 0 for o in OUTCOME_KEYS}
    lines = []
    for i, (reward, ok, hum) in enumerate(windows, start=1):
        # The half-way record overlaps two windows: its numbers must not be counted.
        half = {"outcomes/success": 99, "outcomes/safety_human": 99}
        lines.append({**zero, "step": i * window - log_every, "rollout/reward_sum": 1e6, **half})
        end = {"outcomes/success": ok, "outcomes/safety_human": hum}
        lines.append({**zero, "step": i * window, "rollout/reward_sum": reward, **end})
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    return folder


def test_training_return_sums_the_non_overlapping_windows(tmp_path):
    run = write_run(tmp_path / "a", [(-10.0, 1, 0), (-20.0, 0, 2), (-5.0, 3, 1)])
    out = training_return(run, spans=(100, 200, 250, 1000))
    # 250 is not a multiple of the window, 1000 is not reached
    assert out == {
        "reward_first_100": -10.0,
        "episodes_first_100": 1,
        "failed_first_100": 0,
        "reward_first_200": -30.0,
        "episodes_first_200": 3,
        "failed_first_200": 2,
        "reward_all": -35.0,
        "steps": 300,
        "episodes": 7,
        "failed": 3,
    }


def test_training_return_rejects_a_gap_and_an_empty_log(tmp_path):
    run = write_run(tmp_path / "a", [(-1.0, 1, 0), (-2.0, 1, 0), (-3.0, 1, 0)])
    lines = (run / "metrics.jsonl").read_text().splitlines()
    (run / "metrics.jsonl").write_text("\n".join(lines[:2] + lines[4:]) + "\n")
    with pytest.raises(ValueError, match="window ending at step 200"):
        training_return(run)
    (run / "metrics.jsonl").write_text(lines[0] + "\n")
    with pytest.raises(ValueError, match="no complete 100-step window"):
        training_return(run)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        training_return(tmp_path)


def test_training_return_table_averages_seeds_with_a_t_interval(tmp_path):
    # windows of 5,000 steps: (reward, successes, safety-human raises)
    a = write_run(tmp_path / "m-seed0", [(-100.0, 1, 1), (-50.0, 2, 0)], window=5000)
    b = write_run(tmp_path / "m-seed1", [(-300.0, 2, 0), (-10.0, 1, 1)], window=5000)
    row = TableRow("dr-mpc", "DR-MPC", 2, 3, None, (a, b), 0.0)
    returns = training_returns([row])
    assert returns["dr-mpc"]["mean"]["reward_first_5000"] == -200.0
    seed0 = returns["dr-mpc"]["runs"]["m-seed0"]
    assert seed0["failed_share_first_10000"] == seed0["failed_share"] == 0.25
    assert returns["dr-mpc"]["runs"]["m-seed1"]["failed_share_first_5000"] == 0.0
    # n = 2: t(0.975, 1) * sd / sqrt(2) = 12.706 * |a - b| / 2
    md = format_returns([row], returns)
    assert (
        "| DR-MPC | -200 ± 1,271 | -230 ± 1,016 | -230 ± 1,016 | 25% ± 0% | 25% ± 0% | 2/3 |" in md
    )


def test_reward_total_curve_is_the_running_sum_at_window_ends(tmp_path):
    run = write_run(tmp_path / "a", [(-10.0, 1, 0), (-20.0, 0, 2), (-5.0, 3, 1)])
    _, data = load_run(run)
    np.testing.assert_array_equal(data["step"], [50, 100, 150, 200, 250, 300])
    np.testing.assert_array_equal(
        data["rollout/reward_total"], [np.nan, -10.0, np.nan, -30.0, np.nan, -35.0]
    )
    assert plot_training_curves([run], tmp_path / "fig.png").stat().st_size > 10_000


def test_smoothing_pools_the_last_non_overlapping_windows(tmp_path):
    run = write_run(tmp_path / "a", [(-10.0, 1, 0), (-20.0, 0, 2), (-5.0, 3, 1)])
    _, raw = load_run(run)
    _, two = load_run(run, smooth_steps=200)
    ends = raw["step"] % 100 == 0  # the window-end records; the others are the 99s
    np.testing.assert_array_equal(raw["rate/success"][ends], [1.0, 0.0, 0.75])
    # Pooled counts over ended episodes, not a mean of the windows' rates:
    # (1 + 0) / (1 + 2) at 200 and (0 + 3) / (2 + 4) at 300.
    np.testing.assert_allclose(two["rate/success"][ends], [1.0, 1 / 3, 0.5])
    np.testing.assert_allclose(two["rate/safety_human"][ends], [0.0, 2 / 3, 0.5])
    np.testing.assert_allclose(two["rollout/reward_sum"][ends], [-10.0, -15.0, -12.5])
    # The running sum and the unsmoothed keys are the same either way.
    np.testing.assert_array_equal(two["rollout/reward_total"], raw["rollout/reward_total"])
    _, same = load_run(run, smooth_steps=150)  # under two windows: one window alone
    np.testing.assert_array_equal(same["rate/success"], raw["rate/success"])
    out = plot_training_curves([run], tmp_path / "fig.png", smooth_steps=200)
    assert out.stat().st_size > 10_000


def test_a_run_without_a_readable_log_is_named_not_fatal(tmp_path):
    good = write_run(tmp_path / "m-seed0", [(-100.0, 1, 1)], window=5000)
    bad = write_run(tmp_path / "m-seed1", [(-300.0, 2, 0)], window=5000)
    (bad / "metrics.jsonl").write_text('{"step": 2500, "rollout/reward_sum": 0.0}\n')
    row = TableRow("dr-mpc", "DR-MPC", 2, 2, None, (good, bad), 0.0)
    returns = training_returns([row])
    assert list(returns["dr-mpc"]["runs"]) == ["m-seed0"]
    assert "no complete 5000-step window" in returns["dr-mpc"]["unreadable"]["m-seed1"]
    md = format_returns([row], returns)
    assert "| DR-MPC | -100 | - | -100 | - | 50% | 1/2 |" in md
    assert "Left out, no training return from the log: m-seed1 (" in md


def test_plot_command_writes_the_figure_and_rejects_a_negative_span(tmp_path, capsys):
    from drmpc.cli import main

    run = write_run(tmp_path / "a", [(-10.0, 1, 0), (-20.0, 0, 2)])
    out = tmp_path / "fig.png"
    assert main(["plot", str(run), "--out", str(out), "--smooth", "0", "--reference", "none"]) == 0
    assert out.stat().st_size > 10_000
    # No matplotlib version in the file: the same runs give the same bytes.
    first = out.read_bytes()
    assert b"Software" not in first
    assert main(["plot", str(run), "--out", str(out), "--smooth", "0", "--reference", "none"]) == 0
    assert out.read_bytes() == first
    assert main(["plot", str(run), "--out", str(out), "--smooth", "-5", "--reference", "none"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--smooth must be at least 0, got -5" in err


def add_cvmm(run, counts):
    """Give the window-end records of ``run``'s log CVMM counts: one tuple per window."""
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    ends = [r for r in lines if r["step"] % 100 == 0]
    assert len(ends) == len(counts)
    for r, c in zip(ends, counts, strict=True):
        r.update({f"ood/{k}": v for k, v in zip(CVMM_KEYS, c, strict=True)})
    for r in lines:
        if r["step"] % 100:  # half-way records overlap two windows: must not count
            r.update({f"ood/{k}": 50.0 for k in CVMM_KEYS})
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    return run


def test_cvmm_check_pools_the_first_and_last_windows_into_the_papers_shares(tmp_path):
    run = write_run(tmp_path / "m-seed0", [(-1.0, 1, 0)] * 4)
    assert cvmm_check(run, span=200) is None  # no OOD counts logged
    # (triggers, policy would raise, heuristic raised, both) per 100-step window
    add_cvmm(run, [(10, 4, 2, 2), (10, 1, 0, 0), (8, 1, 2, 0), (2, 0, 0, 0)])
    got = cvmm_check(run, span=200)
    assert got["cvmm_triggers_first"] == 20 and got["cvmm_triggers_last"] == 10
    assert got["trigger_raise_first"] == pytest.approx(5 / 20)
    assert got["trigger_raise_last"] == pytest.approx(1 / 10)
    assert got["heuristic_raise_raise_first"] == 1.0
    assert got["heuristic_raise_raise_last"] == 0.0
    with pytest.raises(ValueError, match="multiple of the 100-step window"):
        cvmm_check(run, span=150)

    # The tables' span is 10,000 steps: two windows of 5,000 here.
    busy = write_run(tmp_path / "t-seed0", [(-1.0, 1, 0)] * 4, window=5000)
    add_cvmm(busy, [(10, 4, 2, 2), (10, 1, 0, 0), (8, 1, 2, 0), (2, 0, 0, 0)])
    quiet = write_run(tmp_path / "t-seed1", [(-1.0, 1, 0)] * 4, window=5000)
    add_cvmm(quiet, [(5, 0, 0, 0)] * 4)
    assert np.isnan(cvmm_check(quiet)["heuristic_raise_raise_first"])
    row = TableRow("dr-mpc-ood", "DR-MPC w/ OOD", 2, 2, None, (busy, quiet), 0.0)
    checks = cvmm_checks([row])
    # The heuristic share has one run (the other never saw a heuristic raise).
    assert checks["dr-mpc-ood"]["mean"]["heuristic_raise_raise_first"] == 1.0
    assert checks["dr-mpc-ood"]["ci95"]["heuristic_raise_raise_first"] is None
    assert checks["dr-mpc-ood"]["mean"]["trigger_raise_first"] == pytest.approx(0.125)
    md = format_cvmm([row], checks)
    assert "| DR-MPC w/ OOD | 12% [0%, 100%] | 5% [0%, 69%] | 100% | 0% | 2 |" in md


def test_reference_curve_matches_the_trainer_records_and_levels(tmp_path):
    from drmpc.eval.reference import reference_curve, reference_levels
    from drmpc.rl.trainer import ExperimentConfig, TrainConfig

    recs = reference_curve("mpc", 60, seed=3, window=20, log_every=20)
    assert [r["step"] for r in recs] == [20, 40, 60]
    last = recs[-1]
    terms = [k for k in last if k.startswith("reward/")]
    assert last["rollout/reward_sum"] == pytest.approx(sum(last[k] for k in terms))
    assert last["rollout/departs_from_mpc"] == 0.0  # mpc executes a_MPC
    # Same seed, same task: the same curve; a run folder's config gives the same level.
    assert reference_curve("mpc", 60, seed=3, window=20, log_every=20) == recs
    cfg = ExperimentConfig(train=TrainConfig(seed=3, window=20))
    (tmp_path / "run").mkdir()
    from drmpc.core.config_io import to_dict

    (tmp_path / "run/config.json").write_text(json.dumps(to_dict(cfg)))
    levels = reference_levels([tmp_path / "run"], ["mpc"], steps=60)
    assert levels["mpc"] == pytest.approx(np.mean([r["rollout/reward_sum"] for r in recs]))
    # Read-only: a level the cache lacks is left out, and the cache is not written.
    cache = tmp_path / "levels.json"
    assert reference_levels([tmp_path / "run"], ["mpc"], 60, cache, run_missing=False) == {}
    assert not cache.exists()
    assert reference_levels([tmp_path / "run"], ["mpc"], 60, cache) == levels
    kept = cache.read_bytes()
    both = reference_levels([tmp_path / "run"], ["mpc", "heuristic"], 60, cache, run_missing=False)
    assert both == levels and cache.read_bytes() == kept
