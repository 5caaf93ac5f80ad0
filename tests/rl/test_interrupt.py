"""Ctrl-C on a real ``drmpc train`` process leaves a checkpoint that ``--resume`` continues."""

import os
import signal
import subprocess
import sys
import time

import pytest

from drmpc.core.files import read_metrics
from drmpc.policy.store import load_checkpoint
from drmpc.rl.trainer import ExperimentConfig, Trainer


# SIGTERM takes the same path as SIGINT (one handler); it runs with -m slow.
@pytest.mark.parametrize(
    "sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)]
)
def test_signal_saves_a_checkpoint_and_resume_continues(tmp_path, sig):
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "drmpc.cli", "train", "--model", "dr-mpc", "--steps", "200",
        "--seed", "1", "--quiet", "--out", str(out), "--train.batch_size", "16",
        "--train.warmup_steps", "20", "--train.tensorboard", "false",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
    )
    metrics = out / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while not (metrics.is_file() and metrics.read_text().strip()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no metrics record within 120 s"
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    state = load_checkpoint(out / "checkpoint.pt", kind="training-state")
    step = int(state["step"])
    assert 10 <= step < 200
    assert f"interrupted at step {step:,}" in err and f"drmpc train --resume {out}" in err
    assert "Traceback" not in err
    resumed = Trainer(ExperimentConfig(), out, resume=True, progress=False)
    assert resumed.start_step == step
    resumed.run()
    steps = [m["step"] for m in read_metrics(metrics)]
    assert steps[-1] == 200 and steps == sorted(steps)
    assert (out / "final.pt").is_file()
