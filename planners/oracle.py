"""The oracle: the same MPPI with MuJoCo itself as the model — the upper bound of any learned one.

Candidates are simulated with ``mujoco.rollout`` from the *true* current physics state (full
physics state vector), holding each action's joint targets for the env's ``substeps`` physics
steps. The reward is :class:`planners.components.TrackingReward` (the env's state terms; the
controller passes the expert's training scales) on the simulated states, with the same fall penalty
as the learned world. The terminal value is none, or (``value_steps`` N > 0, ``oracle-rollout``) the
discounted reward of ``value_policy`` (the expert, or π) rolled out N more steps closed loop in MuJoCo
from each candidate's end: the upper bound of any learned value. A candidate falls by the env's own test
(:func:`pipeline.sim.env.fall_mask`: the trunk touch sensor, which ``mujoco.rollout`` returns, tilt
and height).
Predicted paths are returned in the heading frame of the planning instant, like the learned world.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout
from torch import Tensor

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import fall_mask
from pipeline.sim.frames import heading_origin, to_heading_frame
from pipeline.sim.scene import trunk_touch_address
from pipeline.sim.state import mujoco_to_generalized
from planners.components import (
    ObsLayout,
    PolicyFn,
    RewardFn,
    StepBatch,
    TrackingReward,
    noisy_policy_actions,
    tilt_of,
)
from planners.mppi import Rollout

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass
class OracleRoot:
    """The true state at the planning instant.

    Attributes:
        state: Shape (nstate,), MuJoCo full physics state (``mj_getState``, FULLPHYSICS).
        command: Shape (3,), (vx, vy, wz).
        prev_action: Shape (12,), last applied action.
        phase: gait clock in [0, 1).
    """

    state: np.ndarray
    command: np.ndarray
    prev_action: np.ndarray
    phase: float = 0.0

    @classmethod
    def capture(
        cls,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        command: np.ndarray,
        prev_action: np.ndarray,
        phase: float = 0.0,
    ) -> OracleRoot:
        """Snapshot ``data``'s physics state."""
        state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
        mujoco.mj_getState(model, data, state, STATE_SPEC)
        return cls(state, np.asarray(command, dtype=np.float64), np.asarray(prev_action, dtype=np.float64), phase)


