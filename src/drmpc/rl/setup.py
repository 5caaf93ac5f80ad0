"""What every trainer sets up the same way: the resumed state, threads, machine record, seeds.

The online :class:`~drmpc.rl.trainer.Trainer`, the
:class:`~drmpc.rl.offline.OfflineTrainer` and the actor-learner
:class:`~drmpc.rl.remote.LearnerService` each read a run folder to resume
(:func:`saved_config`, :func:`resume_checkpoint`), then call :func:`start_run` and
:func:`build_agent`, and save and restore their random state with :func:`random_state` and
:func:`restore_random`, so that the same config starts the same networks, generators and
replay sampling in all three (``tests/rl/test_setup.py`` checks it).

Seeds, from ``train.seed``: torch's global generator (the networks' initial weights), the
replay sampling's numpy generator (``seed + SAMPLING_SEED_OFFSET``) and the agent's own
action-sampling and learning generators (:func:`agent_seed`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from drmpc.core.config_io import from_dict
from drmpc.core.files import remove_stale_temporaries
from drmpc.policy.threads import configure_torch_threads
from drmpc.rl.agents import Agent
from drmpc.rl.config import ExperimentConfig, validate
from drmpc.rl.provenance import machine_changes, machine_info
from drmpc.rl.validate import load_resumable

SAMPLING_SEED_OFFSET = 7919
"""Added to ``train.seed`` for the replay sampling generator, so that its stream is not
torch's stream under the same seed."""


@dataclass
class RunSetup:
    """What :func:`start_run` set up for one trainer.

    Attributes:
        cfg: the checked experiment config (the saved one on a resume).
        state: the resumed checkpoint's content; ``None`` for a fresh start.
        machine: this machine's description (:func:`drmpc.rl.provenance.machine_info`),
            recorded in every checkpoint.
        machine_changes: what differs from the machine that wrote the resumed checkpoint
            (:func:`drmpc.rl.provenance.machine_changes`); empty for a fresh start.
        device: the torch device of the networks.
        rng: the replay sampling generator, seeded from ``train.seed``.
    """

    cfg: ExperimentConfig
    state: dict[str, Any] | None
    machine: dict[str, Any]
    machine_changes: list[str]
    device: torch.device
    rng: np.random.Generator


def saved_config(out: Path) -> dict[str, Any]:
    """The ``config.json`` of a run folder to resume, as saved (a JSON object).

    Raises:
        FileNotFoundError: the folder has no ``config.json``.
    """
    path = out / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"cannot resume: {path} does not exist")
    saved: dict[str, Any] = json.loads(path.read_text())
    return saved


def experiment_config(saved: dict[str, Any]) -> ExperimentConfig:
    """The experiment config of a saved ``config.json`` (older files' missing keys default)."""
    return from_dict(ExperimentConfig, saved, saved=True)


def resume_checkpoint(out: Path, kind: str) -> dict[str, Any] | None:
    """The resumable state in ``out/checkpoint.pt``; ``None`` when there is none yet.

    Raises:
        drmpc.core.files.CheckpointError: unreadable, of another ``kind``, or holding
            non-finite networks (:func:`drmpc.rl.validate.load_resumable`).
    """
    path = out / "checkpoint.pt"
    return load_resumable(path, kind=kind) if path.is_file() else None


def start_run(cfg: ExperimentConfig, out: Path, state: dict[str, Any] | None) -> RunSetup:
    """Check ``cfg``, then set torch's threads, describe the machine and seed the generators.

    Also deletes the temporary files that a kill during a checkpoint write left in ``out``
    (nothing else writes there while a run starts).

    Args:
        cfg: the experiment config.
        out: the run folder (need not exist yet).
        state: the checkpoint being resumed (for its machine record), or ``None``.

    Raises:
        ValueError: a setting that cannot run (:func:`drmpc.rl.config.validate`).
    """
    validate(cfg)
    remove_stale_temporaries(out)
    t = cfg.train
    configure_torch_threads(t.threads)
    machine = machine_info()
    changes = machine_changes(state.get("machine"), machine) if state is not None else []
    device = torch.device(t.device)
    torch.manual_seed(t.seed)
    rng = np.random.default_rng(t.seed + SAMPLING_SEED_OFFSET)
    return RunSetup(cfg, state, machine, changes, device, rng)


def agent_seed(seed: int) -> int:
    """The seed of an agent's own generators (action sampling, learning) for ``train.seed``.

    ``seed mod 2**31``, what :func:`drmpc.rl.agents.make_agent` derives from torch's seed.
    Offline training seeded its agent with ``seed`` itself before it shared this setup; the
    two differ only for seeds of 2**31 and over, and a resumed run restores its generators'
    states from its checkpoint whatever its seed.
    """
    return seed % 2**31


def build_agent(setup: RunSetup) -> Agent:
    """The run's agent, right after :func:`start_run` (its weights come from torch's seed)."""
    cfg = setup.cfg
    t = cfg.train
    return Agent(
        t.model, cfg.agent, cfg.env.obs, cfg.env.robot, setup.device, seed=agent_seed(t.seed)
    )


def random_state(rng: np.random.Generator) -> dict[str, Any]:
    """The generators' state for a checkpoint: the replay sampling's and torch's."""
    return {"rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state()}


def restore_random(rng: np.random.Generator, state: dict[str, Any]) -> None:
    """Restore :func:`random_state` from a checkpoint's content.

    Call it last when resuming: building the networks draws from torch's generator.
    """
    rng.bit_generator.state = state["rng"]
    torch.set_rng_state(state["torch_rng"])
