"""``loco bench ppo``: collection and PPO-update throughput, with the bare env as baseline.

Prints one JSON line: ``env_transitions_per_s`` (Go1BatchEnv stepping scripted actions, no torch),
``collect_transitions_per_s`` (TorchRL Collector with the stochastic actor), ``update_samples_per_s``
(PPO samples processed per second of update, all epochs counted once per sample), the
collection overhead ratio and, with ``--workers K``, a ``MultiSyncCollector`` over K processes.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass

import numpy as np
import torch
from torchrl.collectors import Collector

from learners.ppo.config import TrainConfig
from learners.ppo.networks import Actor, Critic, scripted_action
from learners.ppo.ppo import PPOAgent
from learners.ppo.torchrl_env import Go1TorchEnv
from pipeline.cliutil import emit, entry_point, parse
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import PRIVILEGED_DIM, Go1BatchEnv


@dataclass(frozen=True)
class BenchConfig:
    """``loco bench ppo``: PPO collection and update throughput."""

    envs: int = 96
    """Robots in the env."""
    steps_per_env: int = 24
    """Rollout length per iteration."""
    iterations: int = 3
    """Timed iterations (after one warm-up)."""
    threads: int = 1
    """torch intra-op threads."""
    workers: int = 0
    """Also time a ``MultiSyncCollector`` with this many worker processes (envs split among them); 0 skips."""


def _multi_collect_tps(cfg: BenchConfig, env_cfg: EnvConfig, policy: torch.nn.Module, frames: int) -> float:
    """Transitions/s of a MultiSyncCollector over ``cfg.workers`` processes (first batch not timed)."""
    from torchrl.collectors import MultiSyncCollector

    per_worker = dataclasses.replace(env_cfg, num_envs=max(1, cfg.envs // cfg.workers))
    makers = [functools.partial(Go1TorchEnv, dataclasses.replace(per_worker, seed=i)) for i in range(cfg.workers)]
    collector = MultiSyncCollector(makers, policy, frames_per_batch=frames, total_frames=-1)
    times = []
    tick = time.perf_counter()
    for i, _ in enumerate(collector):
        now = time.perf_counter()
        if i > 0:
            times.append(now - tick)
        tick = now
        if i >= cfg.iterations:
            break
    collector.shutdown()
    return frames / float(np.mean(times))


@entry_point("loco bench ppo")
def main(argv: list[str]) -> int:
    """Entry point of ``loco bench ppo``."""
    cfg = parse(BenchConfig, argv, prog="loco bench ppo")
    torch.set_num_threads(cfg.threads)
    train = TrainConfig(envs=cfg.envs, steps_per_env=cfg.steps_per_env, progress=False)
    env_cfg = train.env_config()
    frames = cfg.envs * cfg.steps_per_env

    bare = Go1BatchEnv(env_cfg)
    obs = bare.reset()
    start = time.perf_counter()
    for _ in range(cfg.steps_per_env * cfg.iterations):
        bare.step(scripted_action(obs))
        obs = bare.obs
    env_tps = frames * cfg.iterations / (time.perf_counter() - start)

    actor = Actor(train.obs.dim, train.actor_hidden, train.residual, train.init_std)
    critic = Critic(train.obs.dim, PRIVILEGED_DIM, train.critic_hidden)
    agent = PPOAgent(actor, critic, train.ppo, frames)
    collector = Collector(Go1TorchEnv(env_cfg), agent.policy, frames_per_batch=frames, total_frames=-1,
        auto_register_policy_transforms=False,
    )
    collect_s, update_s = [], []
    tick = time.perf_counter()
    for i, batch in enumerate(collector):
        t0 = time.perf_counter()
        agent.update(batch)
        t1 = time.perf_counter()
        if i > 0:
            collect_s.append(t0 - tick)
            update_s.append(t1 - t0)
        if i >= cfg.iterations:
            break
        tick = time.perf_counter()
    collector.shutdown()
    collect_tps = frames / float(np.mean(collect_s))
    extra: dict[str, float] = {}
    if cfg.workers > 0:
        multi = _multi_collect_tps(cfg, env_cfg, agent.policy, frames)
        extra = {"workers": cfg.workers, "multi_collect_transitions_per_s": round(multi, 1)}
    emit(
        {
            "bench": "ppo",
            "envs": cfg.envs,
            "frames_per_batch": frames,
            "env_transitions_per_s": round(env_tps, 1),
            "collect_transitions_per_s": round(collect_tps, 1),
            "collect_vs_env": round(collect_tps / env_tps, 3),
            "update_samples_per_s": round(frames / float(np.mean(update_s)), 1),
            "update_s_per_iteration": round(float(np.mean(update_s)), 3),
            "iteration_transitions_per_s": round(frames / float(np.mean(collect_s) + np.mean(update_s)), 1),
            **extra,
        }
    )
    return 0
