"""``loco eval-push``: lateral kicks and sudden command changes while walking, per controller.

Each *trial* (one robot in MuJoCo, ``Go1BatchEnv``) walks under ``--command`` for ``--before-s``
plus a random fraction of a gait period (so the disturbance lands at a random gait phase), then

* ``--task push``: the base gets a sideways velocity kick of ``kick`` m/s (left or right at random,
  in the robot's heading frame; ``Go1BatchEnv.kick``) and the command stays;
* ``--task command``: the command jumps by ``kick`` m/s in a random horizontal direction;

and runs ``--after-s`` more (``--task keepout`` instead walks ``--keepout-s`` from the reset under the
evaluated controller past a keep-out disc ``--keepout-distance`` ahead on the walking line; the planners
pay its cost, :class:`planners.components.KeepOutReward`, and each row adds ``inside_fraction``, the
share of steps whose base ends inside the disc). A trial *survives* when the env did not terminate (trunk contact, tilt
or height) before its end. ``rmse_after`` is the body-frame linear velocity error
``sqrt(mean |v_xy − cmd_xy|²)`` over the alive steps after the disturbance (all trials pooled),
``median_hz`` the median controller frequency (state estimate + plan, per step, wall clock).

Controllers: ``expert`` (PPO), ``policy`` (the cloned π_θ), ``oracle`` (MPPI over MuJoCo itself) and
MPPI over each learned dynamics variant. **Paired trials**: trial ``i`` of a magnitude is the same for
every controller: its env is seeded with ``seed + i``, its gait phase and kick side come from
``rng([seed, i, kick])``, and the ``--pre-kick`` controller (default the expert) drives until the
kick, so every controller meets the identical kicked state (``state_sha`` in the per-trial record
proves it); the evaluated controller observes the pre-kick steps (its actuator history), and takes
over at the kick. Each trial is appended to ``<out>/push_trials.jsonl`` when it ends (seed, kick,
side, phase, survived, fall step, RMSE after, Hz; a rerun skips the trials already there), and
the rows of ``push.json`` carry the survival's Clopper–Pearson 95 % interval and the exact McNemar
p-value against the expert and against π_θ on the trials both ran (:mod:`planners.stats`).
Trials are split round-robin into ``--seeds`` groups for the per-group survival and its std.
The MPPI knobs (``--horizon``, ``--samples``, ``--terminal-value``, ...) apply on top of the
presets (:class:`planners.options.PlannerOptions`); ``--label`` names the setting in the rows.

Example::

    loco eval-push --checkpoints ckpt --controllers expert policy oracle lnn_fd --kicks 0.5 0.7 0.8 1.0 \\
        --trials 21 --out runs/<id>/eval
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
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
from planners.components import KeepOut
from planners.controller import Controller, obs_config_for
from planners.loading import DYNAMICS, Components, LocalSource, load_components
from planners.mppi import MPPIConfig, PresetName
from planners.options import PlannerOptions
from planners.stats import clopper_pearson, compare

Task = Literal["push", "command", "keepout"]
ControllerName = PlanVariant
PLANNERS = (*DYNAMICS, "oracle")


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
    """``push``: sideways base-velocity kicks; ``command``: sudden command changes; ``keepout``: walk
    ``--keepout-s`` from the reset under the evaluated controller past a keep-out disc on the path
    (``--kicks`` is ignored)."""
    kicks: tuple[float, ...] = (0.5, 0.7, 0.8, 1.0)
    """Disturbance magnitudes (m/s): the kick's speed, or the command jump's size."""
    trials: int = 21
    """Trials per (controller, magnitude): trial i is the same kicked state for every controller."""
    seeds: int = 3
    """Seed groups the trials are split into (round robin); survival is reported per group too."""
    seed: int = 0
    """Base seed: trial i's env seed is ``seed + i`` (its gait phase, kick side and planner noise follow)."""
    pre_kick: ControllerName = "expert"
    """The controller that drives until the kick (the evaluated controller takes over at the kick);
    the same for every controller, so the kicked states are identical."""
    command: tuple[float, float, float] = (0.5, 0.0, 0.0)
    """Walking command (vx, vy, wz) before the disturbance."""
    before_s: float = 1.0
    """Walking time before the disturbance (s), plus uniform [0, gait period)."""
    after_s: float = 1.5
    """Time after the disturbance (s); the trial survives if it does not fall in it."""
    preset: PresetName = "realtime"
    """MPPI preset of the learned variants."""
    oracle_preset: PresetName = "oracle_fast"
    """MPPI preset of the oracle."""
    planner: Annotated[PlannerOptions, tyro.conf.OmitArgPrefixes] = field(default_factory=PlannerOptions)
    """MPPI knobs on top of the presets (``--horizon``, ``--samples``, ``--terminal-value``, ...)."""
    label: str = ""
    """Suffix of the planners' names in the rows (e.g. ``:H3+oracle25``), to compare settings."""
    privileged: bool = False
    """Plan from the true state instead of the estimator's."""
    out: Path | None = None
    """Directory for ``push.json`` / ``command.json`` and ``push_trials.jsonl`` (default ``<run>/eval``
    with a run folder; none: stdout only)."""
    append: bool = True
    """Keep the rows and trials already in the output (a rerun resumes: finished trials are skipped)."""
    threads: int = 1
    """torch threads."""
    keepout_distance: float = 1.5
    """``keepout``: the disc's centre, metres ahead of the reset pose along its heading."""
    keepout_lateral: float = 0.0
    """``keepout``: the disc's centre, metres to the left of the walking line."""
    keepout_radius: float = 0.3
    """``keepout``: disc radius (m)."""
    keepout_weight: float = 1.0
    """``keepout``: the planners' cost per step inside the disc (at its edge; twice that at the centre)."""
    keepout_s: float = 6.0
    """``keepout``: trial length (s)."""