class MujocoWorld:
    """Implements :class:`planners.mppi.World` by simulating candidates in MuJoCo.

    Args:
        model: the env's model (PD position actuators; ``ctrl`` = joint targets).
        substeps: physics steps per control step.
        reward: reward on simulated canonical states; default :class:`TrackingReward`.
        policy: policy for warm-start rollouts (stepped closed loop in MuJoCo); ``None``: none.
        layout: observation layout of the policy.
        nthread: threads of ``mujoco.rollout`` (1 keeps to one core).
        termination_penalty: reward added once when a candidate falls.
        max_tilt, min_height: the env's fall thresholds (``EnvConfig``).
        value_policy: the policy of the ``oracle-rollout`` terminal value (default ``policy``).
        value_steps: N, its closed-loop steps after the horizon; 0: no terminal value.
        gamma: discount of the terminal value's rewards (the planner's γ).
    """

    action_dim = go1.NUM_JOINTS

    def __init__(
        self,
        model: mujoco.MjModel,
        substeps: int,
        reward: RewardFn | None = None,
        policy: PolicyFn | None = None,
        layout: ObsLayout | None = None,
        nthread: int = 1,
        termination_penalty: float = -0.2,
        max_tilt: float = EnvConfig.max_tilt,
        min_height: float = EnvConfig.min_height,
        value_policy: PolicyFn | None = None,
        value_steps: int = 0,
        gamma: float = 0.99,
    ) -> None:
        if value_steps < 0:
            raise ValueError(f"value_steps must be >= 0, got {value_steps}")
        self.value_policy = value_policy if value_policy is not None else policy
        if value_steps and self.value_policy is None:
            raise ValueError("the oracle-rollout terminal value needs a policy")
        self.value_steps, self.gamma = value_steps, gamma
        self.layout = layout = layout if layout is not None else ObsLayout()
        self.max_tilt, self.min_height = max_tilt, min_height
        self._touch = trunk_touch_address(model)
        self.model = model
        self.substeps = substeps
        self.reward: RewardFn = reward if reward is not None else TrackingReward(ctrl_dt=layout.ctrl_dt)
        self.policy = policy
        self.nthread = max(1, nthread)
        self.datas = [mujoco.MjData(model) for _ in range(self.nthread)]
        self.runner = mj_rollout.Rollout(nthread=self.nthread)
        self.termination_penalty = termination_penalty
        self.nq, self.nv = model.nq, model.nv

    def close(self) -> None:
        """Stop the rollout thread pool."""
        self.runner.close()

    # ------------------------------------------------------------------ helpers

    def _targets(self, actions: np.ndarray) -> np.ndarray:
        """Actions (..., 12) -> joint targets (..., 12), as ``Go1BatchEnv.action_to_target``."""
        a = np.clip(actions, -go1.ACTION_CLIP, go1.ACTION_CLIP)
        return np.clip(go1.NOMINAL_JOINTS + go1.ACTION_SCALE * a, go1.JOINT_LOWER, go1.JOINT_UPPER)

    def _simulate(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """states (S, nstate), actions (S, H, 12) -> (states after each control step (S, H, nstate),
        the largest trunk contact force of each control step (S, H), as the env measures it)."""
        s, h = actions.shape[:2]
        control = np.repeat(self._targets(actions), self.substeps, axis=1)  # (S, H*substeps, 12)
        out, sensors = self.runner.rollout(self.model, self.datas, states, control)
        trunk = sensors[:, :, self._touch].reshape(s, h, self.substeps).max(-1)
        return out[:, self.substeps - 1 :: self.substeps], trunk

    def _canonical(self, root: OracleRoot, states: np.ndarray) -> tuple[Tensor, Tensor]:
        """Full physics states (..., nstate) -> canonical (q, qd) tensors (..., 18) of the root's frame."""
        qpos0 = root.state[1 : 1 + self.nq]
        q0, _ = mujoco_to_generalized(qpos0, np.zeros(self.nv))
        qpos, qvel = states[..., 1 : 1 + self.nq], states[..., 1 + self.nq : 1 + self.nq + self.nv]
        q, qd = mujoco_to_generalized(qpos, qvel)
        q, qd, _ = to_heading_frame(q, qd, heading_origin(q0))
        return torch.as_tensor(q, dtype=torch.float32), torch.as_tensor(qd, dtype=torch.float32)

    def _policy_steps(self, root: OracleRoot, states: np.ndarray, prev: Tensor, phase: Tensor, steps: int,
                      policy: PolicyFn, noise_std: float = 0.0, generator: torch.Generator | None = None,
                      bounds: tuple[float, float] = (-go1.ACTION_CLIP, go1.ACTION_CLIP),
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``steps`` closed-loop steps of ``policy`` from states (S, nstate), previous actions (S, 12) and
        gait clocks (S,), all S at once (one ``mujoco.rollout`` call per step) -> (actions (S, steps, 12),
        states (S, steps, nstate), trunk forces (S, steps))."""
        num = states.shape[0]
        command = torch.as_tensor(root.command, dtype=torch.float32).expand(num, 3)
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        actions, out, trunk = [], [], []
        for _ in range(steps):
            q, qd = self._canonical(root, states)
            a = noisy_policy_actions(policy, self.layout.build(q, qd, prev, command, phase), noise_std, gen, bounds)
            nxt, force = self._simulate(states, a.double().numpy()[:, None])
            states = nxt[:, 0]
            actions.append(a.double().numpy())
            out.append(states)
            trunk.append(force[:, 0])
            prev, phase = a, self.layout.advance_phase(phase)
        if not actions:
            return (np.zeros((num, 0, 12)), np.zeros((num, 0, states.shape[-1])), np.zeros((num, 0)))
        return np.stack(actions, 1), np.stack(out, 1), np.stack(trunk, 1)

    def _with_value(self, root: OracleRoot, actions: np.ndarray, states: np.ndarray, trunk: np.ndarray) -> Rollout:
        """Score the H simulated steps of (S, H, ·) and append the terminal value's policy rollout (if any)."""
        h = actions.shape[1]
        if self.value_steps == 0:
            return self._score(root, actions, states, trunk)
        assert self.value_policy is not None
        num = actions.shape[0]
        phase = torch.remainder(torch.full((num,), float(root.phase)) + h * self.layout.ctrl_dt
                                / self.layout.obs.gait_period_s, 1.0)
        prev = torch.as_tensor(actions[:, -1], dtype=torch.float32)
        ta, ts, tt = self._policy_steps(root, states[:, -1], prev, phase, self.value_steps, self.value_policy)
        full = self._score(root, np.concatenate([actions, ta], 1), np.concatenate([states, ts], 1),
                           np.concatenate([trunk, tt], 1))
        discount = self.gamma ** torch.arange(self.value_steps, dtype=full.rewards.dtype)
        return Rollout(
            actions=full.actions[:, :h],
            rewards=full.rewards[:, :h],
            terminal_value=(full.rewards[:, h:] * discount).sum(1),
            base_xyz=None if full.base_xyz is None else full.base_xyz[:, : h + 1],
            states=None if full.states is None else full.states[:, :h],
            fall_step=full.fall_step,
            window=full.window,
        )

    def _score(self, root: OracleRoot, actions: np.ndarray, states: np.ndarray, trunk: np.ndarray) -> Rollout:
        """Rewards of simulated states (S, H, nstate) after ``actions`` (S, H, 12), trunk forces (S, H)."""
        s, h, _ = actions.shape
        q, qd = self._canonical(root, states)  # (S, H, 18)
        q0, qd0 = self._canonical(root, root.state[None])
        a = torch.as_tensor(actions, dtype=torch.float32)
        command = torch.as_tensor(root.command, dtype=torch.float32).expand(s * h, 3)
        q_start = torch.cat([q0.expand(s, 18)[:, None], q[:, :-1]], 1)
        qd_start = torch.cat([qd0.expand(s, 18)[:, None], qd[:, :-1]], 1)
        prev0 = torch.as_tensor(root.prev_action, dtype=torch.float32).expand(s, 12)[:, None]
        prev = torch.cat([prev0, a[:, :-1]], 1)
        period = self.layout.obs.gait_period_s
        phase = torch.remainder(root.phase + torch.arange(h, dtype=torch.float32) * self.layout.ctrl_dt / period, 1.0)
        flat = (s * h, 18)
        step = StepBatch(q=q_start.reshape(flat), qd=qd_start.reshape(flat), action=a.reshape(s * h, 12),
                         command=command, prev_action=prev.reshape(s * h, 12), phase=phase.expand(s, h).reshape(-1),
                         q_next=q.reshape(flat), qd_next=qd.reshape(flat))
        r = self.reward(step).reshape(s, h)
        down = torch.as_tensor(fall_mask(trunk, tilt_of(q).numpy(), q[..., 2].numpy(), self.max_tilt,
                                         self.min_height))
        first = down & (torch.cumsum(down.int(), 1) == 1)
        alive_before = torch.cumsum(down.int(), 1) - down.int() == 0
        rewards = torch.where(alive_before & ~down, r, torch.zeros_like(r)) + self.termination_penalty * first
        xyz = torch.cat([q0[:, :3].expand(s, 3)[:, None], q[:, :, :3]], 1)
        any_down = down.any(1)
        fall_step = torch.where(any_down, down.int().argmax(1), torch.full((s,), h)).long()
        return Rollout(
            actions=a,
            rewards=rewards,
            terminal_value=torch.zeros(s),
            base_xyz=xyz,
            states=torch.cat([q, qd], -1),
            fall_step=fall_step,
            window=h,
        )

    # ------------------------------------------------------------------ World

    @torch.no_grad()
    def rollout(self, root: OracleRoot, actions: Tensor) -> Rollout:
        """Simulate ``actions`` (S, H, 12) from the true state (then the terminal value's rollout)."""
        acts = actions.double().numpy()
        states = np.repeat(root.state[None], acts.shape[0], axis=0)
        return self._with_value(root, acts, *self._simulate(states, acts))

    @torch.no_grad()
    def policy_rollout(
        self,
        root: OracleRoot,
        num: int,
        horizon: int,
        noise_std: float,
        generator: torch.Generator,
        bounds: tuple[float, float] = (-go1.ACTION_CLIP, go1.ACTION_CLIP),
    ) -> Rollout | None:
        """Closed-loop policy rollouts in MuJoCo (one ``mujoco.rollout`` call per control step)."""
        if self.policy is None:
            return None
        states = np.repeat(root.state[None], num, axis=0)
        prev = torch.as_tensor(root.prev_action, dtype=torch.float32).expand(num, 12)
        phase = torch.full((num,), float(root.phase))
        acts, out, trunk = self._policy_steps(root, states, prev, phase, horizon, self.policy, noise_std, generator,
                                              bounds)
        return self._with_value(root, acts, out, trunk)
