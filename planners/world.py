"""The learned world the planner rolls out: dreamer dynamics + actuator + reward + value + policy.

One step of :meth:`LearnedWorld.rollout`, for S candidates at once::

    target  = nominal + 0.25 * clip(a)                       joint position targets (S, 12)
    err     = [target − joints, past errors]                  (S, history, 12), newest first
    vel     = [joint_vel, past velocities]                    (S, history, 12)
    tau     = actuator(err, vel)                              learned actuator net (S, 12)
    u       = tau | a | [joints, joint_vel, tau]              per the model's input kind
    q', qd' = dynamics.step(q, qd, u)
    r       = reward(StepBatch(q, qd, a, command, prev_action, phase, q', qd'))
              (r_θ reads the start state (q, qd), as it was trained; the closed-form tracking reward
              the reached one); after a predicted fall: termination penalty once, then 0

The terminal value (``bootstrap``) is V_θ(s_H) or, with ``policy``, the discounted reward of
``bootstrap_steps`` more steps of π_θ inside the learned model (``policy_value``: plus γ^m V_θ at
their end), which does not depend on V_θ being right off the expert's state distribution.

The actuator history is part of the rollout state. For the reduced CoM model (``lnn_com``) the
dynamics predict the torso only; the joints then follow their targets with a first-order lag
(``joint_lag_s``), an approximation the full-state models do not need.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
import torch
from torch import Tensor

from pipeline.sim import go1_constants as go1
from pipeline.sim.state import com_state
from planners.components import (
    Actuator,
    DynamicsStep,
    ObsLayout,
    PolicyFn,
    RewardFn,
    StepBatch,
    TrackingReward,
    ValueFn,
    ZeroValue,
    base_from_com,
    fallen,
    noisy_policy_actions,
)
from planners.mppi import Rollout

InputKind = Literal["torque", "action", "com_context"]


def input_kind_of(variant: str) -> InputKind:
    """What the learned world feeds a dynamics variant as ``u``: its registered input
    (:func:`learners.registry.input_of`: ``"action"`` for the action-fed variants, which apply the shared PD
    law themselves at every sub-step), ``"com_context"`` for ``lnn_com``, else the actuator's torque."""
    from learners.registry import input_of

    if variant == "lnn_com":
        return "com_context"
    return input_of(variant)


Bootstrap = Literal["value", "policy", "policy_value"]

HISTORY = 3
"""Actuator-net history length (steps t, t−1, t−2), as in walk-these-ways."""


@dataclass(frozen=True)
class PDActuator:
    """The simulated actuator in closed form: ``clip(Kp·err − Kd·vel)`` on the newest step.

    Stands in for the learned actuator when none is loaded (the ground truth it imitates, up to
    the substep averaging); the law is the shared :class:`learners.models.actuator_law.PDActuatorLaw`
    (the one the action-fed models and the evaluation use) unless other gains are given.
    """

    kp: float = go1.KP
    kd: float = go1.KD

    def __call__(self, pos_err: Tensor, vel: Tensor) -> Tensor:
        """pos_err, vel: (S, history, 12) -> torque (S, 12)."""
        if self.kp == go1.KP and self.kd == go1.KD:
            return _shared_law().torque_from_error(pos_err[:, 0], vel[:, 0])
        limit = torch.as_tensor(go1.TORQUE_LIMITS, dtype=pos_err.dtype)
        tau = self.kp * pos_err[:, 0] - self.kd * vel[:, 0]
        return torch.maximum(torch.minimum(tau, limit), -limit)


@functools.lru_cache(maxsize=1)
def _shared_law() -> Any:
    """The project's PD actuator law (no passive terms: the planner's torque models were trained on
    MuJoCo's ``actuator_force``)."""
    from learners.models.actuator_law import PDActuatorLaw

    return PDActuatorLaw(passive=False)


