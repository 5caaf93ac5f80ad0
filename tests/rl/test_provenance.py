import json

import torch

from drmpc.cli import main
from drmpc.policy.store import load_checkpoint, save_checkpoint
from drmpc.rl.provenance import (
    NUMERIC_FIELDS,
    _cpuinfo,
    machine_changes,
    machine_info,
    machine_label,
)
from drmpc.rl.trainer import ExperimentConfig, TrainConfig, Trainer
from support.agents import TINY_AGENT


def test_cpuinfo_reads_the_first_processor_only(tmp_path):
    f = tmp_path / "cpuinfo"
    f.write_text(
        "processor\t: 0\nmodel name\t: CPU A\ncpu family\t: 25\ncpu MHz\t\t: 2445.404\n\n"
        "processor\t: 1\nmodel name\t: CPU B\ncpu family\t: 23\n"
    )
    info = _cpuinfo(f)
    assert info["model name"] == "CPU A"
    assert info["cpu family"] == "25"
    assert info["cpu MHz"] == "2445.404"
    assert _cpuinfo(tmp_path / "missing") == {}


def test_machine_info_describes_this_process_and_is_json_ready():
    info = machine_info()
    assert set(NUMERIC_FIELDS) <= set(info)
    assert info["torch"] == torch.__version__
    assert info["torch_cpu_capability"] == str(torch.backends.cpu.get_cpu_capability())
    assert info["torch_threads"] == torch.get_num_threads()
    assert info["cpu"]
    # Only builtin types: a checkpoint holding this must load with torch's safe loader.
    assert all(type(v) in (str, int) for v in info.values())
    assert json.loads(json.dumps(info)) == info


def test_machine_changes_names_only_the_numeric_fields_that_differ():
    now = machine_info()
    assert machine_changes(None, now) == []
    assert machine_changes({}, now) == []
    assert machine_changes(dict(now), now) == []
    # Another host name and clock leave the floating-point results as they were.
    assert machine_changes({**now, "host": "elsewhere", "cpu_mhz": "1.0"}, now) == []
    before = {**now, "cpu": "Other CPU", "torch_threads": 99}
    assert machine_changes(before, now) == [
        f"cpu: Other CPU -> {now['cpu']}",
        f"torch_threads: 99 -> {now['torch_threads']}",
    ]


def _small_run(out):
    train = TrainConfig(
        model="dr-mpc", steps=40, batch_size=8, warmup_steps=10, checkpoint_every=20,
        log_every=10, window=20, tensorboard=False, threads=1,
    )  # fmt: skip
    Trainer(ExperimentConfig(train=train, agent=TINY_AGENT), out, progress=False).run()
    return out / "checkpoint.pt"


def test_a_resume_on_other_software_is_reported_and_one_on_the_same_is_not(tmp_path, capsys):
    ckpt = _small_run(tmp_path / "run")
    state = load_checkpoint(ckpt, kind="training-state")
    assert state["machine"] == machine_info()
    same = Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False)
    assert same.machine_changes == []

    save_checkpoint(ckpt, {**state, "machine": {**state["machine"], "torch": "0.0.1"}})
    other = Trainer(ExperimentConfig(), tmp_path / "run", resume=True, progress=False)
    assert other.machine_changes == [f"torch: 0.0.1 -> {torch.__version__}"]

    assert main(["train", "--resume", str(tmp_path / "run"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "written on another machine or software (torch: 0.0.1 ->" in err
    assert "need not be bit-identical" in err


def test_machine_label_names_what_sets_the_pace():
    info = {"cpu": "AMD EPYC", "logical_cpus": 2, "torch_cpu_capability": "AVX512",
            "torch_threads": 2, "host": "vm", "torch": "2.13.0"}  # fmt: skip
    assert machine_label(info) == "AMD EPYC, 2 logical CPUs, AVX512, 2 torch threads"
    assert machine_label({**info, "torch_threads": 1}).endswith(", 1 torch thread")
    assert machine_label({"cpu": "X"}) == "X"
    assert machine_label(None) == machine_label({}) == "not recorded"
    assert machine_label(machine_info()).startswith(machine_info()["cpu"])
