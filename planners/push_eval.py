"""``loco eval-push``: lateral kicks and sudden command changes while walking, per controller.

Each *trial* (one robot in MuJoCo, ``Go1BatchEnv``) walks under ``--command`` for ``--before-s``
plus a random fraction of a gait period (so the disturbance lands at a random gait phase), then

* ``--task push``: the base gets a sideways velocity kick of ``kick`` m/s (left or right at random,
  in the robot's heading frame; ``Go1BatchEnv.kick``) and the command stays;
* ``--task command``: the command jumps by ``kick`` m/s in a random horizontal direction;

and runs ``--after-s`` more. A trial *survives* when the env did not terminate (trunk contact, tilt
or height) before its end. ``rmse_after`` is the body-frame linear velocity error
``sqrt(mean |v_xy − cmd_xy|²)`` over the alive steps after the disturbance (all trials pooled),
``median_hz`` the median controller frequency (state estimate + plan, per step, wall clock).

Controllers: ``expert`` (PPO), ``policy`` (the cloned π_θ), ``oracle`` (MPPI over MuJoCo itself) and
MPPI over each learned dynamics variant. Trials are split round-robin into ``--seeds`` groups (env
and planner seeds differ per group); each row carries the per-group survival rates and their std.
The rows go to ``<out>/push.json`` (``command.json`` for ``--task command``), rewritten after every
(controller, magnitude), so a long run leaves its finished rows behind.

Example::

    loco eval-push --checkpoints ckpt --controllers expert policy oracle lnn_fd --kicks 0.5 0.7 0.8 1.0 \\
        --trials 21 --out runs/<id>/eval
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
import tyro
from tyro.conf import Positional

from learners.registry import PlanVariant
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.runfolder import sub
from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from planners.controller import Controller, obs_config_for
from planners.loading import DYNAMICS, LocalSource, load_components
from planners.mppi import MPPIConfig
from planners.world import Bootstrap

Task = Literal["push", "command"]
ControllerName = PlanVariant


@dataclass(frozen=True)
class PushEvalConfig:
    """``loco eval-push``: survival and tracking after lateral kicks (or command jumps) per controller."""

    run: Annotated[Positional[Path | None], tyro.conf.arg(metavar="RUN")] = None
    """The run folder ``runs/<id>``: checkpoints from ``<run>/checkpoints``, rows to ``<run>/eval``."""
    checkpoints: Path | None = None
    """Checkpoint root (``<root>/<variant>/<version>/``; default ``<run>/checkpoints``, else ``checkpoints``);
    the shipped expert is used when the root has none."""
    controllers: tuple[ControllerName, ...] = ("expert", "policy", "oracle", "bnn", "lnn_fd")
    """Controllers to evaluate: ``expert``, ``policy`` (π_θ alone), ``oracle`` or a dynamics variant."""
    task: Task = "push"
    """``push``: sideways base-velocity kicks; ``command``: sudden command changes."""
    kicks: tuple[float, ...] = (0.5, 0.7, 0.8, 1.0)
    """Disturbance magnitudes (m/s): the kick's speed, or the command jump's size."""
    trials: int = 21
    """Trials per (controller, magnitude)."""
    seeds: int = 3
    """Seed groups the trials are split into (round robin); survival is reported per group too."""
    seed: int = 0
    """Base seed (env, kick direction, gait phase and planner noise derive from it)."""
    command: tuple[float, float, float] = (0.5, 0.0, 0.0)
    """Walking command (vx, vy, wz) before the disturbance."""
    before_s: float = 1.0
    """Walking time before the disturbance (s), plus uniform [0, gait period)."""
    after_s: float = 1.5
    """Time after the disturbance (s); the trial survives if it does not fall in it."""
    preset: Literal["default", "realtime", "oracle", "test", "oracle_fast"] = "realtime"
    """MPPI preset of the learned variants."""
    oracle_preset: Literal["default", "realtime", "oracle", "test", "oracle_fast"] = "oracle_fast"
    """MPPI preset of the oracle."""
    temperature: float | None = None
    """Override the presets' τ."""
    output: Literal["best", "sample", "mean"] | None = None
    """Override the presets' output choice."""
    bootstrap: Bootstrap = "value"
    """Terminal value of the learned world: ``value`` V_θ, ``policy`` a π_θ rollout in the model, or both."""
    bootstrap_steps: int = 0
    """π_θ steps of the bootstrap (``policy`` / ``policy_value``)."""
    label: str = ""
    """Suffix of the learned controllers' names in the rows (e.g. ``+boot``), to compare settings."""
    privileged: bool = False
    """Plan from the true state instead of the estimator's."""
    out: Path | None = None
    """Directory for ``push.json`` / ``command.json`` (default ``<run>/eval`` with a run folder; none: stdout only)."""
    append: bool = True
    """Keep the rows already in the output file (same task) except those this run re-measures (same
    controller and kick)."""
    threads: int = 1
    """torch threads."""