@dataclass
class Trial:
    """One disturbance trial: survived, squared velocity errors after it, per-step controller seconds,
    and (paired runs) its identity: index, side, phase at the kick, fall step, pre-kick state hash."""

    survived: bool
    err_sq: list[float]
    control_s: list[float]
    index: int = 0
    side: float = 0.0
    phase: float = 0.0
    before_steps: int = 0
    fall_step: int | None = None
    state_sha: str = ""
    fell_before: bool = False
    inside_steps: int = 0
    end_forward_m: float | None = None
    end_left_m: float | None = None


def disturbance(task: Task, magnitude: float, yaw: float, rng: np.random.Generator) -> np.ndarray:
    """A kick (world frame, (3,)) sideways of heading ``yaw``, or a command jump ((3,), heading frame)."""
    if task == "push":
        side = rng.choice([-1.0, 1.0])
        return magnitude * side * np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    angle = rng.uniform(-np.pi, np.pi)
    return magnitude * np.array([np.cos(angle), np.sin(angle), 0.0])


def state_sha(env: Go1BatchEnv) -> str:
    """A hash of robot 0's physics state (qpos, qvel, phase, last action): equal means identical."""
    h = hashlib.sha256()
    for x in (env.qpos[0], env.qvel[0], env.phase[:1], env.action[0]):
        h.update(np.ascontiguousarray(x, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def _step(env: Go1BatchEnv, driver: Controller, others: list[Controller], cmd: np.ndarray) -> Any:
    """One control step driven by ``driver``; every controller in ``others`` observes it."""
    env.set_commands(cmd)
    env.obs[:, COMMAND_SLICE] = cmd
    info = driver.act()
    qpos0, qvel0 = env.qpos[0].copy(), env.qvel[0].copy()
    out = env.step(info.action[None])
    for c in {id(c): c for c in (driver, *others)}.values():
        c.observe(qpos0, qvel0, info.action)
    return info, out


@dataclass
class Kicked:
    """The instant right after the disturbance: the command now in force and the trial's identity."""

    command: np.ndarray
    state_sha: str
    phase: float
    side: float
    before_steps: int
    fell_before: bool = False


def walk_to_kick(env: Go1BatchEnv, ctrl: Controller, driver: Controller, cfg: PushEvalConfig, magnitude: float,
                 rng: np.random.Generator) -> Kicked:
    """Reset, walk under ``driver`` (``ctrl`` observing) for ``before_s`` + a random part of a gait period,
    then apply the disturbance; the env is left at the kicked state."""
    env.reset()
    ctrl.reset()
    driver.reset()
    before = round((cfg.before_s + rng.uniform(0.0, env.cfg.obs.gait_period_s)) / env.ctrl_dt)
    cmd = np.asarray(cfg.command, dtype=np.float64)
    for _ in range(before):
        _, out = _step(env, driver, [ctrl], cmd)
        if out.terminated[0]:
            return Kicked(cmd, "", 0.0, 0.0, before, fell_before=True)
    sha, phase = state_sha(env), float(env.phase[0])
    quat = env.qpos[0, 3:7]
    yaw = float(np.arctan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]), 1 - 2 * (quat[2] ** 2 + quat[3] ** 2)))
    dv = disturbance(cfg.task, magnitude, yaw, rng)
    side = float(np.sign(dv[0] * -np.sin(yaw) + dv[1] * np.cos(yaw))) if cfg.task == "push" else 0.0
    if cfg.task == "push":
        env.kick(np.array([0]), dv[None])
    else:
        cmd = cmd + dv
    return Kicked(cmd, sha, phase, side, before)


