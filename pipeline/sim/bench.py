"""``loco bench sim``: environment transitions/s against bare ``mj_step`` of the same model.

The bare baseline replays the very same control targets from the very same initial states with
nothing but ``d.ctrl[:] = target; mj_step`` per substep, so both sides simulate identical physics
(same contacts) and the ratio isolates what the environment adds: observation, reward,
termination, resets, bookkeeping.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.policies import ScriptedTrot


@dataclass(frozen=True)
class SimBenchConfig:
    """Benchmark of the batched Go1 environment."""

    envs: int = 64
    """Robots stepped together."""
    steps: int = 100
    """Control steps per timed round."""
    rounds: int = 3
    """Alternating rounds of env and bare stepping; the best round of each counts."""


def _env_round(cfg: SimBenchConfig) -> tuple[float, Go1BatchEnv, list[np.ndarray], np.ndarray]:
    env = Go1BatchEnv(EnvConfig(num_envs=cfg.envs, seed=0))
    obs = env.reset()
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    size = mujoco.mj_stateSize(env.model, spec)
    initial = np.zeros((cfg.envs, size))
    for i, (m, d) in enumerate(zip(env.models, env.datas)):
        mujoco.mj_getState(m, d, initial[i], spec)
    policy = ScriptedTrot(env.num_envs, env.ctrl_dt)
    actions = [policy(obs) for _ in range(cfg.steps)]  # open-loop gait: independent of the state
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    elapsed = time.perf_counter() - start
    return elapsed, env, [env.action_to_target(a) for a in actions], initial


def _bare_round(env: Go1BatchEnv, targets: list[np.ndarray], initial: np.ndarray) -> float:
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    datas = [mujoco.MjData(m) for m in env.models]
    for i, (m, d) in enumerate(zip(env.models, datas)):
        mujoco.mj_setState(m, d, initial[i], spec)
    pairs = list(zip(env.models, datas))
    substeps = env.substeps
    start = time.perf_counter()
    for target in targets:
        for i, (m, d) in enumerate(pairs):
            d.ctrl[:] = target[i]
            for _ in range(substeps):
                mujoco.mj_step(m, d)
    return time.perf_counter() - start


def run(cfg: SimBenchConfig) -> dict[str, float | int | str]:
    """Measure both rates in alternating rounds; returns the JSON record."""
    env_best, bare_best = np.inf, np.inf
    substeps = 0
    for _ in range(cfg.rounds):
        elapsed, env, targets, initial = _env_round(cfg)
        substeps = env.substeps
        env_best = min(env_best, elapsed)
        bare_best = min(bare_best, _bare_round(env, targets, initial))
    transitions = cfg.envs * cfg.steps
    env_rate, bare_rate = transitions / env_best, transitions / bare_best
    return {
        "bench": "sim",
        "envs": cfg.envs,
        "substeps": substeps,
        "transitions_per_s": round(env_rate, 1),
        "raw_mujoco_transitions_per_s": round(bare_rate, 1),
        "ratio": round(env_rate / bare_rate, 3),
    }


def main(argv: list[str]) -> int:
    """``loco bench sim [--envs N] [--steps S] [--rounds R]``."""
    from pipeline.cliutil import emit, parse

    emit(run(parse(SimBenchConfig, argv, "loco bench sim")))
    return 0
