"""``loco eval-expert``: track a sweep of fixed velocity commands on flat ground and report errors.

Each episode runs one robot with one command held fixed for ``seconds`` (no resampling). Errors
are measured on the body-frame velocity after a settle time, while the robot has not fallen:
``lin_vel_rmse = sqrt(mean |v_xy - cmd_xy|^2)`` (m/s), ``yaw_rate_rmse = sqrt(mean (w_z - cmd_wz)^2)``
(rad/s). ``fall_rate`` is the fraction of episodes that terminated early.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from pipeline.cliutil import entry_point, parse
from pipeline.sim.config import CommandConfig, EnvConfig, ObsConfig, PushKind, RandomizationConfig, with_pushes
from pipeline.sim.env import Go1BatchEnv

PolicyFn = Callable[[np.ndarray], np.ndarray]
"""Observations (N, obs_dim) -> actions (N, 12)."""

VX, VY, WZ = (-0.5, 1.0), (-0.3, 0.3), (-1.0, 1.0)
"""The command box the sweep covers (the training command ranges)."""


def command_sweep(n: int, seed: int = 0) -> np.ndarray:
    """A stratified (Latin hypercube) sample of n commands over the box; Shape (n, 3).

    Each of vx, vy, wz has exactly one sample in each of n equal-width strata of its range.
    """
    rng = np.random.default_rng(seed)
    cols = []
    for lo, hi in (VX, VY, WZ):
        strata = (rng.permutation(n) + rng.random(n)) / n
        cols.append(lo + (hi - lo) * strata)
    return np.stack(cols, axis=1)


def run_sweep(
    policy: PolicyFn,
    obs_cfg: ObsConfig,
    commands: np.ndarray,
    seconds: float = 10.0,
    settle_s: float = 1.0,
    seed: int = 0,
) -> dict[str, float]:
    """Run one episode per command (all in one batched env) and return the metrics.

    Args:
        policy: observations (E, obs_dim) -> actions (E, 12).
        obs_cfg: the observation config the policy expects.
        commands: Shape (E, 3), (vx, vy, wz) held for the whole episode.
        seconds: episode length (s).
        settle_s: errors are averaged from this time on (s).
        seed: env seed (initial yaw and joint noise).

    Returns:
        ``lin_vel_rmse``, ``yaw_rate_rmse``, ``fall_rate``, ``mean_episode_s``, ``mean_abs_torque``,
        ``episodes``; per-episode arrays are not included.
    """
    per = run_episodes(policy, obs_cfg, commands, seconds, settle_s, seed)
    return summarise(per)


def run_episodes(
    policy: PolicyFn,
    obs_cfg: ObsConfig,
    commands: np.ndarray,
    seconds: float = 10.0,
    settle_s: float = 1.0,
    seed: int = 0,
    push: PushKind = "none",
    push_interval_s: float = 4.0,
) -> dict[str, np.ndarray]:
    """Per-episode sums behind :func:`run_sweep` (``push``: random pushes of that kind every
    ``push_interval_s`` on average); every array has Shape (E,)."""
    commands = np.asarray(commands, dtype=np.float64)
    e = len(commands)
    cfg = EnvConfig(
        num_envs=e, episode_s=seconds, seed=seed, obs=obs_cfg,
        commands=CommandConfig(resample_s=1e12, zero_prob=0.0),
        randomization=with_pushes(RandomizationConfig(), push, push_interval_s),
    )
    env = Go1BatchEnv(cfg)
    obs = env.reset()
    env.set_commands(commands)
    obs[:, 39:42] = commands
    alive = np.ones(e, dtype=bool)
    fell = np.zeros(e, dtype=bool)
    steps_alive = np.zeros(e)
    lin_sq, yaw_sq, counted = np.zeros(e), np.zeros(e), np.zeros(e)
    torque, torque_n = np.zeros(e), np.zeros(e)
    vel_sum = np.zeros((e, 3))
    settle = round(settle_s / cfg.ctrl_dt)
    for t in range(cfg.episode_steps):
        out = env.step(policy(obs))
        env.set_commands(commands)
        obs = env.obs.copy()
        obs[:, 39:42] = commands
        lin = out.privileged[:, 0:2]
        yaw = out.privileged[:, 5]
        live = alive & ~out.terminated
        fell |= alive & out.terminated
        steps_alive += alive
        if t >= settle:
            lin_sq += live * np.sum((lin - commands[:, :2]) ** 2, axis=1)
            yaw_sq += live * (yaw - commands[:, 2]) ** 2
            vel_sum += live[:, None] * np.concatenate([lin, yaw[:, None]], axis=1)
            counted += live
        torque += alive * np.abs(out.tau).mean(axis=1)
        torque_n += alive
        alive &= ~out.done
    return {
        "lin_sq": lin_sq, "yaw_sq": yaw_sq, "counted": counted, "fell": fell,
        "episode_s": steps_alive * cfg.ctrl_dt, "torque": torque, "torque_n": torque_n,
        "mean_vel": vel_sum / np.maximum(counted, 1)[:, None], "commands": commands,
    }


def summarise(per: dict[str, np.ndarray]) -> dict[str, float]:
    """Pool per-episode sums into the sweep metrics."""
    n = max(float(per["counted"].sum()), 1.0)
    return {
        "lin_vel_rmse": float(np.sqrt(per["lin_sq"].sum() / n)),
        "yaw_rate_rmse": float(np.sqrt(per["yaw_sq"].sum() / n)),
        "fall_rate": float(per["fell"].mean()),
        "mean_episode_s": float(per["episode_s"].mean()),
        "mean_abs_torque": float(per["torque"].sum() / max(per["torque_n"].sum(), 1.0)),
        "episodes": float(len(per["fell"])),
    }


@dataclass(frozen=True)
class EvalConfig:
    """``loco eval-expert``: evaluate a policy over a stratified sweep of fixed velocity commands."""

    episodes: int = 100
    """Number of episodes (one command each, Latin-hypercube over vx, vy, wz)."""
    checkpoint: Path | None = None
    """Expert checkpoint: a store root, its ``expert/`` dir or a version dir (default: the shipped expert,
    package data ``learners/ppo/data/expert``)."""
    policy: Literal["expert", "scripted"] = "expert"
    """``expert``: the PPO checkpoint; ``scripted``: the scripted trot as a baseline."""
    seconds: float = 10.0
    """Episode length (s)."""
    settle_s: float = 1.0
    """Errors are measured from this time on (s)."""
    seed: int = 0
    """Seed of the command sweep and the env."""
    push: PushKind = "none"
    """Random pushes during the episodes: ``force`` impulses or ``kick`` base-velocity changes."""
    push_interval_s: float = 4.0
    """Mean time between pushes (s), with ``--push``."""
    record: bool = False
    """Write the measured metrics (prefixed ``eval_``) into the checkpoint's manifest."""
    table: bool = True
    """Print a per-command table before the JSON line."""


