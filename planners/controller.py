"""One robot's controller: state estimate -> planning root -> MPPI (or the expert) -> action.

:class:`Controller` owns the actuator history of the real robot (the position errors and joint
velocities of the last steps, which the learned actuator needs inside rollouts), builds the root
state each step from the estimator (or, ``privileged``, from the simulator's true state in the
heading frame) and times the ``plan()`` call.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pipeline.errors import UserError
from pipeline.sim import go1_constants as go1
from pipeline.sim.config import ObsConfig, RewardScales
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.frames import canonicalize as canonical_transitions
from planners.adapters import (
    DreamerPolicy,
    DreamerReward,
    DreamerValue,
    EstimatorAdapter,
    ExpertAdapter,
    TrotPolicy,
)
from planners.components import KeepOut, KeepOutReward, ObsLayout, PolicyFn, RewardFn, TrackingReward
from planners.loading import DYNAMICS, Components
from planners.mppi import MPPI, MPPIConfig, PlanResult
from planners.oracle import MujocoWorld, OracleRoot
from planners.world import HISTORY, Bootstrap, LearnedWorld, Root, input_kind_of

_EXTRAS_BY_PREFERENCE: tuple[dict[str, bool], ...] = (
    {}, {"base_ang_vel": True}, {"gait_phase": True}, {"base_ang_vel": True, "gait_phase": True},
    {"base_lin_vel": True}, {"base_ang_vel": True, "base_lin_vel": True}, {"base_lin_vel": True, "gait_phase": True},
    {"base_ang_vel": True, "base_lin_vel": True, "gait_phase": True},
)


def obs_config_of_width(n_obs: int) -> ObsConfig:
    """The observation config whose width is ``n_obs`` (IMU extras preferred over privileged ones)."""
    for extras in _EXTRAS_BY_PREFERENCE:
        cfg = ObsConfig(**extras)
        if cfg.dim == n_obs:
            return cfg
    raise ValueError(f"no observation config is {n_obs} columns wide")


def obs_config_for(comps: Components) -> ObsConfig:
    """The env's observation: the expert's if loaded; else the one the learned heads were trained on
    (the widest of the dreamer's and the estimator's inputs, which the archive's collectors produced);
    else with the gait clock, so the scripted trot can warm-start."""
    if comps.expert is not None:
        return comps.expert.obs_config
    widths = [int(m.cfg.n_obs) for m in (comps.dreamer, comps.estimator)
              if m is not None and hasattr(getattr(m, "cfg", None), "n_obs")]
    if widths:
        return obs_config_of_width(max(widths))
    return ObsConfig(gait_phase=True)


def expert_reward_scales(comps: Components) -> RewardScales:
    """The reward scales the loaded expert was trained with (from its manifest), else the expert
    task's defaults (``learners.ppo.config.expert_rewards``: tracking 2.0 / 1.0, σ 0.15)."""
    from learners.ppo.config import expert_rewards

    manifest = getattr(comps.expert, "manifest", None)
    rewards = getattr(manifest, "config", {}).get("rewards") if manifest is not None else None
    if not isinstance(rewards, dict):
        return expert_rewards()
    names = set(RewardScales.__dataclass_fields__)
    return RewardScales(**{k: v for k, v in rewards.items() if k in names})


def warm_policy(comps: Components) -> tuple[PolicyFn, str]:
    """The warm-start policy: dreamer π_θ, else the expert, else the scripted trot."""
    if comps.dreamer is not None:
        return DreamerPolicy(comps.dreamer), "dreamer"
    if comps.expert is not None:
        return ExpertAdapter(comps.expert), "expert"
    return TrotPolicy(), "trot"


def true_canonical(qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The simulator's state in its own heading frame: (q (18,), qd (18,), origin (x, y, yaw))."""
    c = canonical_transitions(qpos[None], qvel[None], qpos[None], qvel[None])
    return c.q[0], c.qd[0], c.origin[0]


@dataclass
class StepInfo:
    """What one control step of the controller produced.

    Attributes:
        action: Shape (12,).
        plan: the planner's result (None for the expert).
        plan_s: seconds spent in ``plan()`` (or the expert's forward pass), wall clock.
        plan_cpu_s: the same in this process's CPU time (all threads: what the plan costs without contention).
        control_s: seconds for the whole step (estimation, root, plan).
        origin: (x, y, yaw) of the true heading frame the plan is expressed in.
    """

    action: np.ndarray
    plan: PlanResult | None
    plan_s: float
    control_s: float
    plan_cpu_s: float
    origin: np.ndarray


class Controller:
    """Closed-loop controller of env ``index`` (default 0) of ``env``.

    Args:
        variant: dynamics variant, ``"expert"`` (the PPO policy alone), ``"policy"`` (the cloned
            π_θ alone: what the planner warm-starts from) or ``"oracle"``.
        comps: loaded models.
        mppi: planner config (ignored for the expert); its ``terminal_value`` / ``value_steps`` choose the
            world's terminal value (V_θ, a π_θ rollout in the learned model, the expert in MuJoCo, none).
        env: the environment (its ``obs`` config must be :func:`obs_config_for`).
        privileged: plan from the true state instead of the estimator's.
        index: which robot of ``env`` this controller drives (one controller per robot).
        keepout: a keep-out disc whose cost every planned step pays (:class:`KeepOutReward`, in the
            root's heading frame, set before each plan); ignored by ``expert`` and ``policy``.
    """

    def __init__(self, variant: str, comps: Components, mppi: MPPIConfig, env: Go1BatchEnv,
                 privileged: bool = False, index: int = 0, keepout: KeepOut | None = None) -> None:
        if not 0 <= index < env.num_envs:
            raise ValueError(f"index {index} is not a robot of an env with {env.num_envs}")
        self.variant, self.comps, self.env, self.index = variant, comps, env, index
        self.layout = ObsLayout(env.cfg.obs, env.ctrl_dt)
        self.policy, self.policy_name = warm_policy(comps)
        self.privileged = privileged or comps.estimator is None or variant in ("oracle", "policy")
        self.estimator = None if self.privileged else EstimatorAdapter(comps.estimator)
        self.world: Any = None
        self.planner: MPPI | None = None
        self.terminal = mppi.resolved_terminal(oracle=variant == "oracle")
        self.reward_kind = mppi.reward
        self.keepout = keepout
        if variant in DYNAMICS:
            if self.terminal == "oracle-rollout":
                raise UserError("--terminal-value oracle-rollout simulates MuJoCo: only for the oracle controller")
            bootstrap: Bootstrap = "policy_value" if self.terminal == "model-rollout" else "value"
            value = DreamerValue(comps.dreamer) if comps.dreamer is not None and self.terminal != "none" else None
            self.world = LearnedWorld(
                comps.dynamics,  # type: ignore[arg-type]
                actuator=comps.actuator,  # type: ignore[arg-type]
                reward=self._with_keepout(
                    DreamerReward(comps.dreamer) if comps.dreamer is not None and mppi.reward == "learned"
                    else TrackingReward(scales=expert_reward_scales(comps), ctrl_dt=env.ctrl_dt)),
                value=value,
                policy=self.policy,
                input_kind=input_kind_of(variant),
                layout=self.layout,
                bootstrap=bootstrap,
                bootstrap_steps=mppi.value_steps if bootstrap == "policy_value" else 0,
                gamma=mppi.gamma,
            )
        elif variant == "oracle":
            if self.terminal in ("learned", "model-rollout"):
                raise UserError(f"--terminal-value {self.terminal} needs a learned model; the oracle takes "
                                "none or oracle-rollout")
            self.world = MujocoWorld(
                env.models[index], env.substeps, policy=self.policy, layout=self.layout,
                reward=self._with_keepout(TrackingReward(scales=expert_reward_scales(comps), ctrl_dt=env.ctrl_dt)),
                max_tilt=env.cfg.max_tilt, min_height=env.cfg.min_height,
                value_policy=ExpertAdapter(comps.expert) if comps.expert is not None else self.policy,
                value_steps=mppi.value_steps if self.terminal == "oracle-rollout" else 0,
                gamma=mppi.gamma,
            )
        elif variant not in ("expert", "policy"):
            raise ValueError(f"unknown variant {variant!r}")
        if self.world is not None:
            self.planner = MPPI(self.world, mppi)
        self.reset()

    def describe(self) -> dict[str, str]:
        """Which model filled each role (for the evaluation record)."""
        c = self.comps
        return {
            "dynamics": "mujoco" if self.variant == "oracle" else c.origin.get("dynamics", "none"),
            "actuator": c.origin.get("actuator", "none") if c.actuator is not None else "pd (closed form)",
            "reward": c.origin.get("dreamer", "") if c.dreamer is not None and self.reward_kind == "learned"
            else "tracking (closed form)",
            "value": self.terminal if self.terminal not in ("learned",) else (
                c.origin.get("dreamer", "") if c.dreamer is not None else "zero"),
            "warm_policy": self.policy_name,
            "state": "privileged" if self.privileged else f"estimator {c.origin.get('estimator', '')}",
        }

    def reset(self) -> None:
        """New episode: forget the plan and the actuator history."""
        self.err_hist: np.ndarray | None = None
        self.vel_hist: np.ndarray | None = None
        if self.planner is not None:
            self.planner.reset()

    def set_keepout(self, disc: KeepOut) -> None:
        """Move the keep-out disc (a controller built with ``keepout`` only; e.g. after a reset)."""
        if self.keepout is None:
            raise ValueError("set_keepout needs a controller built with a keep-out disc")
        self.keepout = disc
        if self.world is not None and isinstance(self.world.reward, KeepOutReward):
            self.world.reward.disc = disc

    def _with_keepout(self, reward: RewardFn) -> RewardFn:
        """``reward``, with the keep-out disc's cost when one is set."""
        return reward if self.keepout is None else KeepOutReward(reward, self.keepout)

    def close(self) -> None:
        if isinstance(self.world, MujocoWorld):
            self.world.close()

    @torch.no_grad()
    def act(self, trace: bool = False) -> StepInfo:
        """Plan for the env's current state; call :meth:`observe` after stepping the env."""
        env, i = self.env, self.index
        t0 = time.perf_counter()
        obs = env.obs[i]
        q_true, qd_true, origin = true_canonical(env.qpos[i], env.qvel[i])
        if self.variant in ("expert", "policy"):
            t1, c1 = time.perf_counter(), time.process_time()
            action = self.policy(torch.as_tensor(obs, dtype=torch.float32)[None])[0].double().numpy()
            t2, c2 = time.perf_counter(), time.process_time()
            return StepInfo(action, None, t2 - t1, t2 - t0, c2 - c1, origin)
        assert self.planner is not None
        if self.variant == "oracle":
            root: Any = OracleRoot.capture(env.models[i], env.datas[i], env.command[i], env.action[i],
                                           float(env.phase[i]))
        else:
            q, qd = (q_true, qd_true) if self.estimator is None else self.estimator(obs)
            root = Root.from_numpy(q, qd, env.command[i], env.action[i], self.err_hist, self.vel_hist,
                                   float(env.phase[i]))
        if self.keepout is not None and isinstance(self.world.reward, KeepOutReward):
            self.world.reward.center = self.keepout.in_heading_frame(origin)
        t1, c1 = time.perf_counter(), time.process_time()
        plan = self.planner.plan(root, trace=trace)
        t2, c2 = time.perf_counter(), time.process_time()
        return StepInfo(plan.action, plan, t2 - t1, t2 - t0, c2 - c1, origin)

    def observe(self, qpos: np.ndarray, qvel: np.ndarray, action: np.ndarray) -> None:
        """Record the actuator inputs of the step just taken from state (qpos (19,), qvel (18,))."""
        target = np.clip(go1.NOMINAL_JOINTS + go1.ACTION_SCALE * np.clip(action, -go1.ACTION_CLIP, go1.ACTION_CLIP),
                         go1.JOINT_LOWER, go1.JOINT_UPPER)
        err, vel = target - qpos[7:], qvel[6:]
        if self.err_hist is None or self.vel_hist is None:
            self.err_hist = np.repeat(err[None], HISTORY - 1, 0)
            self.vel_hist = np.repeat(vel[None], HISTORY - 1, 0)
        else:
            self.err_hist = np.concatenate([err[None], self.err_hist[:-1]], 0)
            self.vel_hist = np.concatenate([vel[None], self.vel_hist[:-1]], 0)
