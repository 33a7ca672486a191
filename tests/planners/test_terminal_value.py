"""Terminal values: ``model-rollout`` with MuJoCo as the model equals the oracle's ``oracle-rollout``;
the oracle-rollout value is the policy's own continuation in MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from planners.adapters import ExpertAdapter
from planners.components import ObsLayout, TrackingReward
from planners.controller import true_canonical
from planners.loading import LocalSource, load_expert
from planners.mppi import discounted_returns
from planners.mujoco_model import MujocoDynamics
from planners.oracle import MujocoWorld, OracleRoot
from planners.world import LearnedWorld, Root

COMMAND = np.array([0.5, 0.0, 0.0])


@pytest.fixture(scope="module")
def walking(tmp_path_factory: pytest.TempPathFactory) -> tuple[Go1BatchEnv, ExpertAdapter]:
    """The shipped expert, after 0.4 s of walking from a reset."""
    expert, _ = load_expert(LocalSource(tmp_path_factory.mktemp("none")))
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=3, obs=expert.obs_config,
                                commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
    env.reset()
    policy = ExpertAdapter(expert)
    for _ in range(20):
        env.set_commands(COMMAND)
        env.obs[:, COMMAND_SLICE] = COMMAND
        env.step(policy(torch.as_tensor(env.obs, dtype=torch.float32)).detach().double().numpy())
    return env, policy


def test_model_rollout_with_mujoco_as_the_model_equals_oracle_rollout(walking) -> None:  # type: ignore[no-untyped-def]
    env, policy = walking
    layout = ObsLayout(env.cfg.obs, env.ctrl_dt)
    reward = TrackingReward(ctrl_dt=env.ctrl_dt)
    n, h = 12, 3
    oracle = MujocoWorld(env.models[0], env.substeps, reward=reward, policy=policy, layout=layout,
                         value_policy=policy, value_steps=n, gamma=0.99)
    model = MujocoDynamics(env.models[0], env.substeps)
    learned = LearnedWorld(model, reward=reward, value=None, policy=policy, input_kind="action", layout=layout,
                           bootstrap="policy_value", bootstrap_steps=n, gamma=0.99)
    q, qd, _ = true_canonical(env.qpos[0], env.qvel[0])
    phase = float(env.phase[0])
    o_root = OracleRoot.capture(env.models[0], env.datas[0], COMMAND, env.action[0], phase)
    l_root = Root.from_numpy(q, qd, COMMAND, env.action[0], phase=phase)
    pi = policy(torch.as_tensor(env.obs, dtype=torch.float32))[0].detach()
    actions = (pi + torch.randn(4, h, 12, generator=torch.Generator().manual_seed(0)) * 0.2).clamp(-4, 4)
    a, b = oracle.rollout(o_root, actions), learned.rollout(l_root, actions)
    oracle.close()
    model.close()
    torch.testing.assert_close(b.rewards, a.rewards, atol=2e-4, rtol=1e-3)
    torch.testing.assert_close(b.terminal_value, a.terminal_value, atol=2e-3, rtol=2e-3)
    assert bool((a.terminal_value > 0).all())  # the tail is N rewarded steps, not a zero
    assert a.fall_step.tolist() == b.fall_step.tolist() == [h + n] * 4
    torch.testing.assert_close(discounted_returns(b.rewards, b.terminal_value, 0.99),
                               discounted_returns(a.rewards, a.terminal_value, 0.99), atol=3e-3, rtol=2e-3)


def test_oracle_rollout_value_is_the_policys_continuation(walking) -> None:  # type: ignore[no-untyped-def]
    """H planned steps + N policy steps = H + N policy steps when the plan is the policy's own rollout."""
    env, policy = walking
    layout = ObsLayout(env.cfg.obs, env.ctrl_dt)
    n, h = 6, 2
    root = OracleRoot.capture(env.models[0], env.datas[0], COMMAND, env.action[0], float(env.phase[0]))
    world = MujocoWorld(env.models[0], env.substeps, policy=policy, layout=layout, value_steps=n, gamma=0.9)
    plain = MujocoWorld(env.models[0], env.substeps, policy=policy, layout=layout)
    gen = torch.Generator().manual_seed(0)
    pi = world.policy_rollout(root, 1, h, 0.0, gen)
    long = plain.policy_rollout(root, 1, h + n, 0.0, gen)
    world.close()
    plain.close()
    assert pi is not None and long is not None
    torch.testing.assert_close(pi.rewards[0], long.rewards[0, :h])
    tail = (long.rewards[0, h:] * 0.9 ** torch.arange(n)).sum()
    torch.testing.assert_close(pi.terminal_value[0], tail, atol=1e-6, rtol=1e-5)
    assert pi.window == h + n and int(pi.fall_step[0]) == h + n
