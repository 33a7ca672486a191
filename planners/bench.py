"""``loco bench planner``: controller frequency of MPPI per dynamics variant and preset.

For every (variant, preset) it runs a short closed loop in MuJoCo (one robot, privileged state,
0.5 m/s forward command; falls reset the episode and the planner) and times each control step's
``plan()`` call. One JSON line per pair::

    {"bench": "planner", "variant": "lnn_fd", "preset": "realtime", "median_hz": ..., "p25_hz": ...,
     "p75_hz": ..., "min_hz": ..., "max_hz": ..., "steps": ..., "weights": "trained"|"random", ...}

``gflops`` is the plan's achieved rate (FLOPs of one ``plan()`` counted by torch's
``FlopCounterMode``, i.e. the MLP matmuls, over its median wall time; MuJoCo's physics is not
counted) and ``gflops_fraction`` that over a dense 512² float32 matmul timed in the same run on the
same threads (``matmul_gflops``). ``weights`` says whether the dynamics came from a checkpoint under
``--checkpoints`` or are untrained but correctly shaped (timing does not depend on the weights' values). The ``*_hz``
fields are wall clock; ``cpu_median_hz`` uses the process's CPU time, i.e. what the plan costs on
an idle core (the machines are shared, so compare variants within one run).
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import torch
import tyro

from learners.registry import DYNAMICS_VARIANTS, DynamicsVariant
from pipeline.cliutil import emit, entry_point, parse
from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from planners.controller import Controller, obs_config_for
from planners.loading import LocalSource, load_components
from planners.mppi import PresetName
from planners.options import PlannerOptions
from planners.service import hz_stats

BenchVariant = Literal[DynamicsVariant, "oracle"]


@dataclass(frozen=True)
class PlannerBenchConfig:
    """``loco bench planner``: plan() frequency per variant and preset (JSON lines)."""

    variants: tuple[BenchVariant, ...] = DYNAMICS_VARIANTS
    """Dynamics variants to time (``oracle`` = MuJoCo as the model)."""
    presets: tuple[PresetName, ...] = ("realtime", "default")
    """MPPI presets to time."""
    steps: int = 50
    """Timed control steps per (variant, preset) for presets faster than 0.05 s per plan."""
    slow_steps: int = 5
    """Timed control steps for slower presets (``default``: 24k sample-steps per plan)."""
    warmup: int = 3
    """Untimed steps first."""
    checkpoints: Path = Path("checkpoints")
    """Use trained checkpoints from here where they exist."""
    threads: int = 1
    """torch threads."""
    planner: Annotated[PlannerOptions, tyro.conf.OmitArgPrefixes] = field(default_factory=PlannerOptions)
    """MPPI knobs on top of every preset (``--horizon``, ``--samples``, ``--terminal-value``, ...)."""
    seed: int = 0


def bench_one(variant: str, preset: str, cfg: PlannerBenchConfig) -> dict:
    """Time ``plan()`` over a short closed loop; returns the JSON record."""
    source = LocalSource(cfg.checkpoints) if cfg.checkpoints.is_dir() else None
    comps = load_components(variant, source, allow_random=True, want_estimator=False)
    mppi = cfg.planner.mppi(preset, seed=cfg.seed)
    sample_steps = mppi.samples * mppi.iterations * mppi.window
    steps = cfg.steps if sample_steps <= 2000 else cfg.slow_steps
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=cfg.seed, obs=obs_config_for(comps),
                                commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
    ctrl = Controller(variant, comps, mppi, env, privileged=True)
    env.reset()
    cmd = np.array([0.5, 0.0, 0.0])
    times: list[float] = []
    cpu: list[float] = []
    falls = 0
    t_start = time.perf_counter()
    for k in range(cfg.warmup + steps):
        env.set_commands(cmd)
        env.obs[:, COMMAND_SLICE] = cmd
        info = ctrl.act()
        qpos0, qvel0 = env.qpos[0].copy(), env.qvel[0].copy()
        out = env.step(info.action[None])
        ctrl.observe(qpos0, qvel0, info.action)
        if k >= cfg.warmup:
            times.append(info.plan_s)
            cpu.append(info.plan_cpu_s)
        if out.done[0]:
            falls += int(out.terminated[0])
            ctrl.reset()
    flops = plan_flops(ctrl)
    ctrl.close()
    plan_s = float(np.median(times)) if times else float("nan")
    return {
        "bench": "planner",
        "variant": variant,
        "preset": preset,
        **hz_stats(times),
        "cpu_median_hz": hz_stats(cpu)["median_hz"],
        "steps": len(times),
        "weights": "trained" if variant == "oracle" else comps.weights,
        "horizon": mppi.horizon,
        "samples": mppi.samples,
        "iterations": mppi.iterations,
        "policy_trajectories": mppi.policy_trajectories,
        "falls": falls,
        "terminal_value": ctrl.terminal,
        "value_steps": mppi.value_steps if ctrl.terminal.endswith("rollout") else 0,
        "objective": mppi.objective,
        "options": cfg.planner.describe(),
        "window": mppi.window,
        "gflop_per_plan": flops / 1e9,
        "gflops": flops / 1e9 / plan_s,
        "threads": torch.get_num_threads(),
        "wall_s": time.perf_counter() - t_start,
        "cpu": platform.processor() or platform.machine(),
    }


def matmul_gflops(n: int = 512, repeats: int = 20) -> float:
    """GFLOP/s of a dense float32 ``(n, n) @ (n, n)`` matmul on this process's torch threads (best of
    ``repeats``): the same-run yardstick of the planner's achieved rate."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 / best / 1e9


def plan_flops(ctrl: Controller) -> float:
    """FLOPs of one ``plan()`` (torch's FlopCounterMode: matmuls and convolutions, the MLP work)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        ctrl.act()
    return float(counter.get_total_flops())


@entry_point("loco bench planner")
def main(argv: list[str]) -> int:
    """Print one JSON line per (variant, preset)."""
    cfg = parse(PlannerBenchConfig, argv, "loco bench planner", description=__doc__.split("\n\n")[0])
    torch.set_num_threads(max(1, cfg.threads))
    for preset in cfg.presets:
        for variant in cfg.variants:
            rec = bench_one(variant, preset, cfg)
            peak = matmul_gflops()  # measured beside each record: the load changes over a run
            emit({**rec, "matmul_gflops": peak, "gflops_fraction": rec["gflops"] / peak})
    return 0
