"""``loco plan``: closed-loop MPPI over the learned dreamer (or the expert / the MuJoCo oracle).

For each ``--variant``, runs ``--episodes`` episodes of ``--seconds`` in MuJoCo (``Go1BatchEnv``
with one robot) over a command schedule split evenly over the episode (default: 0.5 m/s forward,
then forward while turning, then lateral), planning every control step from the estimator's state
(or ``--privileged`` true canonical state). Checkpoints come from ``--checkpoints DIR`` (default
``<run>/checkpoints`` when a run folder is given) or, with ``--from-zenoh``, from
``loco serve-checkpoints`` (sha256 verified either way); ``--follow`` switches to each newer
``latest`` between episodes. Every stand-in for a missing checkpoint (true state for the estimator,
the PD law for the actuator net, closed-form reward, another warm-start policy) is a warning on
stderr and listed under ``fallbacks`` in the record (and so in ``loco report``).

Per variant it prints a table row (stderr) and one JSON line (stdout) with the tracking RMSE
(body-frame linear velocity xy, yaw rate), fall rate, mean return and the controller frequency per
step (median, p25, p75, min, max); ``--out DIR`` (default ``<run>/plan``) also writes the record
with per-episode details, ``--rrd FILE`` (default ``<run>/plan/<variant>.rrd``) a Rerun trace.

Example::

    loco plan runs/<id> --variant lnn_fd bnn oracle --preset realtime --seconds 6
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
import tyro
from tqdm import tqdm
from tyro.conf import Positional

from learners.registry import DYNAMICS_VARIANTS, PlanVariant
from learners.store import read_manifest
from pipeline.bus import BusConfig, open_session
from pipeline.cliutil import emit, entry_point, parse
from pipeline.errors import UserError
from pipeline.runfolder import sub
from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig, PushKind, RandomizationConfig, with_pushes
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.frames import to_heading_frame
from planners.controller import Controller, StepInfo, obs_config_for, warm_policy
from planners.loading import Components, LocalSource, Source, ZenohSource, load_components
from planners.mppi import PresetName
from planners.options import PlannerOptions
from planners.rerun_trace import PlanTrace

Variant = PlanVariant

DEFAULT_SCHEDULE: tuple[tuple[float, float, float], ...] = ((0.5, 0.0, 0.0), (0.5, 0.0, 0.5), (0.0, 0.3, 0.0))


@dataclass(frozen=True)
class PlanConfig:
    """``loco plan``: closed-loop planning episodes in MuJoCo with an evaluation record."""

    run: Annotated[Positional[Path | None], tyro.conf.arg(metavar="RUN")] = None
    """The run folder ``runs/<id>``: checkpoints from ``<run>/checkpoints``, records and traces to ``<run>/plan``."""
    variant: tuple[Variant, ...] = ("lnn_fd",)
    """Model(s) to plan with: a dynamics variant, ``expert`` (the PPO policy alone), ``policy`` (the
    cloned π_θ alone, the planner's warm start: does planning add anything?) or ``oracle`` (MPPI with
    MuJoCo as the model)."""
    preset: PresetName | None = None
    """MPPI preset; default ``default`` (``oracle`` for the oracle)."""
    checkpoints: Path | None = None
    """Local checkpoint root (``<root>/<variant>/<version>/``; default ``<run>/checkpoints``, else ``checkpoints``)."""
    from_zenoh: bool = False
    """Fetch checkpoints from ``loco serve-checkpoints`` instead of ``--checkpoints``."""
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)
    """Zenoh session options (with ``--from-zenoh``)."""
    version: str = "latest"
    """Dynamics checkpoint version (an int or ``latest``)."""
    follow: bool = False
    """Between episodes, switch to a newer ``latest`` dynamics checkpoint when one appears."""
    fetch_timeout: float = 10.0
    """Seconds to wait for a checkpoint over Zenoh."""
    cache_dir: Path | None = None
    """Where fetched checkpoints are written (default ``<run>/plan/fetched``, else ``.cache/checkpoints``)."""
    privileged: bool = False
    """Plan from the true canonical state instead of the estimator's."""
    episodes: int = 1
    """Episodes per variant."""
    seconds: float = 6.0
    """Length of each episode (s); the schedule is split evenly over it."""
    schedule: tuple[tuple[float, float, float], ...] = DEFAULT_SCHEDULE
    """Commands (vx, vy, wz) applied in equal parts of each episode."""
    rrd: Path | None = None
    """Write a Rerun recording here (default with a run folder: ``<run>/plan/<variant>.rrd``)."""
    out: Path | None = None
    """Directory for the JSON evaluation records (default ``<run>/plan`` with a run folder)."""
    seed: int = 0
    """Seed of the env (initial yaw, joint noise) and of the planner's noise."""
    planner: Annotated[PlannerOptions, tyro.conf.OmitArgPrefixes] = field(default_factory=PlannerOptions)
    """MPPI knobs on top of the preset (``--horizon``, ``--samples``, ``--terminal-value``, ...)."""
    push: PushKind = "none"
    """Random pushes during the episodes: ``force`` impulses or ``kick`` base-velocity changes
    (for a fixed kick schedule and survival rates use ``loco eval-push``)."""
    push_interval_s: float = 4.0
    """Mean time between pushes (s), with ``--push``."""
    threads: int = 1
    """torch threads (the machines are shared)."""
    allow_random: bool = False
    """Plan with untrained models where checkpoints are missing (for smoke tests)."""