@dataclass
class Trial:
    """One disturbance trial: survived, squared velocity errors after it, per-step controller seconds."""

    survived: bool
    err_sq: list[float]
    control_s: list[float]


def disturbance(task: Task, magnitude: float, yaw: float, rng: np.random.Generator) -> np.ndarray:
    """A kick (world frame, (3,)) sideways of heading ``yaw``, or a command jump ((3,), heading frame)."""
    if task == "push":
        side = rng.choice([-1.0, 1.0])
        return magnitude * side * np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    angle = rng.uniform(-np.pi, np.pi)
    return magnitude * np.array([np.cos(angle), np.sin(angle), 0.0])


def run_trial(env: Go1BatchEnv, ctrl: Controller, cfg: PushEvalConfig, magnitude: float,
              rng: np.random.Generator) -> Trial:
    """Reset, walk, disturb, walk on; see the module docstring."""
    env.reset()
    ctrl.reset()
    dt = env.ctrl_dt
    before = round((cfg.before_s + rng.uniform(0.0, env.cfg.obs.gait_period_s)) / dt)
    after = round(cfg.after_s / dt)
    cmd = np.asarray(cfg.command, dtype=np.float64)
    err_sq: list[float] = []
    control_s: list[float] = []
    for k in range(before + after):
        if k == before:
            quat = env.qpos[0, 3:7]
            yaw = float(np.arctan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]), 1 - 2 * (quat[2] ** 2 + quat[3] ** 2)))
            dv = disturbance(cfg.task, magnitude, yaw, rng)
            if cfg.task == "push":
                env.kick(np.array([0]), dv[None])
            else:
                cmd = cmd + dv
        env.set_commands(cmd)
        env.obs[:, COMMAND_SLICE] = cmd
        info = ctrl.act()
        qpos0, qvel0 = env.qpos[0].copy(), env.qvel[0].copy()
        out = env.step(info.action[None])
        ctrl.observe(qpos0, qvel0, info.action)
        control_s.append(info.control_s)
        if out.terminated[0]:
            return Trial(False, err_sq, control_s)
        if k >= before:
            v = out.privileged[0]
            err_sq.append(float(np.sum((cmd[:2] - v[:2]) ** 2)))
    return Trial(True, err_sq, control_s)


