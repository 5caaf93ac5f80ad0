"""Policy checkpoints written by ``drmpc train``: one loader for simulation and the robot.

A policy checkpoint holds the model kind, the full experiment config and the actor's weights
(``dr-mpc-ood`` also its OOD index, so that the deployed policy runs the same safety
pipeline). Loading uses ``torch.load(weights_only=True)`` through
:func:`drmpc.policy.store.load_checkpoint`: nothing in the file can execute code.

:func:`load_policy_checkpoint` reads a checkpoint without a simulator (it is what the
real-robot controller uses, so this module never imports the simulator or the trainer);
:func:`load_policy` wraps it for ``simulate``/``evaluate``, checking that the network's
inputs fit an environment. :func:`apply_policy_weights` swaps new weights into a loaded
network (the actor-learner mode's weight updates), validating them first.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

from drmpc.control.mpc_config import MPCConfig
from drmpc.core.config import CrowdConfig, ObservationConfig, RobotConfig, TerminationConfig
from drmpc.core.files import CheckpointError
from drmpc.core.names import MODELS
from drmpc.policy.acting import ActorConfig, PolicyActor
from drmpc.policy.store import load_checkpoint
from drmpc.safety.ood import KNNOODDetector, OODConfig
from drmpc.safety.shield import SafetyShield, make_heuristic, threshold_progress

if TYPE_CHECKING:
    from drmpc.env.crowd_env import PathCrowdEnv
    from drmpc.obs.builder import Observation


STRUCTURAL_FIELDS = {
    "obs": ("history", "nodes_behind", "nodes_ahead", "max_humans", "mpc_actions"),
    "robot": ("v_min", "v_max", "w_max"),
}
"""Settings the network's inputs and outputs depend on; they must match the environment.
Everything else (delays, acceleration limits, sensor range, detection noise) may differ, so
a policy can be evaluated under conditions it was not trained in (the paper's sim-to-real
comparison of "Sim Model Raw" and "Sim Model Adjusted")."""


class LearnedPolicy:
    """A trained actor acting deterministically (the paper's evaluation mode).

    With a ``dr-mpc-ood`` checkpoint the OOD + CVMM pipeline runs as in training, with the
    threshold at its end-of-training scale.

    Args:
        agent: the agent holding the loaded actor.
        kind: model kind.
        shield: the safety step (OOD detector and heuristic for ``dr-mpc-ood``; passes
            every action through otherwise).
        name: display name (the checkpoint path).
        sample: act as in training instead (cell drawn from p, alpha and the candidates
            sampled, exploration noise at the checkpoint's step), for comparing the
            deterministic mode with what was trained; episode ``i`` after construction draws
            from a generator seeded with ``i``.
        step: the checkpoint's data step (sets the exploration noise when sampling).
    """

    def __init__(
        self,
        agent: PolicyActor,
        kind: str,
        shield: SafetyShield,
        name: str,
        sample: bool = False,
        step: int = 0,
    ):
        self.agent = agent
        self.kind = kind
        self.shield = shield
        self.name = name
        self.sample = sample
        self.step = step
        self._episodes = 0
        self.last_decision: dict[str, Any] = {}

    def reset(self) -> None:
        """Forget the heuristic's committed side; when sampling, reseed the actor's noise.

        The actor is memoryless.
        """
        self.shield.reset()
        if self.sample:
            self.agent.act_generator.manual_seed(self._episodes)
            self._episodes += 1

    def act(self, obs: Observation, env: PathCrowdEnv | None = None) -> np.ndarray:
        """The deterministic action (through the safety pipeline for ``dr-mpc-ood``)."""
        d = self.agent.act(obs, explore=self.sample, step=self.step)
        info: dict[str, Any] = {"cell": d.cell, **d.metrics}
        # The threshold at its end-of-training scale: the policy is deployed, not trained.
        out = self.shield.step(obs, d.action, d.embedding, threshold_progress(0, None))
        if out.in_distribution is not None:
            info.update(in_distribution=out.in_distribution, overridden=out.overridden)
        self.last_decision = info
        return out.action


@dataclass
class CheckpointPolicy:
    """A policy checkpoint loaded without a simulator.

    Attributes:
        path: the file.
        kind: model kind (``dr-mpc``, ``dr-mpc-ood``, ``drl``, ``residual-drl``).
        step: the data step it was written at.
        agent: the agent holding the loaded actor (in eval mode).
        detector: the OOD detector of a ``dr-mpc-ood`` checkpoint, else ``None``.
        obs: the observation config it was trained with.
        robot: the robot config it was trained with.
        mpc: the MPC config of its training environment.
        termination: the termination config of its training environment.
        human_radius: the crowd radius of its training environment.
        node_spacing: the path node spacing of its training environment.
    """

    path: str
    kind: str
    step: int
    agent: PolicyActor
    detector: KNNOODDetector | None
    obs: ObservationConfig
    robot: RobotConfig
    mpc: MPCConfig
    termination: TerminationConfig
    human_radius: float
    node_spacing: float


def load_policy_checkpoint(
    path: str | os.PathLike[str],
    device: str = "cpu",
    check: Callable[[ObservationConfig, RobotConfig], None] | None = None,
) -> CheckpointPolicy:
    """Load a policy checkpoint written by ``drmpc train`` (no simulator needed).

    The agent is built from the checkpoint's own saved config; only the parts the policy
    needs are read (observation layout, robot, MPC, termination, crowd radius, node spacing,
    agent and OOD settings), so the simulator is never imported.

    Args:
        path: the checkpoint file.
        device: torch device for the actor.
        check: called with the trained observation and robot configs before the network is
            built; raises :class:`CheckpointError` to reject them (``load_policy`` checks
            them against an environment).

    Returns:
        The loaded :class:`CheckpointPolicy`.

    Raises:
        CheckpointError: missing, corrupt, not a policy checkpoint, an unknown model, an
            unusable config, weights that do not fit the network or hold NaN or infinity,
            or a ``dr-mpc-ood`` policy without a valid (non-empty, finite) OOD index.
    """
    data = load_checkpoint(os.fspath(path), kind="policy")
    kind = str(data.get("model"))
    if kind not in MODELS:
        raise CheckpointError(f"checkpoint {path} holds an unknown model {kind!r}")
    cfg = data.get("config")
    if not isinstance(cfg, dict):
        raise CheckpointError(f"checkpoint {path} has no config")
    try:
        saved = _saved_parts(cfg)
    except (ValueError, TypeError, AttributeError) as exc:
        raise CheckpointError(f"checkpoint {path} has an unusable config: {exc}") from exc
    obs, robot, actor_cfg = saved.obs, saved.robot, saved.actor
    if check is not None:
        check(obs, robot)
    if kind == "dr-mpc-ood" and not data.get("ood"):
        raise CheckpointError(
            f"checkpoint {path} is a dr-mpc-ood policy without an OOD index (its 'ood' entry "
            "is missing or empty); the safety pipeline cannot run without one"
        )
    agent = PolicyActor(kind, actor_cfg, obs, robot, torch.device(device), seed=0)
    detector = (
        KNNOODDetector(saved.ood, actor_cfg.network.fused_dim) if kind == "dr-mpc-ood" else None
    )
    apply_policy_weights(
        agent, detector, data.get("actor"), data.get("ood", {}), f"checkpoint {path}"
    )
    agent.actor.eval()
    return CheckpointPolicy(
        path=str(path),
        kind=kind,
        step=int(data.get("step", -1)),
        agent=agent,
        detector=detector,
        obs=obs,
        robot=robot,
        mpc=saved.mpc,
        termination=saved.termination,
        human_radius=float(saved.crowd.radius),
        node_spacing=saved.node_spacing,
    )


class _SavedParts(NamedTuple):
    """The parts of a saved experiment config that a policy needs."""

    obs: ObservationConfig
    robot: RobotConfig
    mpc: MPCConfig
    termination: TerminationConfig
    crowd: CrowdConfig
    actor: ActorConfig
    ood: OODConfig
    node_spacing: float


def _saved_parts(cfg: dict[str, Any]) -> _SavedParts:
    """Read the policy's parts of a checkpoint's config, as the run saved it.

    Raises:
        ValueError: a section that is not a mapping, or a field of the wrong type or range.
    """
    from drmpc.core.config_io import from_dict

    env = cfg.get("env", {})
    if not isinstance(env, dict):
        raise ValueError("config field env must be a mapping")
    obs = from_dict(ObservationConfig, env.get("obs", {}), "env.obs", saved=True)
    robot = from_dict(RobotConfig, env.get("robot", {}), "env.robot", saved=True)
    mpc = from_dict(MPCConfig, env.get("mpc", {}), "env.mpc", saved=True)
    term = from_dict(TerminationConfig, env.get("termination", {}), "env.termination", saved=True)
    crowd = from_dict(CrowdConfig, env.get("crowd", {}), "env.crowd", saved=True)
    section = cfg.get("agent", {})
    if not isinstance(section, dict):
        raise ValueError("config field agent must be a mapping")
    actor = {k: v for k, v in section.items() if k in ActorConfig.field_names()}
    actor_cfg = from_dict(ActorConfig, actor, "agent", saved=True)
    ood_cfg = from_dict(OODConfig, cfg.get("ood", {}), "ood", saved=True)
    spacing = env.get("node_spacing", 0.2)
    if isinstance(spacing, bool) or not isinstance(spacing, int | float) or not 0 < spacing <= 10:
        raise ValueError(f"config field env.node_spacing must be in (0, 10], got {spacing!r:.40}")
    return _SavedParts(obs, robot, mpc, term, crowd, actor_cfg, ood_cfg, float(spacing))


def apply_policy_weights(
    agent: PolicyActor,
    detector: KNNOODDetector | None,
    actor: Any,
    ood: Any,
    source: str,
) -> None:
    """Swap an actor state dict (and an OOD index) into a loaded policy, all or nothing.

    Everything is checked before anything changes, so a rejected update leaves the running
    policy as it was (``Module.load_state_dict`` alone would copy the tensors that fit and
    then raise).

    Args:
        agent: the agent whose actor receives the weights.
        detector: the policy's OOD detector, ``None`` for models without one.
        actor: the actor's state dict (parameter name to tensor).
        ood: the detector's :meth:`~drmpc.safety.ood.KNNOODDetector.state_dict` (``{}``: not
            fitted); ``None`` keeps the detector's index. Ignored without a detector.
        source: what the weights came from, for error messages (``"checkpoint x.pt"``).

    Raises:
        CheckpointError: weights that do not fit the network or hold NaN or infinity (names
            the tensors), or an unusable OOD state (empty vectors, NaN or infinity).
    """
    kind = agent.kind
    if not isinstance(actor, Mapping):
        raise CheckpointError(f"{source} does not match the {kind} network: no actor weights")
    own = agent.actor.state_dict()
    missing = sorted(set(own) - set(actor))
    unexpected = sorted(set(actor) - set(own))
    problems = []
    if missing:
        problems.append("missing " + ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else ""))
    if unexpected:
        problems.append(
            "unexpected " + ", ".join(unexpected[:3]) + (" ..." if len(unexpected) > 3 else "")
        )
    for name in sorted(set(own) & set(actor)):
        value = actor[name]
        if not isinstance(value, torch.Tensor):
            problems.append(f"{name} is a {type(value).__name__}, not a tensor")
        elif tuple(value.shape) != tuple(own[name].shape):
            problems.append(
                f"{name} has shape {tuple(value.shape)}, the network's is {tuple(own[name].shape)}"
            )
        elif not value.is_floating_point() and own[name].is_floating_point():
            problems.append(f"{name} has dtype {value.dtype}, the network's is {own[name].dtype}")
        elif value.is_floating_point() and not bool(torch.isfinite(value).all()):
            problems.append(f"{name} holds NaN or infinity")
    if problems:
        raise CheckpointError(
            f"{source} does not match the {kind} network: {'; '.join(problems[:4])}"
        )
    if detector is not None and ood is not None:
        _check_ood_state(ood, detector.dim, source)
    agent.actor.load_state_dict(dict(actor))
    if detector is not None and ood is not None:
        detector.load_state_dict(dict(ood))


def _check_ood_state(ood: Any, dim: int, source: str) -> None:
    if not isinstance(ood, Mapping):
        raise CheckpointError(f"{source} has an unusable OOD state: not a mapping")
    if not ood:
        return
    vectors, pair = ood.get("vectors"), ood.get("pair_distance")
    if not (
        isinstance(vectors, np.ndarray)
        and vectors.ndim == 2
        and vectors.shape[0] >= 1
        and vectors.shape[1] == dim
    ):
        shape = getattr(vectors, "shape", type(vectors).__name__)
        raise CheckpointError(
            f"{source} has an unusable OOD state: vectors must be an (n >= 1, {dim}) array, "
            f"got {shape}"
        )
    if vectors.dtype.kind not in "fiu" or not bool(np.isfinite(vectors).all()):
        raise CheckpointError(f"{source} has an unusable OOD state: vectors hold NaN or infinity")
    if isinstance(pair, bool) or not isinstance(pair, (int, float)) or not 0 <= pair < math.inf:
        raise CheckpointError(
            f"{source} has an unusable OOD state: pair_distance must be a finite number >= 0"
        )


def load_policy(
    path: str | Path,
    env: PathCrowdEnv,
    device: str = "cpu",
    sample: bool = False,
    tanh_beta: float | None = None,
) -> LearnedPolicy:
    """Load a policy checkpoint for ``env`` (``sample``: see :class:`LearnedPolicy`).

    Args:
        path: the checkpoint.
        env: the environment it will act in.
        device: torch device.
        sample: act as in training.
        tanh_beta: replace the learned tanh(beta) of a DR-MPC actor by this value in (-1, 1)
            (a diagnostic: how the same networks do with a wider or narrower dead zone, in
            which alpha = clip(alpha_raw + tanh(beta), 0, 1) is 0).

    Raises:
        CheckpointError: corrupt file, not a policy checkpoint, or trained with an
            observation or robot configuration that differs from ``env``'s.
        ValueError: ``tanh_beta`` outside (-1, 1) or for a checkpoint that is not DR-MPC.
    """

    def check(obs: ObservationConfig, robot: RobotConfig) -> None:
        for part, trained in (("obs", obs), ("robot", robot)):
            here = getattr(env.config, part)
            diff = [f for f in STRUCTURAL_FIELDS[part] if getattr(trained, f) != getattr(here, f)]
            if diff:
                raise CheckpointError(
                    f"checkpoint {path} was trained with a different {part} config "
                    f"(fields {', '.join(diff)}); evaluate it with the same settings"
                )

    ckpt = load_policy_checkpoint(path, device, check)
    if tanh_beta is not None:
        if not ckpt.agent.is_drmpc:
            raise ValueError(f"tanh_beta applies to DR-MPC checkpoints; {path} is {ckpt.kind}")
        if not -1.0 < tanh_beta < 1.0:
            raise ValueError(f"tanh_beta must lie in (-1, 1), got {tanh_beta}")
        beta = ckpt.agent.actor.get_parameter("beta")
        with torch.no_grad():
            beta.fill_(math.atanh(tanh_beta))
    heuristic = None
    if ckpt.detector is not None:
        c = env.config
        heuristic = make_heuristic(
            c.robot, c.crowd.radius, c.termination, env.spec_scenario.corridor_width, c.heuristic
        )
    shield = SafetyShield(ckpt.detector, heuristic)
    return LearnedPolicy(ckpt.agent, ckpt.kind, shield, str(path), sample=sample, step=ckpt.step)