def _table(per: dict[str, np.ndarray]) -> str:
    rows = ["   vx     vy     wz  |  meas vx  meas vy  meas wz | lin_rmse yaw_rmse  fell"]
    for c, v, ls, ys, k, f in zip(
        per["commands"], per["mean_vel"], per["lin_sq"], per["yaw_sq"], per["counted"], per["fell"]
    ):
        k = max(k, 1.0)
        rows.append(
            f"{c[0]:+.2f}  {c[1]:+.2f}  {c[2]:+.2f}  |  {v[0]:+.3f}   {v[1]:+.3f}   {v[2]:+.3f}  |"
            f"  {np.sqrt(ls / k):.3f}    {np.sqrt(ys / k):.3f}    {'X' if f else '.'}"
        )
    return "\n".join(rows)


@entry_point("loco eval-expert")
def main(argv: list[str]) -> int:
    """Entry point of ``loco eval-expert``; prints a table and one JSON line."""
    cfg = parse(EvalConfig, argv, prog="loco eval-expert")
    commands = command_sweep(cfg.episodes, cfg.seed)
    record: dict[str, object] = {"policy": cfg.policy}
    if cfg.policy == "scripted":
        from learners.ppo.config import expert_obs_config
        from learners.ppo.networks import scripted_action

        obs_cfg, policy = expert_obs_config(), scripted_action
    else:
        from learners.ppo.policy import load_actor

        expert = load_actor(cfg.checkpoint)
        obs_cfg, policy = expert.obs_config, expert
        record["checkpoint"] = str(expert.path)
        record["residual"] = expert.residual
        record["samples"] = expert.manifest.samples
    start = time.perf_counter()
    per = run_episodes(policy, obs_cfg, commands, cfg.seconds, cfg.settle_s, cfg.seed, cfg.push, cfg.push_interval_s)
    record["push"] = cfg.push
    metrics = summarise(per)
    if cfg.table:
        print(_table(per), file=sys.stderr)
    record.update(metrics)
    record["seconds"] = cfg.seconds
    record["eval_wall_s"] = round(time.perf_counter() - start, 2)
    print(json.dumps(record), flush=True)
    if cfg.record and cfg.policy == "expert" and cfg.push == "none":
        from learners.store import update_metrics

        update_metrics(Path(record["checkpoint"]), {f"eval_{k}": v for k, v in metrics.items()})  # type: ignore[arg-type]
    return 0
