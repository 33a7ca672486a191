"""Small MLP building blocks shared by the dynamics models (pure torch).

The forward pass is written with ``torch.addmm`` and in-place activations so that eager
execution is as cheap as it gets without ``torch.compile``; it stays differentiable by
plain autograd (``addmm`` does not keep its output for backward, so activating it in place
is safe).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import Tensor, nn

#: Activations with a hand-written derivative (used by the Lagrangian network's tangent and
#: adjoint propagation). Any of these also works for the plain MLPs.
ACTIVATIONS: tuple[str, ...] = ("tanh", "softplus", "relu", "elu", "silu")


def check_activation(name: str) -> str:
    """Return ``name`` if it is a supported activation, else raise ``ValueError``."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose one of {ACTIVATIONS}")
    return name


def activate(a: Tensor, name: str) -> Tensor:
    """Apply activation ``name`` to the pre-activation ``a`` (in place where that is safe).

    Args:
        a: pre-activation, any shape; it may be overwritten.
        name: one of :data:`ACTIVATIONS`.
    """
    if name == "tanh":
        return a.tanh_()
    if name == "relu":
        return a.relu_()
    if name == "softplus":
        return nn.functional.softplus(a)
    if name == "elu":
        return nn.functional.elu(a)
    if name == "silu":
        return nn.functional.silu(a)
    raise ValueError(f"unknown activation {name!r}")


def activate_with_grad(a: Tensor, name: str) -> tuple[Tensor, Tensor]:
    """Activation and its elementwise derivative ``(y, dy/da)``.

    Args:
        a: pre-activation, Shape (batch, width); for ``tanh`` and ``relu`` it is overwritten.
        name: one of :data:`ACTIVATIONS`.

    Returns:
        ``(y, d)`` both Shape (batch, width).
    """
    if name == "tanh":
        y = a.tanh_()
        return y, torch.addcmul(y.new_ones(()), y, y, value=-1.0)
    if name == "softplus":
        return nn.functional.softplus(a), torch.sigmoid(a)
    if name == "relu":
        y = a.relu_()
        return y, (y > 0).to(y.dtype)
    if name == "elu":
        y = nn.functional.elu(a)
        return y, torch.where(a > 0, torch.ones_like(a), y + 1.0)
    if name == "silu":
        s = torch.sigmoid(a)
        return a * s, s * (1.0 + a * (1.0 - s))
    raise ValueError(f"unknown activation {name!r}")


class MLP(nn.Module):
    """Fully connected network ``in_dim -> hidden... -> out_dim`` with a linear output layer.

    Optional affine normalisation is *folded into* the first / last layer's weights at call time
    (``x_n = (x - in_mean)/in_std`` and ``y = y_n * out_std + out_mean`` cost no extra pass over
    the batch).

    Args:
        in_dim: input width.
        hidden: hidden layer widths.
        out_dim: output width.
        activation: one of :data:`ACTIVATIONS`.
        zero_last: initialise the output layer to zero (the net starts as the zero function).
        in_norm: keep ``in_mean``/``in_std`` buffers (Shape (in_dim,)) and normalise inputs.
        out_norm: keep ``out_mean``/``out_std`` buffers (Shape (out_dim,)) and de-normalise
            outputs (unless ``forward(..., denormalize=False)``).
    """

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int],
        out_dim: int,
        activation: str = "tanh",
        zero_last: bool = False,
        in_norm: bool = False,
        out_norm: bool = False,
    ) -> None:
        super().__init__()
        self.activation = check_activation(activation)
        dims = [in_dim, *hidden, out_dim]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        if zero_last:
            nn.init.zeros_(self.layers[-1].weight)
            nn.init.zeros_(self.layers[-1].bias)
        self.in_norm, self.out_norm = in_norm, out_norm
        if in_norm:
            self.register_buffer("in_mean", torch.zeros(in_dim))
            self.register_buffer("in_std", torch.ones(in_dim))
        if out_norm:
            self.register_buffer("out_mean", torch.zeros(out_dim))
            self.register_buffer("out_std", torch.ones(out_dim))

    @property
    def in_dim(self) -> int:
        return self.layers[0].in_features

    @property
    def out_dim(self) -> int:
        return self.layers[-1].out_features

    def forward(self, x: Tensor, denormalize: bool = True) -> Tensor:
        """x: Shape (batch, in_dim) -> Shape (batch, out_dim) (normalised units if
        ``denormalize`` is False)."""
        n = len(self.layers)
        for i, lin in enumerate(self.layers):
            W, b = lin.weight, lin.bias
            if i == 0 and self.in_norm:
                W = W / self.in_std
                b = b - torch.mv(W, self.in_mean)
            if i == n - 1 and self.out_norm and denormalize:
                b = torch.addcmul(self.out_mean, b, self.out_std)
                W = W * self.out_std.unsqueeze(1)
            x = torch.addmm(b, x, W.t())
            if i < n - 1:
                x = activate(x, self.activation)
        return x