@dataclass
class Root:
    """The planning instant, canonical frame, as float32 tensors (batch of one).

    Attributes:
        q, qd: Shape (1, 18), canonical state.
        command: Shape (1, 3), (vx, vy, wz).
        prev_action: Shape (1, 12), the action applied in the last step.
        err_hist, vel_hist: Shape (1, HISTORY − 1, 12), the actuator inputs of the last steps,
            newest first; ``None`` at an episode's first step, where the first step's inputs are
            repeated (as ``learners.heads.history_features`` does in training).
        phase: Shape (1,), gait clock.
    """

    q: Tensor
    qd: Tensor
    command: Tensor
    prev_action: Tensor
    err_hist: Tensor | None
    vel_hist: Tensor | None
    phase: Tensor

    @classmethod
    def from_numpy(
        cls,
        q: np.ndarray,
        qd: np.ndarray,
        command: np.ndarray,
        prev_action: np.ndarray | None = None,
        err_hist: np.ndarray | None = None,
        vel_hist: np.ndarray | None = None,
        phase: float = 0.0,
    ) -> Root:
        """Build from numpy: q, qd (18,), command (3,), prev_action (12,), hists (HISTORY − 1, 12) or None."""

        def t(x: np.ndarray | None, shape: tuple[int, ...]) -> Tensor:
            arr = np.zeros(shape) if x is None else np.asarray(x, dtype=np.float64).reshape(shape)
            return torch.as_tensor(arr, dtype=torch.float32)[None]

        fresh = err_hist is None or vel_hist is None

        return cls(
            q=t(q, (18,)),
            qd=t(qd, (18,)),
            command=t(command, (3,)),
            prev_action=t(prev_action, (12,)),
            err_hist=None if fresh else t(err_hist, (HISTORY - 1, 12)),
            vel_hist=None if fresh else t(vel_hist, (HISTORY - 1, 12)),
            phase=torch.tensor([phase], dtype=torch.float32),
        )


