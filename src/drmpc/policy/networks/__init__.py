"""Torch networks of DR-MPC and its baselines (paper Section IV and the appendix).

Every learnable block is an *ensemble* of ``E`` independent copies whose parameters carry a
leading ``E`` dimension, so the two critics (and the two target critics) run as one batched
computation instead of two: the actor is simply an ensemble of one.  Tensors inside an ensemble
module are laid out ``(E, batch, ..., features)``; inputs shared by all members (the
observation) have no ``E`` dimension and are broadcast at the first layer.

The per-human GRU is the dominant cost (B x M sequences of length H per encoder pass).  It is a
hand-written recurrence with a hand-written backward (:class:`_EnsembleGRUFunction`) that keeps
every elementwise operation on contiguous blocks, folds the biases and the input projection of
the reset/update gates into the recurrent matrix product, and accumulates the weight gradients
step by step instead of materialising per-step gradients.  The attention over the M = 6 humans
runs feature-major with the batch innermost (:class:`_SlotAttention`, also hand-differentiated)
because batched products of 6 x 8 matrices are slow on a CPU.  ``tests/policy/test_networks.py``
checks the GRU against ``torch.nn.GRU``, both with ``torch.autograd.gradcheck``, and the whole
human avoidance network against a textbook one-human-at-a-time implementation.

Modules: :mod:`~drmpc.policy.networks.inputs` (observations as tensors),
:mod:`~drmpc.policy.networks.ensemble` (ensemble layers), :mod:`~drmpc.policy.networks.kernels`
(GRU and attention), :mod:`~drmpc.policy.networks.encoder`, :mod:`~drmpc.policy.networks.actor`,
:mod:`~drmpc.policy.networks.critic` and :mod:`~drmpc.policy.networks.baselines`.
"""

from drmpc.policy.networks.actor import ActorStep, DRMPCActor, DRMPCActorOutput
from drmpc.policy.networks.baselines import GaussianActorOutput, NaiveDRLActor, ResidualDRLActor
from drmpc.policy.networks.critic import DRMPCCritic
from drmpc.policy.networks.encoder import Embeddings, Encoder, HumanAvoidanceNetwork, PathEncoder
from drmpc.policy.networks.ensemble import EnsembleLayerNorm, EnsembleLinear, EnsembleMLP, broadcast
from drmpc.policy.networks.inputs import (
    OBS_KEYS,
    EncoderInputs,
    GRUPlan,
    as_inputs,
    cat_inputs,
    obs_to_tensors,
    prepare_inputs,
)
from drmpc.policy.networks.kernels import EnsembleGRU, slot_attention

__all__ = [
    "OBS_KEYS",
    "ActorStep",
    "DRMPCActor",
    "DRMPCActorOutput",
    "DRMPCCritic",
    "Embeddings",
    "Encoder",
    "EncoderInputs",
    "EnsembleGRU",
    "EnsembleLayerNorm",
    "EnsembleLinear",
    "EnsembleMLP",
    "GRUPlan",
    "GaussianActorOutput",
    "HumanAvoidanceNetwork",
    "NaiveDRLActor",
    "PathEncoder",
    "ResidualDRLActor",
    "as_inputs",
    "broadcast",
    "cat_inputs",
    "obs_to_tensors",
    "prepare_inputs",
    "slot_attention",
]