def command_at(schedule: tuple[tuple[float, float, float], ...], t: float, seconds: float) -> np.ndarray:
    """The scheduled command (3,) at time ``t`` of an episode of ``seconds``."""
    k = min(int(t / seconds * len(schedule)), len(schedule) - 1)
    return np.asarray(schedule[k], dtype=np.float64)


def hz_stats(seconds_per_step: list[float]) -> dict[str, float]:
    """Frequency statistics ``median_hz, p25_hz, p75_hz, min_hz, max_hz`` of per-step times."""
    if not seconds_per_step:
        return {k: float("nan") for k in ("median_hz", "p25_hz", "p75_hz", "min_hz", "max_hz")}
    hz = 1.0 / np.maximum(np.asarray(seconds_per_step), 1e-9)
    return {
        "median_hz": float(np.median(hz)),
        "p25_hz": float(np.percentile(hz, 25)),
        "p75_hz": float(np.percentile(hz, 75)),
        "min_hz": float(hz.min()),
        "max_hz": float(hz.max()),
    }


def to_world(xyz: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Heading-frame points (..., 3) -> world, for the frame ``origin`` = (x, y, yaw)."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    out = np.array(xyz, dtype=np.float64)
    out[..., 0] = c * xyz[..., 0] - s * xyz[..., 1] + origin[0]
    out[..., 1] = s * xyz[..., 0] + c * xyz[..., 1] + origin[1]
    return out


PRED_NAMES = ("height", "roll", "pitch", "vx", "vy", "yaw_rate")
_PRED_INDEX = {"height": 2, "roll": 3, "pitch": 4, "vx": 18, "vy": 19, "yaw_rate": 23}


class Evaluator:
    """Runs episodes for one variant and accumulates the record."""

    def __init__(self, cfg: PlanConfig, variant: str, source: Source | None, trace: PlanTrace | None) -> None:
        self.cfg, self.variant, self.source, self.trace = cfg, variant, source, trace
        self.preset = cfg.preset or ("oracle" if variant == "oracle" else "default")
        self.mppi = cfg.planner.mppi(self.preset, seed=cfg.seed)
        self.comps = self._load()
        self.global_step = 0
        self.fallbacks: list[str] = []
        """Stand-ins for missing checkpoints, one sentence each (warned on stderr, kept in the record)."""

    def _load(self) -> Components:
        return load_components(self.variant, self.source, self.cfg.version, self.cfg.allow_random,
                               want_estimator=not self.cfg.privileged)

    def _make(self) -> tuple[Go1BatchEnv, Controller]:
        env_cfg = EnvConfig(num_envs=1, seed=self.cfg.seed, episode_s=self.cfg.seconds,
                            obs=obs_config_for(self.comps), commands=CommandConfig(resample_s=1e12, zero_prob=0.0),
                            randomization=with_pushes(RandomizationConfig(), self.cfg.push, self.cfg.push_interval_s))
        env = Go1BatchEnv(env_cfg)
        return env, Controller(self.variant, self.comps, self.mppi, env, privileged=self.cfg.privileged)

    def _maybe_follow(self) -> str | None:
        """Reload when the source's latest dynamics checkpoint is newer; returns an event text."""
        if self.source is None or self.variant not in DYNAMICS_VARIANTS:
            return None
        path = self.source.resolve(self.variant, "latest")
        if path is None:
            return None
        newest = read_manifest(path).version
        current = self.comps.origin.get("dynamics", "")
        have = int(current.split("/")[1].split()[0]) if current.count("/") else -1
        if newest <= have:
            return None
        self.comps = self._load()
        return f"switched {self.variant} to version {newest} ({self.comps.origin['dynamics']})"

    def run(self) -> dict[str, Any]:
        cfg = self.cfg
        env, ctrl = self._make()
        lin_sq, yaw_sq, plan_s, control_s, plan_cpu, episodes = [], [], [], [], [], []
        bar = tqdm(total=cfg.episodes * round(cfg.seconds / env.ctrl_dt), desc=f"plan {self.variant}", unit="step",
                   disable=None, dynamic_ncols=True, leave=False)
        for ep in range(cfg.episodes):
            if cfg.follow and ep > 0:
                text = self._maybe_follow()
                if text:
                    ctrl.close()
                    env, ctrl = self._make()
                    self._event(text)
            env.reset()
            ctrl.reset()
            self._event(f"{self.variant} episode {ep} starts ({self.comps.origin.get('dynamics', self.variant)})")
            ep_return, fell, steps = 0.0, False, round(cfg.seconds / env.ctrl_dt)
            for k in range(steps):
                cmd = command_at(cfg.schedule, k * env.ctrl_dt, cfg.seconds)
                env.set_commands(cmd)
                env.obs[:, COMMAND_SLICE] = cmd
                info = ctrl.act(trace=self.trace is not None)
                qpos0, qvel0 = env.qpos[0].copy(), env.qvel[0].copy()
                out = env.step(info.action[None])
                ctrl.observe(qpos0, qvel0, info.action)
                v = out.privileged[0]
                lin_sq.append(float(np.sum((cmd[:2] - v[:2]) ** 2)))
                yaw_sq.append(float((cmd[2] - v[5]) ** 2))
                plan_s.append(info.plan_s)
                control_s.append(info.control_s)
                plan_cpu.append(info.plan_cpu_s)
                ep_return += float(out.reward[0])
                if self.trace is not None:
                    self._log(env, out, info, cmd, k)
                self.global_step += 1
                bar.update()
                if out.terminated[0]:
                    fell = True
                    self._event(f"{self.variant} episode {ep}: fell at t={k * env.ctrl_dt:.2f} s", "WARN")
                    break
            episodes.append({"episode": ep, "return": ep_return, "fell": fell, "steps": k + 1,
                             "dynamics": self.comps.origin.get("dynamics", self.variant)})
        bar.close()
        ctrl_desc = ctrl.describe()
        ctrl.close()
        record: dict[str, Any] = {
            "variant": self.variant,
            "preset": self.preset,
            "weights": "trained" if self.variant in ("expert", "policy", "oracle") else self.comps.weights,
            "privileged": ctrl.privileged,
            "episodes": cfg.episodes,
            "seconds": cfg.seconds,
            "steps": len(plan_s),
            "rmse_lin_vel_xy": float(np.sqrt(np.mean(lin_sq))),
            "rmse_yaw_rate": float(np.sqrt(np.mean(yaw_sq))),
            "fall_rate": float(np.mean([e["fell"] for e in episodes])),
            "return_mean": float(np.mean([e["return"] for e in episodes])),
            **hz_stats(control_s),
            "plan_median_hz": hz_stats(plan_s)["median_hz"],
            "plan_cpu_median_hz": hz_stats(plan_cpu)["median_hz"],
            "components": ctrl_desc,
            "fallbacks": self.fallbacks,
        }
        self.details = {"record": record, "episodes": episodes, "control_s": control_s, "plan_s": plan_s,
                        "mppi": self.mppi.__dict__}
        return record

    def _event(self, text: str, level: str = "INFO") -> None:
        if self.trace is not None:
            self.trace.event(text, level)

    def _log(self, env: Go1BatchEnv, out: Any, info: StepInfo, cmd: np.ndarray, k: int) -> None:
        trace = self.trace
        assert trace is not None
        trace.set_time(self.global_step, self.global_step * env.ctrl_dt)
        trace.log_robot(env.datas[0])
        v = out.privileged[0]
        trace.log_scalars("plots/velocity", {"cmd_vx": cmd[0], "actual_vx": v[0], "cmd_vy": cmd[1],
                                             "actual_vy": v[1], "cmd_wz": cmd[2], "actual_wz": v[5]})
        trace.log_scalars("plots", {"hz": 1.0 / max(info.control_s, 1e-9)})
        plan = info.plan
        if plan is None:
            return
        trace.log_scalars("plots", {"return": plan.best_return})
        trace.log_plan(None if plan.plan_xyz is None else to_world(plan.plan_xyz, info.origin),
                       None if plan.sample_xyz is None else to_world(plan.sample_xyz, info.origin))
        if plan.predicted is not None:
            from pipeline.sim.state import mujoco_to_generalized

            q, qd = mujoco_to_generalized(out.next_qpos[0], out.next_qvel[0])
            qa, qda, _ = to_heading_frame(q, qd, info.origin)
            actual = np.concatenate([qa, qda])
            values: dict[str, float] = {}
            for name in PRED_NAMES:
                i = _PRED_INDEX[name]
                values[f"{name}_pred"] = float(plan.predicted[0, i])
                values[f"{name}_actual"] = float(actual[i])
            trace.log_scalars("plots/prediction", values)


def print_table(records: list[dict[str, Any]]) -> None:
    """One row per variant, to stderr."""
    cols = [("variant", "{:<9}"), ("preset", "{:<9}"), ("weights", "{:<8}"), ("rmse_lin_vel_xy", "{:>8.3f}"),
            ("rmse_yaw_rate", "{:>8.3f}"), ("fall_rate", "{:>5.2f}"), ("return_mean", "{:>8.3f}"),
            ("median_hz", "{:>7.1f}"), ("p25_hz", "{:>7.1f}"), ("p75_hz", "{:>7.1f}"), ("min_hz", "{:>7.1f}"),
            ("max_hz", "{:>7.1f}")]
    heads = ["variant", "preset", "weights", "rmse_v", "rmse_wz", "fall", "return", "hz_med", "hz_p25",
             "hz_p75", "hz_min", "hz_max"]
    rows = [[fmt.format(r[c]) for c, fmt in cols] for r in records]
    widths = [max([len(h)] + [len(row[i]) for row in rows]) for i, h in enumerate(heads)]
    print("  ".join(h.rjust(w) for h, w in zip(heads, widths)), file=sys.stderr)
    for row in rows:
        print("  ".join(v.rjust(w) for v, w in zip(row, widths)), file=sys.stderr)


def resolve_paths(cfg: PlanConfig) -> PlanConfig:
    """Fill the run-folder defaults: ``<run>/checkpoints``, ``<run>/plan`` (records, traces, fetched)."""
    from dataclasses import replace

    if cfg.run is None:
        return replace(cfg, checkpoints=cfg.checkpoints or Path("checkpoints"),
                       cache_dir=cfg.cache_dir or Path(".cache/checkpoints"))
    if not cfg.run.is_dir():
        raise UserError(f"{cfg.run}: not a run folder")
    plan = sub(cfg.run, "plan")
    return replace(cfg, checkpoints=cfg.checkpoints or sub(cfg.run, "checkpoints"), out=cfg.out or plan,
                   cache_dir=cfg.cache_dir or plan / "fetched")


def rrd_path(cfg: PlanConfig, variant: str) -> Path | None:
    """The Rerun trace of ``variant``: ``--rrd`` (one per variant when several), else ``<run>/plan/<variant>.rrd``."""
    if cfg.rrd is not None:
        return cfg.rrd if len(cfg.variant) == 1 else cfg.rrd.with_name(f"{cfg.rrd.stem}_{variant}.rrd")
    return None if cfg.run is None else sub(cfg.run, "plan") / f"{variant}.rrd"


def fallbacks(cfg: PlanConfig, variant: str, comps: Components) -> list[str]:
    """One sentence per stand-in for a missing checkpoint (with the command that trains the real one)."""
    run = str(cfg.run) if cfg.run is not None else "RUN"
    warm = warm_policy(comps)[1]
    out: list[str] = []
    if variant in DYNAMICS_VARIANTS:
        if comps.estimator is None and not cfg.privileged:
            out.append(f"no estimator checkpoint: planning from the TRUE simulator state (privileged); "
                       f"train one with `loco learn {run} --variant estimator`, or pass --privileged to mean it")
        if comps.actuator is None:
            out.append(f"no actuator checkpoint: rollouts use the PD law instead of the actuator net; "
                       f"train one with `loco learn {run} --variant actuator`")
        if comps.dreamer is None:
            out.append(f"no dreamer checkpoint: closed-form tracking reward, zero terminal value; "
                       f"train one with `loco learn {run} --variant dreamer`")
    if variant in (*DYNAMICS_VARIANTS, "oracle") and warm != "dreamer":
        out.append(f"MPPI warm-starts from the {'scripted trot' if warm == 'trot' else warm} (no dreamer policy π_θ)")
    return out


def make_source(cfg: PlanConfig) -> tuple[Source | None, Any]:
    """The checkpoint source and the Zenoh session to close afterwards (or None)."""
    assert cfg.checkpoints is not None and cfg.cache_dir is not None, "resolve_paths first"
    if cfg.from_zenoh:
        session = open_session(cfg.bus)
        return ZenohSource(session, cfg.cache_dir, cfg.fetch_timeout), session
    if cfg.checkpoints.is_dir():
        return LocalSource(cfg.checkpoints), None
    if not cfg.allow_random and any(v != "oracle" for v in cfg.variant):
        hint = f"; train with `loco learn {cfg.run} --all`" if cfg.run is not None else ""
        raise UserError(f"no checkpoint directory at {cfg.checkpoints}{hint}")
    return None, None


def _warn(text: str) -> None:
    print(f"loco plan: warning: {text}", file=sys.stderr, flush=True)


def run(cfg: PlanConfig) -> list[dict[str, Any]]:
    """Evaluate every variant of ``cfg``; returns the records (also written / traced per ``cfg``).

    With several variants, one whose checkpoint is missing is a warning and skipped; with one, an error.
    """
    if cfg.episodes < 1 or cfg.seconds <= 0:
        raise UserError("--episodes must be >= 1 and --seconds > 0")
    cfg = resolve_paths(cfg)
    torch.set_num_threads(max(1, cfg.threads))
    source, session = make_source(cfg)
    records = []
    try:
        for variant in cfg.variant:
            trace = None
            path = rrd_path(cfg, variant)
            try:
                ev = Evaluator(cfg, variant, source, trace=None)
            except UserError as err:
                if len(cfg.variant) == 1:
                    raise
                _warn(f"{variant} skipped: {err}")
                continue
            desc = ev.comps.origin
            used = ", ".join(f"{k} {v}" for k, v in desc.items() if v != "absent")
            print(f"loco plan: {variant} uses {used or 'no checkpoints'}", file=sys.stderr, flush=True)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                model = Go1BatchEnv(EnvConfig(num_envs=1)).model
                trace = PlanTrace(path, model, application_id=f"loco_plan_{variant}")
                ev.trace = trace
            ev.fallbacks = fallbacks(cfg, variant, ev.comps)
            for text in ev.fallbacks:
                _warn(f"{variant}: {text}")
            try:
                record = ev.run()
            finally:
                if trace is not None:
                    trace.close()
            records.append(record)
            emit(record)
            if cfg.out is not None:
                cfg.out.mkdir(parents=True, exist_ok=True)
                final = cfg.out / f"plan_{variant}_{ev.preset}.json"
                tmp = final.with_name(f".{final.name}.tmp")
                tmp.write_text(json.dumps(ev.details, indent=1))
                tmp.replace(final)
    finally:
        if session is not None:
            session.close()
    if not records:
        raise UserError(f"none of the variants {', '.join(cfg.variant)} has its checkpoints; train with "
                        f"`loco learn {cfg.run or 'RUN'} --all`")
    print_table(records)
    return records


@entry_point("loco plan")
def main(argv: list[str]) -> int:
    """``loco plan [options]``."""
    cfg = parse(PlanConfig, argv, "loco plan", description=__doc__.split("\n\n")[0])
    run(cfg)
    return 0
