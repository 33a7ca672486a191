"""``loco demo``: the whole pipeline, end to end, at a chosen scale.

1. ``loco launch``: a recorder and two collectors running the shipped expert (with exploration
   noise) over Zenoh on loopback -> an MCAP archive ``<out>/<run_id>/``;
2. ``loco learn --all`` offline from that archive (every dynamics variant, the estimator, the
   actuator network, the dreamer heads; several seeds at ``paper`` scale) -> ``<run>/checkpoints``;
3. ``loco serve-checkpoints`` on loopback;
4. ``loco plan`` for every variant and the expert baseline, pulling checkpoints over Zenoh, each
   with a Rerun trace -> ``<run>/plan/``;
5. ``loco eval-dynamics`` on held-out episodes -> ``<run>/eval/``;
6. ``loco report`` -> ``<run>/report/report.md`` and figures.

Every step is a separate ``loco`` process (as a user would run them); the demo prints where
everything went and how to look at it. ``--from-archive runs/<id>`` skips collection and retrains
offline from an existing archive.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from learners import registry
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError

PLAN_VARIANTS = tuple(v for v in registry.PLAN_VARIANTS if v != "oracle")
"""What the demo plans with: every controller but the oracle (MuJoCo as the model runs at 1-2 Hz)."""


@dataclass(frozen=True)
class Scale:
    """Sizes of one demo scale."""

    envs: int
    transitions: int  # per collector
    learn_steps: int
    seeds: tuple[int, ...]
    plan_seconds: float
    horizons: tuple[int, ...]
    sample_efficiency: bool
    sizes: tuple[int, ...] = ()
    se_steps: int = 300
    episode_s: float = 20.0
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    dreamer_steps: int | None = None  # default: learn_steps
    plan_episodes: int = 1


SCALES: dict[str, Scale] = {
    # short episodes and larger held-out shares so a tiny archive still has test episodes
    "smoke": Scale(envs=2, transitions=1200, learn_steps=40, seeds=(0,), plan_seconds=1.0, horizons=(1, 5, 10),
                   sample_efficiency=False, episode_s=2.0, val_fraction=0.2, test_fraction=0.3),
    "demo": Scale(envs=8, transitions=16000, learn_steps=600, seeds=(0,), plan_seconds=6.0,
                  horizons=(1, 5, 10, 25, 50), sample_efficiency=True, sizes=(1000, 5000), se_steps=200,
                  dreamer_steps=3000),
    "paper": Scale(envs=16, transitions=60000, learn_steps=3000, seeds=(0, 1, 2), plan_seconds=10.0,
                   horizons=(1, 5, 10, 25, 50), sample_efficiency=True, sizes=(1000, 10000, 100000), se_steps=1500,
                   dreamer_steps=6000, plan_episodes=3),
}


@dataclass(frozen=True)
class DemoConfig:
    """Run the whole pipeline: collect over Zenoh, record MCAP, learn offline, plan, report."""

    scale: Literal["smoke", "demo", "paper"] = "demo"
    """smoke: under 3 minutes (tests); demo: about 15 minutes; paper: the full-size experiment."""
    out: Path = Path("runs")
    """Everything goes under ``<out>/<run_id>/``."""
    run_id: str | None = None
    """Run id (default ``demo-<scale>-<timestamp>``)."""
    from_archive: Path | None = None
    """Skip collection: retrain offline from this existing run directory."""
    policy: Literal["expert", "scripted"] = "expert"
    """Collectors' policy; ``expert`` falls back to ``scripted`` if no expert checkpoint is shipped."""
    noise: float = 0.1
    """Exploration noise std of the collectors."""
    plan: bool = True
    """Run the planner step."""


