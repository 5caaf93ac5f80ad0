"""Ensemble layers: ``E`` independent copies with a leading parameter dimension."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


class EnsembleLinear(nn.Module):
    """``E`` independent affine maps ``x @ W_e + b_e`` evaluated in one batched product.

    Args:
        ensemble: number of members E.
        in_features: input width.
        out_features: output width.
        bias: whether the maps have a bias.
    """

    def __init__(self, ensemble: int, in_features: int, out_features: int, bias: bool = True):
        super().__init__()
        self.ensemble = ensemble
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(ensemble, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(ensemble, 1, out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each member drawn like ``nn.Linear``: U(-1/sqrt(in), 1/sqrt(in))."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        """Apply the maps to per-member inputs ``(E, ..., in)``; returns ``(E, ..., out)``.

        Inputs shared by all members are passed through :func:`broadcast` (a stride-0 view).
        """
        lead = x.shape[1:-1]
        # One batched product for every ensemble size (also E = 1: indexing the member out of
        # the weight would add a select node per call and per backward).
        flat = x.reshape(self.ensemble, -1, self.in_features)
        if self.bias is None:
            out = torch.bmm(flat, self.weight)
        else:
            out = torch.baddbmm(self.bias, flat, self.weight)
        return out.view(self.ensemble, *lead, self.out_features)

    def feature_major(self, x: Tensor) -> Tensor:
        """Apply the maps to feature-major inputs ``(E, in, N)``; returns ``(E, out, N)``."""
        w_t = self.weight.transpose(1, 2)
        if self.bias is None:
            return torch.bmm(w_t, x)
        return torch.baddbmm(self.bias.transpose(1, 2), w_t, x)


def broadcast(x: Tensor, ensemble: int) -> Tensor:
    """View an input shared by all members as ``(E, ...)`` without copying."""
    return x.unsqueeze(0).expand(ensemble, *x.shape)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last dimension with a separate affine map per member."""

    def __init__(self, ensemble: int, features: int, eps: float = 1e-5):
        super().__init__()
        self.ensemble = ensemble
        self.features = features
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(ensemble, 1, features))
        self.bias = nn.Parameter(torch.zeros(ensemble, 1, features))

    def forward(self, x: Tensor) -> Tensor:
        """Normalise ``x`` of shape ``(E, ..., features)``."""
        if self.ensemble == 1:
            d = self.features
            return F.layer_norm(x, (d,), self.weight.view(d), self.bias.view(d), self.eps)
        shape = x.shape
        flat = F.layer_norm(x, (self.features,), None, None, self.eps).reshape(
            self.ensemble, -1, self.features
        )
        return torch.addcmul(self.bias, flat, self.weight).view(shape)


class EnsembleMLP(nn.Module):
    """Linear -> [LayerNorm] -> ReLU blocks, then an output linear layer.

    Args:
        ensemble: number of members E.
        in_features: input width.
        hidden: hidden widths.
        out_features: output width.
        layer_norm: LayerNorm after each hidden linear layer.
        output_activation: also apply [LayerNorm] -> ReLU after the output layer (embeddings);
            off for heads that emit parameters or values.
    """

    def __init__(
        self,
        ensemble: int,
        in_features: int,
        hidden: tuple[int, ...],
        out_features: int,
        layer_norm: bool = True,
        output_activation: bool = False,
    ):
        super().__init__()
        widths = (in_features, *hidden, out_features)
        self.linears = nn.ModuleList(
            EnsembleLinear(ensemble, a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )
        n_act = len(hidden) + (1 if output_activation else 0)
        self.norms = nn.ModuleList(
            EnsembleLayerNorm(ensemble, widths[i + 1]) if layer_norm else nn.Identity()
            for i in range(n_act)
        )

    @property
    def output(self) -> EnsembleLinear:
        """The output linear layer."""
        layer = self.linears[-1]
        assert isinstance(layer, EnsembleLinear)
        return layer

    def forward(self, x: Tensor) -> Tensor:
        """Apply the MLP to per-member inputs ``(E, ..., in)``."""
        for i, linear in enumerate(self.linears):
            x = linear(x)
            if i < len(self.norms):
                x = torch.relu(self.norms[i](x))
        return x


def ensemble_mlp_from(first: Tensor, mlp: EnsembleMLP) -> Tensor:
    """Run ``mlp`` after its first linear layer, whose pre-activation output is ``first``."""
    x = first
    for i, linear in enumerate(mlp.linears):
        if i > 0:
            x = linear(x)
        if i < len(mlp.norms):
            x = torch.relu(mlp.norms[i](x))
    return x


def shrink_output(mlp: EnsembleMLP, scale: float) -> None:
    """Scale the output layer's weights by ``scale`` and zero its bias (a near-zero start)."""
    with torch.no_grad():
        mlp.output.weight.mul_(scale)
        if mlp.output.bias is not None:
            mlp.output.bias.zero_()