def run_trial(env: Go1BatchEnv, ctrl: Controller, cfg: PushEvalConfig, magnitude: float,
              rng: np.random.Generator, driver: Controller | None = None, index: int = 0) -> Trial:
    """Reset, walk under ``driver`` (default ``ctrl``), disturb, walk on under ``ctrl``; see the module
    docstring. Falls before the disturbance return ``fell_before`` (the trial does not count)."""
    driver = driver if driver is not None else ctrl
    kicked = walk_to_kick(env, ctrl, driver, cfg, magnitude, rng)
    after = round(cfg.after_s / env.ctrl_dt)
    if kicked.fell_before:
        return Trial(False, [], [], index=index, before_steps=kicked.before_steps, fell_before=True)
    cmd, sha, phase, side, before = kicked.command, kicked.state_sha, kicked.phase, kicked.side, kicked.before_steps
    err_sq: list[float] = []
    control_s: list[float] = []
    for k in range(after):
        info, out = _step(env, ctrl, [], cmd)
        control_s.append(info.control_s)
        if out.terminated[0]:
            return Trial(False, err_sq, control_s, index, side, phase, before, k, sha)
        v = out.privileged[0]
        err_sq.append(float(np.sum((cmd[:2] - v[:2]) ** 2)))
    return Trial(True, err_sq, control_s, index, side, phase, before, None, sha)


def keepout_disc(env: Go1BatchEnv, cfg: PushEvalConfig) -> KeepOut:
    """The disc of a keep-out trial: ``keepout_distance`` ahead of robot 0's current pose (and
    ``keepout_lateral`` to its left), world frame."""
    quat = env.qpos[0, 3:7]
    yaw = float(np.arctan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]), 1 - 2 * (quat[2] ** 2 + quat[3] ** 2)))
    fwd, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    c = env.qpos[0, :2] + cfg.keepout_distance * fwd + cfg.keepout_lateral * left
    return KeepOut((float(c[0]), float(c[1])), cfg.keepout_radius, cfg.keepout_weight)


def run_keepout_trial(env: Go1BatchEnv, ctrl: Controller, cfg: PushEvalConfig, index: int = 0) -> Trial:
    """Reset and walk ``keepout_s`` under ``ctrl`` past the disc of :func:`keepout_disc` (set on the
    controller); ``inside_steps`` counts the alive steps whose base (x, y) ends inside the disc."""
    env.reset()
    ctrl.reset()
    disc = keepout_disc(env, cfg)
    start = keepout_disc(env, replace(cfg, keepout_distance=0.0, keepout_lateral=0.0)).center
    ahead = (np.array(keepout_disc(env, replace(cfg, keepout_distance=1.0, keepout_lateral=0.0)).center)
             - np.array(start))

    def where() -> dict[str, float]:
        d = env.qpos[0, :2] - np.array(start)
        return {"end_forward_m": float(d @ ahead), "end_left_m": float(ahead[0] * d[1] - ahead[1] * d[0])}

    if ctrl.keepout is not None:
        ctrl.set_keepout(disc)
    cmd = np.asarray(cfg.command, dtype=np.float64)
    err_sq: list[float] = []
    control_s: list[float] = []
    inside = 0
    sha = state_sha(env)
    for k in range(round(cfg.keepout_s / env.ctrl_dt)):
        info, out = _step(env, ctrl, [], cmd)
        control_s.append(info.control_s)
        if out.terminated[0]:
            return Trial(False, err_sq, control_s, index, 0.0, 0.0, 0, k, sha, inside_steps=inside, **where())
        inside += int(disc.inside(env.qpos[0, :2]))
        v = out.privileged[0]
        err_sq.append(float(np.sum((cmd[:2] - v[:2]) ** 2)))
    return Trial(True, err_sq, control_s, index, 0.0, 0.0, 0, None, sha, inside_steps=inside, **where())


