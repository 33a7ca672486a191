"""Supervised heads around the dynamics model: state estimator, actuator network, dreamer heads.

* :class:`StateEstimator` ``E_theta``: observation -> canonical ``(q, qd)`` (MLP [256, 256] tanh, MSE in
  normalised units). In the heading frame of the current state ``x = y = yaw = 0`` by construction
  (:mod:`pipeline.sim.frames`), so the estimator only predicts the 15 other coordinates and all 18
  velocities; the three unobservable ones are returned as exact zeros.
* :class:`ActuatorNet`: per joint, weights shared by the 12 joints (walk-these-ways): inputs are the
  position error ``q_cmd - q`` and the joint velocity at t, t-1, t-2 (6 numbers), MLP [32, 32]
  softsign -> torque; trained on the logged mean torque of the step.
* :class:`DreamerHeads`: cloned policy ``pi_theta`` (obs -> expert's noiseless ``policy_action``),
  reward model ``r_theta(s_t, a_t) -> r_{t+1}`` (canonical state + action + command, and with
  ``context`` the previous action and the gait clock -> the reward of the step) and value
  ``V_theta`` (canonical state + command (+ context) -> discounted return, gamma 0.99). The context
  is read from the observation (:func:`obs_context`): the expert is a phase-clocked residual policy
  and the action-rate / barrier terms of the reward depend on the previous action.

Value targets (:func:`discounted_returns`): truncation-aware Monte Carlo per trajectory. A terminated
episode's return ends with its last reward; at a *non-terminal* end (time-limit truncation, a gap, or
the end of the data) the tail is bootstrapped with ``gamma * V_theta(s_end')``, the value head's own
estimate at the final successor state; training refreshes those bootstrap values every
``DreamerConfig.refresh_every`` iterations (fitted value iteration on the truncated tails only).

All heads keep their normalisation in buffers (saved in the ``state_dict``), so a checkpoint is
self-contained. Tensor shapes use ``B`` for the batch.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import PREV_ACTION_SLICE

N_Q = 18
N_J = 12
#: Canonical coordinates the estimator predicts (all but base x, y, yaw).
OBSERVABLE_Q_INDEX: tuple[int, ...] = (2, 3, 4, *range(6, 18))
#: State features of the reward / value heads: canonical q without x, y, yaw (15) and qd (18).
STATE_FEATURES = len(OBSERVABLE_Q_INDEX) + N_Q
#: Observation columns of the previous action (after joints 12, joint velocities 12, gravity 3).
PREV_ACTION_COLUMNS = PREV_ACTION_SLICE
#: Context features of the reward / value heads: previous action (12) and the clock's sin, cos (2).
CONTEXT_FEATURES = N_J + 2


def obs_has_phase(n_obs: int) -> bool:
    """Whether an observation of width ``n_obs`` ends with the gait clock (sin, cos): the base is 42
    columns, the velocity extras 3 each, the clock 2."""
    return n_obs >= 44 and (n_obs - 42) % 3 == 2


def obs_context(obs: Tensor) -> tuple[Tensor, Tensor]:
    """The previous action (B, 12) and the gait clock in [0, 1) (B,) of observations (B, n_obs);
    the clock is 0 when the observation has none."""
    prev = obs[..., PREV_ACTION_COLUMNS]
    if not obs_has_phase(obs.shape[-1]):
        return prev, obs.new_zeros(obs.shape[:-1])
    phase = torch.remainder(torch.atan2(obs[..., -2], obs[..., -1]) / (2 * torch.pi), 1.0)
    return prev, phase


def _mlp(d_in: int, hidden: tuple[int, ...], d_out: int, activation: str) -> nn.Sequential:
    acts = {"tanh": nn.Tanh, "softsign": nn.Softsign, "elu": nn.ELU, "relu": nn.ReLU, "silu": nn.SiLU}
    if activation not in acts:
        raise ValueError(f"unknown activation {activation!r}; choose one of {tuple(acts)}")
    layers: list[nn.Module] = []
    dims = [d_in, *hidden]
    for a, b in itertools.pairwise(dims):
        layers += [nn.Linear(a, b), acts[activation]()]
    layers.append(nn.Linear(dims[-1], d_out))
    return nn.Sequential(*layers)


class _Normalizer(nn.Module):
    """``(x - mean) / std`` with buffers (saved in the state dict)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def set(self, mean: Tensor, std: Tensor) -> None:
        with torch.no_grad():
            self.mean.copy_(torch.as_tensor(mean).to(self.mean))
            self.std.copy_(torch.as_tensor(std).to(self.std).clamp_min(1e-6))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std

    def inverse(self, z: Tensor) -> Tensor:
        return z * self.std + self.mean


