"""Adapters from the learners' classes to the planner's small protocols (:mod:`planners.components`).

* ``learners.heads.ActuatorNet`` already is an :class:`~planners.components.Actuator`
  (``(pos_err (S, 3, 12), vel (S, 3, 12)) -> torque (S, 12)``, index 0 = now).
* ``learners.heads.DreamerHeads`` -> :class:`DreamerReward`, :class:`DreamerValue`, :class:`DreamerPolicy`.
* ``learners.heads.StateEstimator`` -> :class:`EstimatorAdapter` (numpy in, canonical numpy out).
* ``learners.ppo.policy.ExpertPolicy`` -> :class:`ExpertAdapter` (batched torch, no numpy round trip).
* :class:`TrotPolicy`: the scripted trot as a policy on observations with the gait-phase extra.

Observations are prefix compatible (extras are appended after the 42 base columns), so a head
trained on a narrower observation reads the first ``n_obs`` columns.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import COMMAND_SLICE
from pipeline.sim.policies import trot_targets
from planners.components import StepBatch


def _prefix(obs: Tensor, n_obs: int, who: str) -> Tensor:
    if obs.shape[-1] < n_obs:
        raise ValueError(f"{who} needs {n_obs} observation columns, the env gives {obs.shape[-1]}")
    return obs[..., :n_obs]


class DreamerReward:
    """r_θ called as trained: on the step's *start* state, r_θ(s_k, a_k, prev_action, phase) -> (S,)."""

    def __init__(self, heads: Any) -> None:
        self.heads = heads

    def __call__(self, step: StepBatch) -> Tensor:
        return self.heads.reward(step.q, step.qd, step.action, step.command, step.prev_action, step.phase)


class DreamerValue:
    """V_θ(q, qd, command, prev_action, phase) -> (S,)."""

    def __init__(self, heads: Any) -> None:
        self.heads = heads

    def __call__(self, q: Tensor, qd: Tensor, command: Tensor, prev_action: Tensor, phase: Tensor) -> Tensor:
        return self.heads.value(q, qd, command, prev_action, phase)


class DreamerPolicy:
    """π_θ(obs (S, obs_dim)) -> action (S, 12), reading the first ``n_obs`` columns."""

    def __init__(self, heads: Any) -> None:
        self.heads = heads
        self.n_obs = int(heads.cfg.n_obs)

    def __call__(self, obs: Tensor) -> Tensor:
        return self.heads.policy(_prefix(obs, self.n_obs, "the dreamer policy"))


class ExpertAdapter:
    """The PPO expert's deterministic mean action on batched torch observations."""

    def __init__(self, expert: Any) -> None:
        self.expert = expert
        self.n_obs = int(expert.obs_dim)

    def __call__(self, obs: Tensor) -> Tensor:
        return self.expert.actor.mean_action(_prefix(obs, self.n_obs, "the expert").float())


class TrotPolicy:
    """The scripted trot (``pipeline.sim.policies``) read from observations that end with the
    gait clock (sin, cos): actions (S, 12) for obs (S, obs_dim)."""

    def __call__(self, obs: Tensor) -> Tensor:
        o = obs.double().numpy()
        phase = (np.arctan2(o[:, -2], o[:, -1]) / (2 * np.pi)) % 1.0
        targets = trot_targets(o[:, COMMAND_SLICE], phase)
        return torch.as_tensor((targets - go1.NOMINAL_JOINTS) / go1.ACTION_SCALE, dtype=torch.float32)


class EstimatorAdapter:
    """E_θ on one observation: obs (obs_dim,) -> canonical (q (18,), qd (18,)) numpy float64."""

    def __init__(self, estimator: Any) -> None:
        self.estimator = estimator
        self.n_obs = int(estimator.cfg.n_obs)

    def reset(self) -> None:
        """Stateless."""

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = _prefix(torch.as_tensor(np.asarray(obs), dtype=torch.float32)[None], self.n_obs, "the estimator")
        q, qd = self.estimator(x)
        return q[0].double().numpy(), qd[0].double().numpy()