def trial_record(label: str, task: Task, magnitude: float, t: Trial, cfg: PushEvalConfig,
                 group: int) -> dict[str, Any]:
    """One line of ``push_trials.jsonl``."""
    hz = 1.0 / np.maximum(np.asarray(t.control_s), 1e-9) if t.control_s else np.array([np.nan])
    return {
        "controller": label, "task": task, "kick": float(magnitude), "trial": t.index, "seed": cfg.seed + t.index,
        "group": group, "side": t.side, "phase": t.phase, "before_steps": t.before_steps,
        "pre_kick": cfg.pre_kick, "state_sha": t.state_sha, "fell_before": t.fell_before,
        "survived": bool(t.survived), "fall_step": t.fall_step,
        "rmse_after": float(np.sqrt(np.mean(t.err_sq))) if t.err_sq else None,
        "err_sq_sum": float(np.sum(t.err_sq)), "err_steps": len(t.err_sq),
        "median_hz": float(np.median(hz)), "steps_after": len(t.control_s), "inside_steps": t.inside_steps,
        "end_forward_m": t.end_forward_m, "end_left_m": t.end_left_m,
    }


def summarise(name: str, task: Task, magnitude: float, trials: list[Trial], groups: list[int]) -> dict[str, Any]:
    """One row of push.json from the trials of (controller, magnitude); ``groups`` (len(trials),) seed group ids."""
    survived = np.array([t.survived for t in trials], dtype=float)
    per_seed = [float(survived[np.asarray(groups) == g].mean()) for g in sorted(set(groups))]
    err = [e for t in trials for e in t.err_sq]
    hz = 1.0 / np.maximum(np.array([s for t in trials for s in t.control_s]), 1e-9)
    lo, hi = clopper_pearson(int(survived.sum()), len(trials))
    return {
        "controller": name,
        "task": task,
        "kick": float(magnitude),
        "survival": float(survived.mean()),
        "n": len(trials),
        "survived": int(survived.sum()),
        "survival_ci95": [lo, hi],
        "survival_seeds": per_seed,
        "survival_std": float(np.std(per_seed)),
        "rmse_after": float(np.sqrt(np.mean(err))) if err else float("nan"),
        "median_hz": float(np.median(hz)) if hz.size else float("nan"),
    }