class Steps:
    """Runs ``loco`` subcommands as child processes, logging each to ``<run>/logs``."""

    def __init__(self, run_dir: Path) -> None:
        self.logs = run_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.timings: dict[str, float] = {}

    def run(self, name: str, args: list[str], check: bool = True) -> str:
        """Run ``loco <args>``; returns its stdout. Non-zero exit -> UserError naming the log."""
        start = time.monotonic()
        print(f"[demo] {name}: loco {' '.join(args)}", flush=True)
        log = self.logs / f"{name}.log"
        with log.open("w") as err:
            proc = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], stdout=subprocess.PIPE,
                                  stderr=err, text=True, env=_child_env())
        self.timings[name] = round(time.monotonic() - start, 1)
        (self.logs / f"{name}.out").write_text(proc.stdout)
        if check and proc.returncode != 0:
            tail = log.read_text().strip().splitlines()[-3:]
            raise UserError(f"step {name} failed (exit {proc.returncode}); see {log}: {' | '.join(tail)}")
        print(f"[demo] {name}: done in {self.timings[name]} s", flush=True)
        return proc.stdout

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        """Start ``loco <args>`` in the background."""
        log = (self.logs / f"{name}.log").open("w")
        return subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], stdout=log, stderr=subprocess.STDOUT,
                                env=_child_env())


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_demo(cfg: DemoConfig) -> dict:
    """Everything ``loco demo`` does; returns the summary it prints."""
    scale = SCALES[cfg.scale]
    started = time.monotonic()
    if cfg.from_archive is not None:
        run_dir = cfg.from_archive
        if not run_dir.is_dir() or not any(run_dir.glob("*.mcap")):
            raise UserError(f"--from-archive {run_dir}: not a run directory with MCAP segments")
        run_id = run_dir.name
    else:
        run_id = cfg.run_id or f"demo-{cfg.scale}-{time.strftime('%Y%m%d-%H%M%S')}"
        run_dir = cfg.out / run_id
    steps = Steps(run_dir)
    ckpt = run_dir / "checkpoints"
    policy = cfg.policy
    from learners.store import locate  # torch: only when the demo runs

    if policy == "expert" and locate(registry.EXPERT) is None:
        print("[demo] no shipped expert checkpoint: collecting with the scripted gait", flush=True)
        policy = "scripted"
    if cfg.from_archive is None:
        launch = ["launch", "--run-id", run_id, "--out", str(cfg.out), "--collectors", "2", "--envs", str(scale.envs),
                  "--policy", policy, "--noise", str(cfg.noise), "--transitions", str(scale.transitions),
                  "--episode-s", str(scale.episode_s), "--no-progress"]
        steps.run("launch", launch)
    steps.run("info", ["info", str(run_dir), "--json"], check=False)
    for seed in scale.seeds:
        steps.run(f"learn_seed{seed}", ["learn", str(run_dir), "--all", "--checkpoints", str(ckpt),
                                        "--seed", str(seed), "--steps", str(scale.learn_steps), "--no-progress",
                                        "--val-fraction", str(scale.val_fraction),
                                        "--test-fraction", str(scale.test_fraction),
                                        "--dreamer-steps", str(scale.dreamer_steps or scale.learn_steps)])
    eval_args = ["eval-dynamics", str(run_dir), "--checkpoints", str(ckpt), "--out",
                 str(run_dir / "eval"), "--seeds", *map(str, scale.seeds), "--horizons", *map(str, scale.horizons)]
    if scale.sample_efficiency:
        eval_args += ["--sample-efficiency", "--sizes", *map(str, scale.sizes), "--se-steps", str(scale.se_steps)]
    steps.run("eval_dynamics", eval_args)
    if cfg.plan:
        port = _free_port()
        server = steps.start("serve_checkpoints", ["serve-checkpoints", "--checkpoints", str(ckpt), "--listen",
                                                   f"tcp/127.0.0.1:{port}"])
        try:
            time.sleep(2.0)
            for variant in PLAN_VARIANTS:
                args = ["plan", "--variant", variant, "--preset", "realtime", "--seconds", str(scale.plan_seconds),
                        "--episodes", str(scale.plan_episodes),
                        "--rrd", str(run_dir / "plan" / f"{variant}.rrd"), "--out", str(run_dir / "plan"),
                        "--from-zenoh", "--connect", f"tcp/127.0.0.1:{port}", "--cache-dir",
                        str(run_dir / "plan" / "fetched")]  # the expert too: the server ships it
                steps.run(f"plan_{variant}", args, check=variant != "expert" or policy == "expert")
        finally:
            _stop(server)
    steps.run("report", ["report", str(run_dir)])
    summary = {
        "run": str(run_dir),
        "scale": cfg.scale,
        "policy": policy,
        "minutes": round((time.monotonic() - started) / 60, 2),
        "steps_s": steps.timings,
        "report": str(run_dir / "report" / "report.md"),
        "traces": sorted(str(p) for p in (run_dir / "plan").glob("*.rrd")),
        "view": f"loco view {run_dir}   |   rerun {run_dir / 'plan' / 'lnn_fd.rrd'}",
    }
    (run_dir / "demo.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


@entry_point("loco demo")
def main(argv: list[str]) -> int:
    """Run the demo and print where everything went."""
    summary = run_demo(parse(DemoConfig, argv, "loco demo"))
    print(json.dumps(summary))
    print(f"\nreport:  {summary['report']}\narchive: {summary['run']}\ntraces:  {len(summary['traces'])} .rrd files"
          f"\nview:    {summary['view']}")
    return 0