def state_features(q: Tensor, qd: Tensor) -> Tensor:
    """Canonical ``q`` (B, 18) without x, y, yaw + ``qd`` (B, 18) -> Shape (B, 33)."""
    return torch.cat([q[..., list(OBSERVABLE_Q_INDEX)], qd], dim=-1)


# ------------------------------------------------------------------------------------ estimator


@dataclass(frozen=True)
class EstimatorConfig:
    """State estimator ``E_theta``: observation -> canonical (q, qd)."""

    n_obs: int = 42
    """Observation width."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths."""
    activation: str = "tanh"
    """Activation."""


class StateEstimator(nn.Module):
    """``E_theta``: observation (B, n_obs) -> canonical ``q`` (B, 18), ``qd`` (B, 18).

    ``q[:, [0, 1, 5]]`` (x, y, yaw) are exact zeros: the canonical frame is the heading frame of the
    state being estimated.
    """

    kind = "estimator"

    def __init__(self, cfg: EstimatorConfig = EstimatorConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_out = len(OBSERVABLE_Q_INDEX) + N_Q
        self.obs_norm = _Normalizer(cfg.n_obs)
        self.out_norm = _Normalizer(self.n_out)
        self.net = _mlp(cfg.n_obs, cfg.hidden, self.n_out, cfg.activation)

    def _target(self, q: Tensor, qd: Tensor) -> Tensor:
        return state_features(q, qd)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """obs (B, n_obs) -> (q (B, 18), qd (B, 18)) in the canonical frame."""
        y = self.out_norm.inverse(self.net(self.obs_norm(obs)))
        nq = len(OBSERVABLE_Q_INDEX)
        q = y.new_zeros(*y.shape[:-1], N_Q)
        q[..., list(OBSERVABLE_Q_INDEX)] = y[..., :nq]
        return q, y[..., nq:]

    def loss(self, obs: Tensor, q: Tensor, qd: Tensor) -> Tensor:
        """MSE in normalised units over the 33 estimated numbers (scalar)."""
        target = self.out_norm(self._target(q, qd))
        return (self.net(self.obs_norm(obs)) - target).square().mean()

    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Keys ``obs_mean/std``, ``q_mean/std``, ``qd_mean/std`` (data set statistics)."""
        self.obs_norm.set(stats["obs_mean"], stats["obs_std"])
        idx = list(OBSERVABLE_Q_INDEX)
        self.out_norm.set(
            torch.cat([torch.as_tensor(stats["q_mean"])[idx], torch.as_tensor(stats["qd_mean"])]),
            torch.cat([torch.as_tensor(stats["q_std"])[idx], torch.as_tensor(stats["qd_std"])]),
        )


# ------------------------------------------------------------------------------------ actuator


@dataclass(frozen=True)
class ActuatorConfig:
    """Per-joint actuator network (walk-these-ways' Go1 actuator net)."""

    history: int = 3
    """Steps of position error and velocity fed in (t, t-1, ...)."""
    hidden: tuple[int, ...] = (32, 32)
    """Hidden widths."""
    activation: str = "softsign"
    """Activation."""


def joint_targets(action: Tensor) -> Tensor:
    """Commanded joint positions ``q_cmd = NOMINAL + ACTION_SCALE * clip(action)`` (clipped to the
    joint range, as the simulator does). action (..., 12) -> (..., 12)."""
    a = action.clamp(-go1.ACTION_CLIP, go1.ACTION_CLIP)
    nominal = torch.as_tensor(go1.NOMINAL_JOINTS, dtype=action.dtype, device=action.device)
    lo = torch.as_tensor(go1.JOINT_LOWER, dtype=action.dtype, device=action.device)
    hi = torch.as_tensor(go1.JOINT_UPPER, dtype=action.dtype, device=action.device)
    return torch.minimum(torch.maximum(nominal + go1.ACTION_SCALE * a, lo), hi)


def history_features(episode: Tensor, action: Tensor, joint_q: Tensor, joint_qd: Tensor,
                     history: int = 3) -> tuple[Tensor, Tensor]:
    """Position-error and velocity histories for rows sorted by (trajectory, step).

    Args:
        episode: (N,) trajectory id per row (rows of one trajectory contiguous and in order).
        action: (N, 12) actions; joint_q, joint_qd: (N, 12) joint state at the start of each step.
        history: number of steps (t, t-1, ...); before a trajectory's first step the first step
            is repeated.

    Returns:
        ``(pos_err, vel)`` each Shape (N, history, 12), index 0 = step t.
    """
    err = joint_targets(action) - joint_q
    n = episode.shape[0]
    idx = torch.arange(n)
    start = torch.ones(n, dtype=torch.bool)
    start[1:] = episode[1:] != episode[:-1]
    first = torch.cummax(torch.where(start, idx, torch.zeros_like(idx)), 0).values  # trajectory start row
    cols = [torch.maximum(idx - k, first) for k in range(history)]
    gather = torch.stack(cols, 1)  # (N, history)
    return err[gather], joint_qd[gather]


class ActuatorNet(nn.Module):
    """Per-joint torque model: (pos_err (B, H, 12), vel (B, H, 12)) -> torque (B, 12).

    The same MLP (2H inputs -> 1) runs on each joint; inputs and output are scaled by fixed
    data-set scales held in buffers.
    """

    kind = "actuator"

    def __init__(self, cfg: ActuatorConfig = ActuatorConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.register_buffer("err_scale", torch.ones(()))
        self.register_buffer("vel_scale", torch.ones(()))
        self.register_buffer("tau_scale", torch.ones(()))
        self.net = _mlp(2 * cfg.history, cfg.hidden, 1, cfg.activation)

    def _normalized(self, pos_err: Tensor, vel: Tensor) -> Tensor:
        x = torch.cat([pos_err / self.err_scale, vel / self.vel_scale], dim=-2)  # (B, 2H, 12)
        return self.net(x.transpose(-1, -2)).squeeze(-1)  # (B, 12)

    def forward(self, pos_err: Tensor, vel: Tensor) -> Tensor:
        """pos_err, vel: Shape (B, history, 12) (index 0 = now) -> torque Shape (B, 12) (N m)."""
        return self._normalized(pos_err, vel) * self.tau_scale

    def torque(self, action_hist: Tensor, q_hist: Tensor, qd_hist: Tensor) -> Tensor:
        """Convenience for planners: actions, joint angles, joint velocities, each (B, history, 12)
        (index 0 = now) -> torque (B, 12)."""
        return self(joint_targets(action_hist) - q_hist, qd_hist)

    def loss(self, pos_err: Tensor, vel: Tensor, tau: Tensor) -> Tensor:
        """MSE in torque-scale units (scalar); tau Shape (B, 12)."""
        return (self._normalized(pos_err, vel) - tau / self.tau_scale).square().mean()

    def set_scales(self, pos_err: Tensor, vel: Tensor, tau: Tensor) -> None:
        """Set the three scales to the data's standard deviations."""
        with torch.no_grad():
            self.err_scale.fill_(float(pos_err.std().clamp_min(1e-4)))
            self.vel_scale.fill_(float(vel.std().clamp_min(1e-4)))
            self.tau_scale.fill_(float(tau.std().clamp_min(1e-4)))


# ------------------------------------------------------------------------------------ dreamer


@dataclass(frozen=True)
class DreamerConfig:
    """Dreamer heads: cloned policy, reward model, value function."""

    n_obs: int = 42
    """Observation width (policy input)."""
    n_act: int = 12
    """Action width."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of each head."""
    activation: str = "tanh"
    """Activation."""
    gamma: float = 0.99
    """Discount of the value targets."""
    refresh_every: int = 200
    """Iterations between refreshes of the bootstrap values at non-terminal trajectory ends."""
    context: bool = False
    """Reward and value heads also see the previous action and the gait clock (``loco learn``
    trains with it; False reads checkpoints trained before it existed)."""
    value_fall_cost: float = 0.0
    """C >= 0: in V_theta's targets a fallen (terminated) successor state is worth ``-C`` instead of 0,
    so the value ranks states that lead to a fall below any that struggle on (``loco learn
    --value-fall-cost``); the reward head still learns the env's reward."""


class DreamerHeads(nn.Module):
    """``pi_theta``, ``r_theta`` and ``V_theta`` in one module (one checkpoint).

    * :meth:`policy` obs (B, n_obs) -> action (B, 12)
    * :meth:`reward` q, qd (B, 18) canonical *start* state of the step, action (B, 12), command
      (B, 3), prev_action (B, 12), phase (B,) -> the step's reward (B,)
    * :meth:`value` q, qd (B, 18) canonical, command (B, 3), prev_action (B, 12), phase (B,) -> (B,)

    ``prev_action`` and ``phase`` are the action applied before the state and the gait clock at it;
    needed with ``cfg.context``, ignored without.
    """

    kind = "dreamer"

    def __init__(self, cfg: DreamerConfig = DreamerConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.obs_norm = _Normalizer(cfg.n_obs)
        self.act_norm = _Normalizer(cfg.n_act)
        self.state_norm = _Normalizer(STATE_FEATURES)
        self.register_buffer("reward_scale", torch.ones(()))
        self.register_buffer("reward_mean", torch.zeros(()))
        self.register_buffer("value_scale", torch.ones(()))
        self.register_buffer("value_mean", torch.zeros(()))
        self.policy_net = _mlp(cfg.n_obs, cfg.hidden, cfg.n_act, cfg.activation)
        ctx = CONTEXT_FEATURES if cfg.context else 0
        self.reward_net = _mlp(STATE_FEATURES + cfg.n_act + 3 + ctx, cfg.hidden, 1, cfg.activation)
        self.value_net = _mlp(STATE_FEATURES + 3 + ctx, cfg.hidden, 1, cfg.activation)

    # raw (normalised) outputs
    def _policy_n(self, obs: Tensor) -> Tensor:
        return self.policy_net(self.obs_norm(obs))

    def _context(self, prev_action: Tensor | None, phase: Tensor | None) -> list[Tensor]:
        if not self.cfg.context:
            return []
        if prev_action is None or phase is None:
            raise ValueError("these dreamer heads were trained with context: pass prev_action and phase")
        angle = 2 * torch.pi * phase[..., None]
        return [self.act_norm(prev_action), angle.sin(), angle.cos()]

    def _reward_n(self, q: Tensor, qd: Tensor, action: Tensor, command: Tensor, prev_action: Tensor | None = None,
                  phase: Tensor | None = None) -> Tensor:
        x = torch.cat([self.state_norm(state_features(q, qd)), self.act_norm(action), command,
                       *self._context(prev_action, phase)], -1)
        return self.reward_net(x).squeeze(-1)

    def _value_n(self, q: Tensor, qd: Tensor, command: Tensor, prev_action: Tensor | None = None,
                 phase: Tensor | None = None) -> Tensor:
        x = torch.cat([self.state_norm(state_features(q, qd)), command, *self._context(prev_action, phase)], -1)
        return self.value_net(x).squeeze(-1)

    def policy(self, obs: Tensor) -> Tensor:
        """Cloned expert action, obs (B, n_obs) -> (B, 12)."""
        return self.act_norm.inverse(self._policy_n(obs))

    def reward(self, q: Tensor, qd: Tensor, action: Tensor, command: Tensor, prev_action: Tensor | None = None,
               phase: Tensor | None = None) -> Tensor:
        """Predicted reward of taking ``action`` in canonical state (q, qd) (the step's *start*, as
        trained: ``r_θ(s_t, a_t) -> r_{t+1}``) under ``command``. (B,)."""
        return self._reward_n(q, qd, action, command, prev_action, phase) * self.reward_scale + self.reward_mean

    def value(self, q: Tensor, qd: Tensor, command: Tensor, prev_action: Tensor | None = None,
              phase: Tensor | None = None) -> Tensor:
        """Predicted discounted return from canonical state (q, qd) under ``command``. (B,)."""
        return self._value_n(q, qd, command, prev_action, phase) * self.value_scale + self.value_mean

    def forward(self, obs: Tensor) -> Tensor:
        """Alias of :meth:`policy`."""
        return self.policy(obs)

    def losses(self, obs: Tensor, q: Tensor, qd: Tensor, action: Tensor, command: Tensor,
               policy_target: Tensor, reward: Tensor, value_target: Tensor,
               policy_weight: Tensor | None = None) -> dict[str, Tensor]:
        """Normalised MSE of each head: ``policy``, ``reward``, ``value`` (scalars); shapes as in
        the methods above, reward / value_target (B,). (q, qd) is the step's start state and ``obs``
        its observation (the context, previous action and clock, is read from it). ``policy_weight``
        (B,) weights the rows of the policy loss (0: not imitated; the loss is the weighted mean, 0
        when no row has weight)."""
        prev, phase = obs_context(obs)
        r_n = self._reward_n(q, qd, action, command, prev, phase)
        v_n = self._value_n(q, qd, command, prev, phase)
        err = (self._policy_n(obs) - self.act_norm(policy_target)).square()
        if policy_weight is None:
            policy = err.mean()
        else:
            policy = (err.mean(-1) * policy_weight).sum() / policy_weight.sum().clamp_min(1.0)
        return {
            "policy": policy,
            "reward": (r_n - (reward - self.reward_mean) / self.reward_scale).square().mean(),
            "value": (v_n - (value_target - self.value_mean) / self.value_scale).square().mean(),
        }

    def set_normalization(self, stats: dict[str, Tensor], value_target: Tensor | None = None) -> None:
        """Keys ``obs_*``, ``act_*``, ``q_*``, ``qd_*``, ``reward_*`` (+ the value targets' scale)."""
        self.obs_norm.set(stats["obs_mean"], stats["obs_std"])
        self.act_norm.set(stats["act_mean"], stats["act_std"])
        idx = list(OBSERVABLE_Q_INDEX)
        self.state_norm.set(
            torch.cat([torch.as_tensor(stats["q_mean"])[idx], torch.as_tensor(stats["qd_mean"])]),
            torch.cat([torch.as_tensor(stats["q_std"])[idx], torch.as_tensor(stats["qd_std"])]),
        )
        with torch.no_grad():
            self.reward_mean.fill_(float(torch.as_tensor(stats["reward_mean"]).reshape(-1)[0]))
            self.reward_scale.fill_(float(torch.as_tensor(stats["reward_std"]).reshape(-1)[0]))
            if value_target is not None:
                self.value_mean.fill_(float(value_target.mean()))
                self.value_scale.fill_(float(value_target.std().clamp_min(1e-3)))


def discounted_returns(reward: Tensor, episode: Tensor, terminated: Tensor, gamma: float,
                       bootstrap: Tensor | None = None, fall_cost: float = 0.0) -> Tensor:
    """Per-trajectory discounted returns ``G_t = r_t + gamma * G_{t+1}``.

    Args:
        reward: (N,) rewards of rows sorted by (trajectory, step).
        episode: (N,) trajectory ids (contiguous).
        terminated: (N,) bool, True where the episode ended in a terminal state after the row.
        gamma: discount.
        bootstrap: optional (N,) value estimates of each row's *successor* state; used at the last
            row of a trajectory that did not terminate (truncation / gap / end of data). None: 0
            (plain truncated Monte Carlo).
        fall_cost: C >= 0, the terminal state of a *terminated* trajectory is worth ``-C`` (0: the
            episode just ends; C > 0 ranks a fall below the struggle before it, the planner's
            fall-aware objective carried into the value targets).

    Returns:
        (N,) float64 returns.
    """
    r = reward.detach().double().cpu().numpy().reshape(-1)
    ep = episode.cpu().numpy().reshape(-1)
    term = terminated.cpu().numpy().reshape(-1).astype(bool)
    boot = np.zeros_like(r) if bootstrap is None else bootstrap.detach().double().cpu().numpy().reshape(-1)
    n = len(r)
    out = np.empty(n)
    g = 0.0
    for i in range(n - 1, -1, -1):
        last = i == n - 1 or ep[i + 1] != ep[i]
        if last:
            g = -fall_cost if term[i] else boot[i]
        g = r[i] + gamma * g
        out[i] = g
    return torch.as_tensor(out)


__all__ = [
    "CONTEXT_FEATURES",
    "OBSERVABLE_Q_INDEX",
    "PREV_ACTION_COLUMNS",
    "ActuatorConfig",
    "ActuatorNet",
    "DreamerConfig",
    "DreamerHeads",
    "EstimatorConfig",
    "StateEstimator",
    "discounted_returns",
    "history_features",
    "joint_targets",
    "obs_context",
    "obs_has_phase",
    "state_features",
]