def summarise_records(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of push.json from per-trial records: one per (controller, kick), with the paired
    comparisons ``vs_expert`` / ``vs_policy`` (counts and exact McNemar p on the shared trials)."""
    cells: dict[tuple[str, float], dict[int, dict[str, Any]]] = {}
    for r in records:
        if not r.get("fell_before"):
            cells.setdefault((r["controller"], r["kick"]), {})[r["trial"]] = r
    rows = []
    for (name, kick), by_trial in cells.items():
        recs = [by_trial[i] for i in sorted(by_trial)]
        trials = [Trial(r["survived"], [r["err_sq_sum"] / max(1, r["err_steps"])] * r["err_steps"],
                        [1.0 / r["median_hz"]] * max(1, r["steps_after"]), r["trial"]) for r in recs]
        row = summarise(name, recs[0]["task"], kick, trials, [r["group"] for r in recs])
        fall = [r["fall_step"] for r in recs if r["fall_step"] is not None]
        row["fall_step_median"] = float(np.median(fall)) if fall else None
        if row["task"] == "keepout":  # fraction of all steps (alive or not) spent inside the disc
            row["inside_fraction"] = float(sum(r.get("inside_steps", 0) for r in recs)
                                           / max(1, sum(r["steps_after"] for r in recs)))
        for ref in ("expert", "policy"):
            base = cells.get((ref, kick))
            if base is None or ref == name:
                continue
            shared = sorted(set(base) & set(by_trial))
            if shared:
                row[f"vs_{ref}"] = compare([base[i]["survived"] for i in shared],
                                           [by_trial[i]["survived"] for i in shared])
        rows.append(row)
    return rows


def read_trials(path: Path) -> list[dict[str, Any]]:
    """The records of ``push_trials.jsonl`` (a half-written last line is dropped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` as JSON to ``path`` through a temporary name."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(rows, indent=1))
    tmp.replace(path)


def mppi_config(cfg: PushEvalConfig, name: str, seed: int) -> MPPIConfig:
    """The MPPI config of controller ``name``: its preset with ``cfg.planner``'s knobs. A controller that
    does not plan (the expert, π_θ) gets its preset alone: the knobs are the planners', and checking them
    against a preset nobody plans with would reject valid runs (``--oracle-preset long --knots 4``)."""
    preset = cfg.oracle_preset if name == "oracle" else cfg.preset
    if name not in PLANNERS:
        return MPPIConfig.preset(preset, seed=seed)
    return cfg.planner.mppi(preset, seed=seed)


def label_of(cfg: PushEvalConfig, name: str) -> str:
    """The row name of controller ``name``: planners get ``--label`` appended."""
    return name + (cfg.label if name in PLANNERS else "")


def _load(cfg: PushEvalConfig, name: str) -> Components:
    root = cfg.checkpoints or Path("checkpoints")
    source = LocalSource(root) if root.is_dir() else None
    if source is None and name != "oracle":
        raise UserError(f"no checkpoint directory at {root}")
    return load_components(name, source, want_estimator=not cfg.privileged)


def trial_env(cfg: PushEvalConfig, i: int, driver_comps: Components) -> Go1BatchEnv:
    """The env of trial ``i`` (seed ``cfg.seed + i``; the pre-kick driver's observation)."""
    episode_s = max(cfg.before_s + cfg.after_s, cfg.keepout_s) + 1.0
    return Go1BatchEnv(EnvConfig(num_envs=1, seed=cfg.seed + i, episode_s=episode_s,
                                 obs=obs_config_for(driver_comps),
                                 commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))


def trial_rng(cfg: PushEvalConfig, i: int, magnitude: float) -> np.random.Generator:
    """The generator of trial ``i``'s gait phase and kick side at ``magnitude``."""
    return np.random.default_rng([cfg.seed, i, round(magnitude * 1000)])


def stand_ins(components: dict[str, str]) -> list[str]:
    """The roles of a planner's :meth:`Controller.describe` filled by a stand-in for a missing checkpoint:
    a warm-start policy other than the dreamer's π_θ, or a zero terminal value."""
    out = []
    if components.get("warm_policy", "dreamer") != "dreamer":
        out.append(f"warm-start policy is the {components['warm_policy']} (no dreamer checkpoint)")
    if components.get("value") == "zero":
        out.append("terminal value is zero (no dreamer checkpoint)")
    return out


def evaluate(cfg: PushEvalConfig, name: str, progress: bool = True, trials_path: Path | None = None,
             done: set[tuple[str, float, int]] | None = None) -> list[dict[str, Any]]:
    """Per-trial records of controller ``name`` at every magnitude (appended to ``trials_path`` as
    they finish; trials in ``done`` are skipped)."""
    comps = _load(cfg, name)
    driver_comps = comps if cfg.pre_kick == name else _load(cfg, cfg.pre_kick)
    label = label_of(cfg, name)
    mppi_config(cfg, name, 0)  # bad knobs fail before any trial
    records = []
    for magnitude in cfg.kicks:
        for i in range(cfg.trials):
            if done is not None and (label, float(magnitude), i) in done:
                continue
            seed = cfg.seed + i
            env = trial_env(cfg, i, driver_comps)
            disc = KeepOut((1e6, 1e6), cfg.keepout_radius, cfg.keepout_weight) if cfg.task == "keepout" else None
            ctrl = Controller(name, comps, mppi_config(cfg, name, seed), env, privileged=cfg.privileged, keepout=disc)
            driver = ctrl if cfg.pre_kick == name else Controller(
                cfg.pre_kick, driver_comps, mppi_config(cfg, cfg.pre_kick, seed), env, privileged=cfg.privileged)
            rng = trial_rng(cfg, i, magnitude)
            try:
                t = (run_keepout_trial(env, ctrl, cfg, index=i) if cfg.task == "keepout"
                     else run_trial(env, ctrl, cfg, magnitude, rng, driver, index=i))
            finally:
                ctrl.close()
                if driver is not ctrl:
                    driver.close()
            rec = trial_record(label, cfg.task, magnitude, t, cfg, i % cfg.seeds)
            rec["preset"] = cfg.oracle_preset if name == "oracle" else (cfg.preset if name in DYNAMICS else "")
            rec["planner"] = cfg.planner.describe() if name in PLANNERS else ""
            rec["terminal_value"] = ctrl.terminal if name in PLANNERS else ""
            rec["components"] = ctrl.describe() if name in PLANNERS else {}
            if name in PLANNERS and not records:  # once per controller: what stood in, visibly
                for text in stand_ins(rec["components"]):
                    print(f"loco eval-push: warning: {label}: {text}", file=sys.stderr, flush=True)
            records.append(rec)
            if trials_path is not None:
                trials_path.parent.mkdir(parents=True, exist_ok=True)
                with trials_path.open("a") as f:
                    f.write(json.dumps(rec) + "\n")
            if progress:
                print(json.dumps({k: rec[k] for k in ("controller", "kick", "trial", "survived", "fall_step",
                                                      "median_hz")}), file=sys.stderr, flush=True)
    return records


def run(cfg: PushEvalConfig) -> list[dict[str, Any]]:
    """Evaluate every controller; rows (and trials) are written as they finish when ``cfg.out`` is set."""
    if cfg.trials < 1 or cfg.seeds < 1 or cfg.before_s < 0 or cfg.after_s <= 0 or not cfg.kicks:
        raise UserError("--trials and --seeds must be >= 1, --before-s >= 0, --after-s > 0, --kicks non-empty")
    if any(k < 0 for k in cfg.kicks):
        raise UserError("--kicks must be >= 0")
    for name in cfg.controllers:
        if name in PLANNERS:
            mppi_config(cfg, name, 0)
    torch.set_num_threads(max(1, cfg.threads))
    if cfg.task == "keepout":
        if cfg.keepout_radius <= 0 or cfg.keepout_weight <= 0 or cfg.keepout_s <= 0:
            raise UserError("--keepout-radius, --keepout-weight and --keepout-s must be > 0")
        cfg = replace(cfg, kicks=(0.0,))
    stem = cfg.task
    path = None if cfg.out is None else cfg.out / f"{stem}.json"
    trials_path = None if cfg.out is None else cfg.out / f"{stem}_trials.jsonl"
    records: list[dict[str, Any]] = []
    if trials_path is not None:
        if cfg.append:
            records = read_trials(trials_path)
        elif trials_path.is_file():
            trials_path.unlink()
    done = {(r["controller"], float(r["kick"]), int(r["trial"])) for r in records
            if r["controller"] in {label_of(cfg, n) for n in cfg.controllers} and r["trial"] < cfg.trials}
    names = {(label_of(cfg, n), float(k)) for n in cfg.controllers for k in cfg.kicks}
    for name in cfg.controllers:
        t0 = time.perf_counter()
        records += evaluate(cfg, name, trials_path=trials_path, done=done)
        if path is not None:
            write_rows(path, summarise_records(records))
        print(f"{label_of(cfg, name)}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    rows = summarise_records([r for r in records if (r["controller"], float(r["kick"])) in names
                              and r["trial"] < cfg.trials])
    for row in rows:
        print(json.dumps(row), flush=True)
    if path is not None:
        write_rows(path, summarise_records(records))
        path.with_suffix(".config.json").write_text(json.dumps(asdict(cfg), default=str, indent=1))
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
