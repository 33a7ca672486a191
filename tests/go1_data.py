"""Synthetic Go1 transition data for tests: columns straight from the simulator, and a real MCAP run
written from them through the archive's own writer (``SegmentWriter``) and the schema's encoder.

Test-only: the production data path is collectors -> Zenoh -> recorder -> MCAP.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import UserError


def columns_from_env(
    num_envs: int = 4,
    steps: int = 100,
    policy: str = "trot",
    seed: int = 0,
    episode_s: float = 1.0,
    action_noise: float = 0.1,
    collector_id: str = "sim0",
    obs_extras: tuple[str, ...] = (),
) -> dict[str, np.ndarray]:
    """Generate transition columns straight from the simulator (no bus, no archive).

    Args:
        num_envs: robots stepped together.
        steps: control steps; returns ``num_envs * steps`` rows.
        policy: ``"trot"`` (scripted gait, ``policy_action`` = its noiseless action, ``action`` =
            that plus Gaussian ``action_noise``) or ``"random"`` (smoothed random actions).
        seed: env and noise seed.
        episode_s: episode length (short episodes give many episodes in a small data set).
        action_noise: std of the exploration noise on top of the trot.
        collector_id: value of the ``collector_id`` column.
        obs_extras: observation extras to switch on (``ObsConfig`` field names, e.g. ``"base_ang_vel"``).

    Returns:
        dict name -> array with the transition schema's names (``schemas.transition``) plus
        ``policy_action`` and ``collector_id`` (a str array).
    """
    from pipeline.sim.config import EnvConfig, ObsConfig
    from pipeline.sim.env import Go1BatchEnv
    from pipeline.sim.policies import RandomPolicy, ScriptedTrot

    obs_cfg = ObsConfig(**dict.fromkeys(obs_extras, True))
    env = Go1BatchEnv(EnvConfig(num_envs=num_envs, seed=seed, episode_s=episode_s, obs=obs_cfg))
    rng = np.random.default_rng(seed + 1)
    if policy == "trot":
        pol: Any = ScriptedTrot(num_envs, env.ctrl_dt)
    elif policy == "random":
        pol = RandomPolicy(num_envs, seed=seed)
    else:
        raise UserError(f"unknown policy {policy!r}; choose trot or random")
    obs = env.reset()
    names = (
        "env_id", "episode_id", "step", "sim_time", "obs", "action", "reward", "reward_terms", "terminated",
        "truncated", "command", "qpos", "qvel", "qacc", "tau", "foot_force", "foot_contact", "friction",
        "push_force", "next_obs", "next_qpos", "next_qvel",
    )
    out: dict[str, list[np.ndarray]] = {k: [] for k in (*names, "policy_action")}
    for _ in range(steps):
        clean = pol(obs, env.command.copy())
        act = clean + (rng.standard_normal(clean.shape) * action_noise if policy == "trot" else 0.0)
        o = env.step(act)
        for k in names:
            out[k].append(np.asarray(getattr(o, k)))
        out["policy_action"].append(np.asarray(clean))
        done = np.flatnonzero(o.done)
        if len(done):
            pol.reset(done)
        obs = env.obs
    cols = {k: np.concatenate(v, axis=0) for k, v in out.items()}
    cols["collector_id"] = np.array([collector_id] * len(cols["step"]))
    return cols


def write_mcap(run_dir: Path, cols: Mapping[str, np.ndarray], run_id: str = "run-1", batch_rows: int = 256,
               policy_id: str = "scripted") -> Path:
    """Write columns (e.g. from :func:`columns_from_env`) as a real MCAP run with the archive writer:
    one transition batch per ``batch_rows`` rows of each collector. Returns the run directory."""
    import time

    from pipeline.archive.writer import SegmentWriter, WriterConfig
    from pipeline.sim.env import Go1BatchEnv
    from schemas import BatchHeader, encode_columns

    run_dir = Path(run_dir)
    coll = np.asarray(cols.get("collector_id", np.array(["c0"] * len(cols["step"])))).astype(str)
    names = [k for k in cols if k != "collector_id"]
    now = time.time_ns()
    with SegmentWriter(run_dir, run_id, WriterConfig(attach_mjcf=False)) as writer:
        for c in np.unique(coll):
            rows = np.flatnonzero(coll == c)
            for seq, start in enumerate(range(0, len(rows), batch_rows)):
                r = rows[start : start + batch_rows]
                header = BatchHeader(run_id=run_id, collector_id=str(c), seq=seq, obs_dim=int(cols["obs"].shape[1]),
                                     policy_id=policy_id, created_unix_ns=now,
                                     reward_terms=tuple(Go1BatchEnv.reward_terms))
                payload = encode_columns(header, {k: np.asarray(cols[k])[r] for k in names})
                writer.write_batch(str(c), seq, payload, now + seq, now)
    return run_dir
