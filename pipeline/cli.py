"""The `loco` command: a lazy dispatcher to each package's entry points.

Subcommands are listed here by name with the module that implements them; nothing is imported
until a subcommand runs, so ``loco --help`` answers without loading torch or MuJoCo. Each entry
point is a function ``main(argv: list[str]) -> int`` that parses its own arguments (with tyro,
from a frozen dataclass config).
"""

from __future__ import annotations

import importlib
import os
import sys

# name -> (module:function, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("apps.demo:main", "run the whole pipeline at demo scale"),
    "sim": ("pipeline.sim.cli:main", "step the Go1 simulation with a policy and print a summary"),
    "bench": ("apps.bench:main", "run a benchmark (sim, pipeline, load, ppo, dynamics, planner); JSON lines"),
    "router": ("pipeline.bus_cli:router_main", "run a Zenoh router for multi-host runs"),
    "collect": ("collectors.main:main", "run a collector: Go1 rollouts published over Zenoh"),
    "collect-planner": ("apps.collect_planner:main", "a collector driven by the MPPI planner's closed loop"),
    "record": ("pipeline.record.recorder:main", "record transition batches from Zenoh into MCAP segments"),
    "launch": ("apps.launch:main", "start a recorder and K collectors on loopback"),
    "info": ("pipeline.archive.info:main", "summarise a run directory or MCAP file"),
    "recover": ("pipeline.archive.recover:main", "rewrite a truncated MCAP segment from its complete chunks"),
    "export": ("pipeline.archive.export:main", "export a run to partitioned Parquet"),
    "ingest": ("pipeline.archive.ingest:main", "merge collectors' spools into a run, exactly once"),
    "reindex": ("pipeline.archive.reindex:main", "rebuild a run's manifest.json from its segments and spools"),
    "train-expert": ("learners.ppo.train:main", "train the PPO expert (asymmetric actor-critic)"),
    "eval-expert": ("learners.ppo.evaluate:main", "evaluate the PPO expert over a command sweep"),
    "convert-expert": ("learners.ppo.checkpoint:main", "rewrite an old-layout expert (latest/actor.pt) into the store"),
    "learn": ("learners.learn:main", "train dynamics variants, estimator, actuator net offline from MCAP"),
    "eval-dynamics": ("learners.eval_dynamics:main", "evaluate dynamics variants on held-out episodes"),
    "serve-checkpoints": ("learners.store:serve_main", "serve checkpoints over a Zenoh queryable"),
    "plan": ("planners.service:main", "closed-loop MPPI planner service with Rerun traces"),
    "eval-push": ("planners.push_eval:main", "survival after sideways kicks / command jumps, per controller"),
    "survival-vs-error": ("planners.survival_error:main",
                          "Spearman ρ of planner push survival against open-loop k-step error, per seed"),
    "report": ("apps.report:main", "write report.md and figures for a run"),
    "view": ("pipeline.view:main", "turn MCAP recordings into a Rerun recording"),
    "replay": ("apps.replay:main", "publish a recording back onto the bus under a new run id"),
}


def _usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = [
        "usage: loco <command> [options]   (loco <command> --help for its options; loco --version)",
        "",
        "Go1 quadruped dynamics learning pipeline: collect, record, learn, plan.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def version() -> str:
    """``loco <version> (git <rev>)``: the installed distribution's version, else the source tree's."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    from pipeline import __version__
    from pipeline.provenance import git_rev

    try:
        v = dist_version("loco")
    except PackageNotFoundError:
        v = __version__
    return f"loco {v} (git {git_rev(short=True)})"


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``loco <command> ...`` to the command's ``main(argv)``, under the one guard for bad
    input (:func:`pipeline.cliutil.guarded`: one stderr line, exit 2; a closed stdout exits quietly)."""
    from pipeline.cliutil import guarded

    return guarded("loco", _dispatch, list(sys.argv[1:] if argv is None else argv))


def _dispatch(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(version())
        return 0
    # stdout carries only a command's JSON: TorchRL's logger writes to stdout unless told otherwise
    os.environ.setdefault("TORCHRL_CONSOLE_STREAM", "stderr")
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"loco: unknown command {name!r}; run `loco --help` for the list", file=sys.stderr)
        return 2
    target, _ = COMMANDS[name]
    module_name, func_name = target.split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            print(f"loco {name}: not available in this build ({module_name} is missing)", file=sys.stderr)
            return 2
        raise
    from pipeline.cliutil import guarded

    try:
        code = guarded(f"loco {name}", getattr(module, func_name), rest)
    except KeyboardInterrupt:
        print(f"loco {name}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