class LearnedWorld:
    """Rolls candidates out through the learned dreamer (implements :class:`planners.mppi.World`).

    Args:
        dynamics: the learned model (full state n_q = 18, or CoM n_q = 6 with ``input_kind``
            ``"com_context"``).
        actuator: learned actuator net; ``None`` uses :class:`PDActuator`.
        reward: r_θ; ``None`` uses :class:`TrackingReward`.
        value: V_θ; ``None`` uses zero.
        policy: π_θ for the warm-start rollouts; ``None`` disables them.
        input_kind: what the dynamics take as ``u``: actuator torques, raw actions, or the CoM
            context ``[joints, joint_vel, torque]`` (36).
        layout: observation layout for the policy.
        joint_lag_s: time constant of the joint lag used with the CoM model (s).
        termination_penalty: reward added once when a rollout is predicted to fall.
        bootstrap: terminal value: ``value`` V_θ(s_H); ``policy`` the discounted reward of
            ``bootstrap_steps`` steps of π_θ in the model; ``policy_value`` that plus γ^m V_θ.
        bootstrap_steps: m, the π_θ steps after the horizon (``policy`` / ``policy_value``).
        gamma: discount of the bootstrap's rewards (the planner's γ).
    """

    action_dim = go1.NUM_JOINTS

    def __init__(
        self,
        dynamics: DynamicsStep,
        actuator: Actuator | None = None,
        reward: RewardFn | None = None,
        value: ValueFn | None = None,
        policy: PolicyFn | None = None,
        input_kind: InputKind = "torque",
        layout: ObsLayout | None = None,
        joint_lag_s: float = 0.03,
        termination_penalty: float = -0.2,
        bootstrap: Bootstrap = "value",
        bootstrap_steps: int = 0,
        gamma: float = 0.99,
    ) -> None:
        layout = layout if layout is not None else ObsLayout()
        if bootstrap not in get_args(Bootstrap):
            raise ValueError(f"bootstrap must be one of {get_args(Bootstrap)}, got {bootstrap!r}")
        if bootstrap != "value" and (policy is None or bootstrap_steps < 1):
            raise ValueError(f"bootstrap {bootstrap!r} needs a policy and bootstrap_steps >= 1")
        self.bootstrap = bootstrap
        self.bootstrap_steps = bootstrap_steps if bootstrap != "value" else 0
        self.gamma = gamma
        self.dynamics = dynamics
        self.actuator: Actuator = actuator if actuator is not None else PDActuator()
        self.reward: RewardFn = reward if reward is not None else TrackingReward(ctrl_dt=layout.ctrl_dt)
        self.value: ValueFn = value if value is not None else ZeroValue()
        self.policy = policy
        self.input_kind = input_kind
        self.layout = layout
        self.com = input_kind == "com_context"
        if self.com and dynamics.n_q != 6:
            raise ValueError(f"com_context needs a CoM model (n_q 6), got n_q {dynamics.n_q}")
        if not self.com and dynamics.n_q != 18:
            raise ValueError(f"full-state planning needs n_q 18, got {dynamics.n_q}")
        self.lag = float(1.0 - np.exp(-layout.ctrl_dt / joint_lag_s))
        self.termination_penalty = termination_penalty
        self._nominal = torch.as_tensor(go1.NOMINAL_JOINTS, dtype=torch.float32)
        self._lower = torch.as_tensor(go1.JOINT_LOWER, dtype=torch.float32)
        self._upper = torch.as_tensor(go1.JOINT_UPPER, dtype=torch.float32)

    # ------------------------------------------------------------------ state

    def _model_state(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor]:
        """Full canonical (S, 18) -> the model's coordinates (S, n_q)."""
        if not self.com:
            return q, qd
        x = torch.as_tensor(com_state(q.double().numpy(), qd.double().numpy()), dtype=q.dtype)
        return x[:, :6], x[:, 6:]

    def _full_state(self, mq: Tensor, mqd: Tensor, joints: Tensor, joint_vel: Tensor) -> tuple[Tensor, Tensor]:
        """The model's coordinates -> full canonical (S, 18)."""
        if not self.com:
            return mq, mqd
        base_q, base_qd = base_from_com(mq, mqd)
        return torch.cat([base_q, joints], 1), torch.cat([base_qd, joint_vel], 1)

    # ------------------------------------------------------------------ rollout

    def _simulate(
        self, root: Root, num: int, horizon: int, act: Callable[[int, Callable[[int], Tensor]], Tensor]
    ) -> Rollout:
        """Roll ``num`` copies of ``root`` forward ``horizon`` steps (then the bootstrap's π_θ steps).

        ``act(k, obs_of) -> actions (S, 12)`` chooses step k's actions; ``obs_of(p)`` builds the
        policy observation (p, obs_dim) of the first ``p`` rows on demand.
        """
        q, qd = root.q.expand(num, -1), root.qd.expand(num, -1)
        mq, mqd = self._model_state(root.q, root.qd)
        mq, mqd = mq.expand(num, -1), mqd.expand(num, -1)
        command = root.command.expand(num, -1)
        prev_action = root.prev_action.expand(num, -1)
        err_past = vel_past = None
        if root.err_hist is not None and root.vel_hist is not None:
            err_past, vel_past = root.err_hist.expand(num, -1, -1), root.vel_hist.expand(num, -1, -1)
        phase = root.phase.expand(num)
        alive = torch.ones(num, dtype=torch.bool)
        actions, rewards, xyz, states = [], [], [q[:, :3]], []
        tail = torch.zeros(num)
        window = horizon + self.bootstrap_steps
        fall_step = torch.full((num,), window, dtype=torch.long)  # issue 22: the fall-aware objective
        for k in range(window):
            def obs_of(
                p: int, q: Tensor = q, qd: Tensor = qd, prev: Tensor = prev_action, ph: Tensor = phase
            ) -> Tensor:
                return self.layout.build(q[:p], qd[:p], prev[:p], command[:p], ph[:p])

            if k < horizon:
                a = act(k, obs_of)
            else:  # the bootstrap: π_θ, noiseless, in the model
                assert self.policy is not None
                a = self.policy(obs_of(num)).to(torch.float32).clamp(-go1.ACTION_CLIP, go1.ACTION_CLIP)
            joints, joint_vel = q[:, 6:], qd[:, 6:]
            target = torch.maximum(torch.minimum(self._nominal + go1.ACTION_SCALE * a, self._upper), self._lower)
            if err_past is None or vel_past is None:  # first step of an episode: repeat it
                err = (target - joints)[:, None].expand(-1, HISTORY, -1)
                vel = joint_vel[:, None].expand(-1, HISTORY, -1)
            else:
                err = torch.cat([(target - joints)[:, None], err_past], 1)
                vel = torch.cat([joint_vel[:, None], vel_past], 1)
            tau = self.actuator(err, vel)
            if self.input_kind == "torque":
                u = tau
            elif self.input_kind == "action":
                u = a
            else:
                u = torch.cat([joints, joint_vel, tau], 1)
            mq, mqd = self.dynamics.step(mq, mqd, u)
            if self.com:
                new_joints = joints + self.lag * (target - joints)
                joint_vel = (new_joints - joints) / self.layout.ctrl_dt
                joints = new_joints
            q_next, qd_next = self._full_state(mq, mqd, joints, joint_vel)
            r = self.reward(StepBatch(q, qd, a, command, prev_action, phase, q_next, qd_next))
            q, qd = q_next, qd_next
            fell = fallen(q) & alive
            fall_step = torch.where(fell, torch.full_like(fall_step, k), fall_step)
            r = torch.where(alive, r, torch.zeros_like(r)) + self.termination_penalty * fell
            alive = alive & ~fell
            err_past, vel_past = err[:, : HISTORY - 1], vel[:, : HISTORY - 1]
            prev_action = a
            phase = self.layout.advance_phase(phase)
            if k < horizon:
                actions.append(a)
                rewards.append(r)
                xyz.append(q[:, :3])
                states.append(torch.cat([q, qd], 1))
            else:
                tail = tail + self.gamma ** (k - horizon) * r
        if self.bootstrap == "policy":
            value = tail
        else:
            v = torch.where(alive, self.value(q, qd, command, prev_action, phase), torch.zeros(num))
            value = tail + self.gamma**self.bootstrap_steps * v
        return Rollout(
            actions=torch.stack(actions, 1),
            rewards=torch.stack(rewards, 1),
            terminal_value=value,
            base_xyz=torch.stack(xyz, 1),
            states=torch.stack(states, 1),
            fall_step=fall_step,
            window=window,
        )

    @torch.no_grad()
    def rollout(self, root: Root, actions: Tensor) -> Rollout:
        """Open-loop rollouts of ``actions`` (S, H, 12) from ``root``."""
        return self._simulate(root, actions.shape[0], actions.shape[1], lambda k, _obs_of: actions[:, k])

    def _policy_actions(
        self, obs: Tensor, noise_std: float, generator: torch.Generator, bounds: tuple[float, float]
    ) -> Tensor:
        """:func:`noisy_policy_actions` of the world's policy. (P, obs_dim) -> (P, 12)."""
        assert self.policy is not None
        return noisy_policy_actions(self.policy, obs, noise_std, generator, bounds)

    @torch.no_grad()
    def policy_rollout(
        self,
        root: Root,
        num: int,
        horizon: int,
        noise_std: float,
        generator: torch.Generator,
        bounds: tuple[float, float] = (-go1.ACTION_CLIP, go1.ACTION_CLIP),
    ) -> Rollout | None:
        """``num`` closed-loop rollouts of the policy on predicted observations, plus noise."""
        if self.policy is None:
            return None
        return self._simulate(root, num, horizon, lambda _k, obs_of: self._policy_actions(
            obs_of(num), noise_std, generator, bounds))
