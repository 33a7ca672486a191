"""The MuJoCo oracle: rollouts match the env's own physics, and planning beats random actions."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.frames import heading_origin, to_heading_frame
from pipeline.sim.state import mujoco_to_generalized
from planners.mppi import MPPI, MPPIConfig
from planners.oracle import MujocoWorld, OracleRoot

COMMAND = np.array([0.5, 0.0, 0.0])


def make_env(seed: int = 0) -> Go1BatchEnv:
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=seed, commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
    env.reset()
    env.set_commands(COMMAND)
    env.obs[:, COMMAND_SLICE] = COMMAND
    return env


def root_of(env: Go1BatchEnv) -> OracleRoot:
    return OracleRoot.capture(env.models[0], env.datas[0], env.command[0], env.action[0])


def test_rollout_reproduces_the_env_step() -> None:
    """The oracle's rollout of 3 actions gives the env's own next states, every one of the 36 entries
    (q, qd in the root's heading frame) of every step, and the env's base path."""
    env = make_env()
    world = MujocoWorld(env.models[0], env.substeps)
    actions = np.random.default_rng(0).normal(0, 0.5, (3, 12))
    root = root_of(env)
    q0, _ = mujoco_to_generalized(env.datas[0].qpos.copy(), np.zeros(18))
    predicted = world.rollout(root, torch.as_tensor(actions, dtype=torch.float32)[None])
    outs = [env.step(a[None]) for a in actions]
    world.close()
    q, qd = mujoco_to_generalized(np.stack([o.next_qpos[0] for o in outs]), np.stack([o.next_qvel[0] for o in outs]))
    q, qd, _ = to_heading_frame(q, qd, heading_origin(q0))
    expected = np.concatenate([q, qd], -1)  # (3, 36)
    assert predicted.states.shape == (1, 3, 36) and predicted.base_xyz.shape == (1, 4, 3)
    np.testing.assert_allclose(predicted.states[0].numpy(), expected, atol=2e-5, rtol=1e-5)  # float32 round trip
    np.testing.assert_allclose(predicted.base_xyz[0, 1:].numpy(), q[:, :3], atol=2e-5)
    assert predicted.rewards.shape == (1, 3)


def closed_loop_return(env: Go1BatchEnv, act: object, steps: int) -> tuple[float, bool]:
    total, fell = 0.0, False
    for _ in range(steps):
        out = env.step(act()[None])  # type: ignore[operator]
        total += float(out.reward[0])
        fell |= bool(out.terminated[0])
    return total, fell


def test_oracle_improves_on_random_actions() -> None:
    steps = 15
    env = make_env()
    world = MujocoWorld(env.models[0], env.substeps)
    planner = MPPI(world, MPPIConfig.preset("test", policy_trajectories=0, samples=24, iterations=2, elites=6))
    planned, planned_fell = closed_loop_return(env, lambda: planner.plan(root_of(env)).action, steps)
    world.close()
    env = make_env()
    rng = np.random.default_rng(1)
    randoms, _ = closed_loop_return(env, lambda: rng.normal(0.0, 1.0, 12), steps)
    assert not planned_fell
    assert planned > randoms + 0.1, (planned, randoms)
