"""The TorchRL adapter passes TorchRL's own spec check and keeps terminal observations."""

import torch
from torchrl.envs.utils import check_env_specs

from learners.ppo.torchrl_env import Go1TorchEnv
from pipeline.sim.config import EnvConfig


def test_check_env_specs() -> None:
    check_env_specs(Go1TorchEnv(EnvConfig(num_envs=3)))


def test_rollout_shapes_and_truncation() -> None:
    env = Go1TorchEnv(EnvConfig(num_envs=2, episode_s=0.1))
    td = env.rollout(12, break_when_any_done=False)
    assert td["next", "reward"].shape == (2, 12, 1)
    assert td["next", "observation"].shape == (2, 12, 42)
    assert td["next", "truncated"].any()
    assert torch.isfinite(td["next", "privileged"]).all()
