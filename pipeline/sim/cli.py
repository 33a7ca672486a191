"""``loco sim``: step N Go1 robots with a policy and print a per-episode summary."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Literal

import numpy as np
from tqdm import tqdm

from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.sim.config import CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.policies import RandomPolicy, ScriptedTrot


@dataclass(frozen=True)
class SimConfig:
    """Run the Go1 simulation with a policy that needs no training."""

    envs: int = 8
    """Robots stepped together."""
    seconds: float = 5.0
    """Simulated time (s)."""
    policy: Literal["scripted", "random"] = "scripted"
    """Which untrained policy drives the robots."""
    vx: float = 0.5
    """Forward velocity command (m/s) for every robot."""
    vy: float = 0.0
    """Lateral velocity command (m/s)."""
    wz: float = 0.0
    """Yaw-rate command (rad/s)."""
    seed: int = 0


def simulate(cfg: SimConfig, progress: bool = True) -> dict[str, float]:
    """Run ``cfg`` and return the summary (mean forward speed, falls, reward)."""
    if cfg.envs < 1 or cfg.seconds <= 0:
        raise UserError("--envs must be >= 1 and --seconds > 0")
    env_cfg = EnvConfig(
        num_envs=cfg.envs, seed=cfg.seed, episode_s=max(cfg.seconds, 1.0) + 1.0,
        commands=CommandConfig(resample_s=1e12, zero_prob=0.0),
    )
    env = Go1BatchEnv(env_cfg)
    env.reset()
    env.set_commands(np.array([cfg.vx, cfg.vy, cfg.wz]))
    obs = env._observe()
    policy = ScriptedTrot(cfg.envs, env.ctrl_dt) if cfg.policy == "scripted" else RandomPolicy(cfg.envs)
    steps = round(cfg.seconds / env.ctrl_dt)
    start = env.qpos[:, :2].copy()
    falls, reward, speed = 0, 0.0, []
    for _ in tqdm(range(steps), desc=f"sim {cfg.policy}", disable=not progress, unit="step"):
        out = env.step(policy(obs))
        obs = env.obs
        falls += int(out.terminated.sum())
        reward += float(out.reward.mean())
        quat = out.next_qpos[:, 3:7]
        yaw = np.arctan2(2 * (quat[:, 0] * quat[:, 3] + quat[:, 1] * quat[:, 2]),
                         1 - 2 * (quat[:, 2] ** 2 + quat[:, 3] ** 2))
        v = out.next_qvel[:, :2]
        speed.append(v[:, 0] * np.cos(yaw) + v[:, 1] * np.sin(yaw))
    distance = np.linalg.norm(env.qpos[:, :2] - start, axis=1)
    return {
        "envs": cfg.envs,
        "seconds": cfg.seconds,
        "policy": cfg.policy,
        "mean_forward_speed": float(np.mean(speed)),
        "mean_distance_m": float(distance.mean()),
        "falls": falls,
        "mean_return": reward,
    }


@entry_point("loco sim")
def main(argv: list[str]) -> int:
    """``loco sim``: prints a JSON summary line."""
    print(json.dumps(simulate(parse(SimConfig, argv, "loco sim"))))
    return 0
