"""Test helper: a small real Go1 archive written without Zenoh (env -> schemas -> SegmentWriter)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pipeline.archive.writer import SegmentWriter
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.policies import ScriptedTrot
from schemas.transition import BatchHeader, build_batch, encode


def write_go1_run(run_dir: Path, run_id: str = "go1", envs: int = 2, batches: int = 4, steps: int = 25,
                  episode_s: float = 0.6, collector: str = "c0") -> int:
    """Roll out the scripted trot and write ``batches`` batches of ``steps`` x ``envs`` rows; returns rows."""
    env = Go1BatchEnv(EnvConfig(num_envs=envs, episode_s=episode_s, seed=1))
    obs = env.reset()
    policy = ScriptedTrot(envs, env.ctrl_dt)
    writer = SegmentWriter(run_dir, run_id)
    rows = 0
    for seq in range(batches):
        outs = []
        for _ in range(steps):
            action = policy(obs)
            outs.append(env.step(action))
            obs = env.obs
        cols = {name: np.concatenate([getattr(o, name) for o in outs]) for name in (
            "env_id", "episode_id", "step", "sim_time", "obs", "action", "reward", "reward_terms", "terminated",
            "truncated", "command", "qpos", "qvel", "qacc", "tau", "foot_force", "foot_contact", "friction",
            "push_force", "next_obs", "next_qpos", "next_qvel")}
        cols["policy_action"] = cols["action"]
        header = BatchHeader(run_id=run_id, collector_id=collector, seq=seq, obs_dim=env.obs_dim, policy_id="scripted",
                             created_unix_ns=time.time_ns(), reward_terms=env.reward_terms)
        payload = encode(build_batch(header, cols))
        now = time.time_ns()
        writer.write_batch(collector, seq, payload, now, now)
        rows += len(cols["step"])
    writer.close()
    return rows
