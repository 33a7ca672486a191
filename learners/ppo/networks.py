"""Networks of the PPO expert: running normaliser, residual base, actor and privileged critic.

Every module keeps its state in parameters and buffers only, so ``state_dict()`` holds plain
tensors and checkpoints load with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import COMMAND_SLICE, phase_from_obs
from pipeline.sim.policies import trot_targets


class RunningNorm(nn.Module):
    """Running mean / variance of a feature vector; ``forward`` standardises and clips.

    Args:
        dim: feature width D.
        clip: standardised values are clipped to ``[-clip, clip]``.
        min_var: variance floor (constant features stay finite).
    """

    def __init__(self, dim: int, clip: float = 5.0, min_var: float = 1e-4) -> None:
        super().__init__()
        self.clip, self.min_var = clip, min_var
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Merge a batch into the statistics (Chan's parallel algorithm). x: Shape (..., D)."""
        x = x.reshape(-1, self.mean.shape[0]).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        count = float(self.count)
        total = count + n
        delta = batch_mean - self.mean.to(torch.float64)
        mean = self.mean.to(torch.float64) + delta * (n / total)
        m2 = self.var.to(torch.float64) * count + batch_var * n + delta**2 * (count * n / total)
        self.mean.copy_(mean.to(self.mean.dtype))
        self.var.copy_((m2 / total).to(self.var.dtype))
        self.count.fill_(total)

    def forward(self, x: Tensor) -> Tensor:
        """Standardised, clipped features. x: Shape (..., D) -> (..., D)."""
        if float(self.count) == 0:
            return x
        return ((x - self.mean) / self.var.clamp_min(self.min_var).sqrt()).clamp(-self.clip, self.clip)


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, out_gain: float = 1.0) -> nn.Sequential:
    """Tanh MLP ``in_dim -> hidden... -> out_dim``; orthogonal init, output layer scaled by ``out_gain``."""
    layers: list[nn.Module] = []
    width = in_dim
    for h in hidden:
        linear = nn.Linear(width, h)
        nn.init.orthogonal_(linear.weight, gain=np.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers += [linear, nn.Tanh()]
        width = h
    out = nn.Linear(width, out_dim)
    nn.init.orthogonal_(out.weight, gain=out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


def scripted_action(obs: np.ndarray) -> np.ndarray:
    """The scripted trot's action for observations with the ``gait_phase`` extra last.

    Args:
        obs: Shape (N, obs_dim); command in columns 39:42, (sin, cos) of the gait clock last.

    Returns:
        Shape (N, 12): ``(trot_targets(command, phase) - NOMINAL_JOINTS) / ACTION_SCALE``.
    """
    obs = np.asarray(obs, dtype=np.float64)
    targets = trot_targets(obs[:, COMMAND_SLICE], phase_from_obs(obs))
    return (targets - go1.NOMINAL_JOINTS) / go1.ACTION_SCALE


def scripted_action_torch(obs: Tensor) -> Tensor:
    """:func:`scripted_action` on a tensor of shape (..., obs_dim) -> (..., 12), same dtype, no grad."""
    flat = obs.detach().reshape(-1, obs.shape[-1]).cpu().numpy()
    base = torch.from_numpy(scripted_action(flat)).to(obs.dtype)
    return base.reshape(*obs.shape[:-1], go1.NUM_JOINTS)


class Actor(nn.Module):
    """Gaussian policy head: observation -> (loc, scale) of the action.

    ``loc = base(obs) + MLP(norm(obs))`` where ``base`` is the scripted trot's action when
    ``residual`` (its output layer starts near zero, so training starts from the trot) and 0
    otherwise; ``scale`` is a learned state-independent standard deviation.

    Args:
        obs_dim: observation width.
        hidden: hidden widths of the tanh MLP.
        residual: add the scripted trot's action (requires the gait-phase extra last in obs).
        init_std: initial standard deviation (action units).
    """

    def __init__(self, obs_dim: int, hidden: Sequence[int], residual: bool, init_std: float) -> None:
        super().__init__()
        self.residual = residual
        self.obs_norm = RunningNorm(obs_dim)
        self.net = mlp(obs_dim, hidden, go1.NUM_JOINTS, out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((go1.NUM_JOINTS,), float(np.log(init_std))))

    def mean_action(self, obs: Tensor) -> Tensor:
        """Deterministic action. obs: Shape (..., obs_dim) -> (..., 12)."""
        loc = self.net(self.obs_norm(obs))
        if self.residual:
            loc = loc + scripted_action_torch(obs)
        return loc

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(loc, scale), each Shape (..., 12), for obs of Shape (..., obs_dim)."""
        loc = self.mean_action(obs)
        scale = self.log_std.clamp(-5.0, 1.0).exp().expand_as(loc)
        return loc, scale


class Critic(nn.Module):
    """Privileged value function: V(privileged, observation).

    Args:
        obs_dim: observation width.
        privileged_dim: privileged state width.
        hidden: hidden widths of the tanh MLP.
    """

    def __init__(self, obs_dim: int, privileged_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.norm = RunningNorm(obs_dim + privileged_dim)
        self.net = mlp(obs_dim + privileged_dim, hidden, 1, out_gain=1.0)

    def features(self, obs: Tensor, privileged: Tensor) -> Tensor:
        """Critic input before normalisation: Shape (..., privileged_dim + obs_dim)."""
        return torch.cat([privileged, obs], dim=-1)

    def forward(self, obs: Tensor, privileged: Tensor) -> Tensor:
        """State value, Shape (..., 1)."""
        return self.net(self.norm(self.features(obs, privileged)))