def summarise(name: str, task: Task, magnitude: float, trials: list[Trial], groups: list[int]) -> dict[str, Any]:
    """One row of push.json from the trials of (controller, magnitude); ``groups`` (len(trials),) seed group ids."""
    survived = np.array([t.survived for t in trials], dtype=float)
    per_seed = [float(survived[np.asarray(groups) == g].mean()) for g in sorted(set(groups))]
    err = [e for t in trials for e in t.err_sq]
    hz = 1.0 / np.maximum(np.array([s for t in trials for s in t.control_s]), 1e-9)
    return {
        "controller": name,
        "task": task,
        "kick": float(magnitude),
        "survival": float(survived.mean()),
        "n": len(trials),
        "survival_seeds": per_seed,
        "survival_std": float(np.std(per_seed)),
        "rmse_after": float(np.sqrt(np.mean(err))) if err else float("nan"),
        "median_hz": float(np.median(hz)),
    }


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` as JSON to ``path`` through a temporary name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(rows, indent=1))
    tmp.replace(path)


def _mppi(cfg: PushEvalConfig, name: str, seed: int) -> MPPIConfig:
    over: dict[str, Any] = {"seed": seed}
    if cfg.temperature is not None:
        over["temperature"] = cfg.temperature
    if cfg.output is not None:
        over["output"] = cfg.output
    return MPPIConfig.preset(cfg.oracle_preset if name == "oracle" else cfg.preset, **over)


def evaluate(cfg: PushEvalConfig, name: str, progress: bool = True) -> list[dict[str, Any]]:
    """Rows (one per magnitude) for controller ``name``; trials round-robin over ``cfg.seeds`` groups."""
    root = cfg.checkpoints or Path("checkpoints")
    source = LocalSource(root) if root.is_dir() else None
    if source is None and name != "oracle":
        raise UserError(f"no checkpoint directory at {root}")
    comps = load_components(name, source, want_estimator=not cfg.privileged)
    label = name + (cfg.label if name in DYNAMICS else "")
    rows = []
    for magnitude in cfg.kicks:
        trials: list[Trial] = []
        groups: list[int] = []
        for g in range(cfg.seeds):
            seed = cfg.seed + 1000 * g
            env = Go1BatchEnv(EnvConfig(num_envs=1, seed=seed, episode_s=cfg.before_s + cfg.after_s + 1.0,
                                        obs=obs_config_for(comps),
                                        commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
            ctrl = Controller(name, comps, _mppi(cfg, name, seed), env, privileged=cfg.privileged,
                              bootstrap=cfg.bootstrap, bootstrap_steps=cfg.bootstrap_steps)
            rng = np.random.default_rng([seed, round(magnitude * 1000)])
            try:
                for _ in range(len(range(g, cfg.trials, cfg.seeds))):
                    trials.append(run_trial(env, ctrl, cfg, magnitude, rng))
                    groups.append(g)
            finally:
                ctrl.close()
        row = summarise(label, cfg.task, magnitude, trials, groups)
        row["preset"] = cfg.oracle_preset if name == "oracle" else (cfg.preset if name in DYNAMICS else "")
        if name in DYNAMICS:
            row["bootstrap"] = cfg.bootstrap if cfg.bootstrap == "value" else f"{cfg.bootstrap}:{cfg.bootstrap_steps}"
        rows.append(row)
        if progress:
            print(json.dumps(row), flush=True)
    return rows


def run(cfg: PushEvalConfig) -> list[dict[str, Any]]:
    """Evaluate every controller; rows are written after each one when ``cfg.out`` is set."""
    if cfg.trials < 1 or cfg.seeds < 1 or cfg.before_s < 0 or cfg.after_s <= 0 or not cfg.kicks:
        raise UserError("--trials and --seeds must be >= 1, --before-s >= 0, --after-s > 0, --kicks non-empty")
    if any(k < 0 for k in cfg.kicks):
        raise UserError("--kicks must be >= 0")
    torch.set_num_threads(max(1, cfg.threads))
    path = None if cfg.out is None else cfg.out / ("push.json" if cfg.task == "push" else "command.json")
    rows: list[dict[str, Any]] = []
    if path is not None and cfg.append and path.is_file():
        rows = json.loads(path.read_text())
    for name in cfg.controllers:
        label = name + (cfg.label if name in DYNAMICS else "")
        t0 = time.perf_counter()
        new = evaluate(cfg, name)
        redone = {(r["controller"], r["kick"]) for r in new}
        rows = [r for r in rows if (r["controller"], r["kick"]) not in redone] + new
        if path is not None:
            write_rows(path, rows)
        print(f"{label}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if path is not None:
        (path.with_suffix(".config.json")).write_text(json.dumps(asdict(cfg), default=str, indent=1))
    return rows


def with_run_folder(cfg: PushEvalConfig) -> PushEvalConfig:
    """Fill the run-folder defaults: ``<run>/checkpoints`` and ``<run>/eval``."""
    if cfg.run is None:
        return replace(cfg, checkpoints=cfg.checkpoints or Path("checkpoints"))
    if not cfg.run.is_dir():
        raise UserError(f"{cfg.run}: not a run folder")
    return replace(cfg, checkpoints=cfg.checkpoints or sub(cfg.run, "checkpoints"), out=cfg.out or sub(cfg.run, "eval"))


@entry_point("loco eval-push")
def main(argv: list[str]) -> int:
    """``loco eval-push [options]``: JSON line per row on stdout."""
    cfg = with_run_folder(parse(PushEvalConfig, argv, "loco eval-push", description=__doc__.split("\n\n")[0]))
    run(cfg)
    return 0
