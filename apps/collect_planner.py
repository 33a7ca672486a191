"""``loco collect-planner``: a collector whose robots the MPPI planner drives, recorded like expert data.

Each control step, every robot's action comes from the planner's own closed loop (``loco plan``'s
controller: the estimator's state, MPPI over a learned dynamics variant with the dreamer heads,
``planners.collect.PlannerPolicy``); the env, batching, sequence numbers, lifecycle events, linger,
spool and Ctrl-C handling are ``loco collect``'s (``collectors.main.collect`` with the policy
injected). ``policy_action`` holds the planner's applied action (before ``--noise``), the batch
header's ``policy_id`` names the planner, e.g. ``planner:bnn/0+dreamer/0+realtime``. The archive a
recorder writes from it reads like any other (``loco info``, ``loco learn``): planner-collected
episodes to retrain the dreamer's value on the states the planner visits (PIP-Loco).

This verb lives in ``apps`` because it joins two rooms that may not import each other
(``collectors`` runs the loop, ``planners`` plans; DESIGN.md). ``loco launch --policy planner``
starts it in place of ``loco collect``.

Example::

    loco collect-planner --run-id p0 --checkpoints runs/demo/checkpoints --variant bnn --envs 2 \\
        --transitions 2000 --push kick --push-interval-s 3
"""

from __future__ import annotations

import contextlib
import faulthandler
import io
import signal
import sys
from dataclasses import dataclass, field, replace
from typing import Annotated, Any

import tyro

from collectors.main import CollectConfig, StopFlag, check_config, collect, finish
from collectors.policies import CollectorPolicy, PolicyInfo
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from planners.collect import PlannerPolicyConfig, load_planner_policy


@dataclass(frozen=True)
class CollectPlannerConfig:
    """Run a collector driven by the MPPI planner's closed loop (``--policy`` and ``--checkpoint`` are
    ``loco collect``'s and not used here: the planner is ``--variant`` from ``--checkpoints``)."""

    collect: Annotated[CollectConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=CollectConfig)
    planner: Annotated[PlannerPolicyConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=PlannerPolicyConfig)


def check(cfg: CollectPlannerConfig) -> None:
    """Raise :class:`UserError` for options this verb cannot run with (before anything is loaded)."""
    if cfg.collect.checkpoint is not None:
        raise UserError("--checkpoint names an expert for `loco collect`; the planner's models come from "
                        "--checkpoints ROOT")
    if cfg.collect.policy != CollectConfig.policy:
        raise UserError("--policy is `loco collect`'s; the planner drives the robots here (choose it with --variant)")
    check_config(cfg.collect)


def planner_collector_policy(cfg: CollectPlannerConfig) -> CollectorPolicy:
    """The planner wrapped as a collector policy (exploration noise ``--noise`` on top, as for the expert)."""
    base = load_planner_policy(cfg.planner, seed=cfg.collect.seed)
    policy_id = base.policy_id + (f"+noise{cfg.collect.noise:g}" if cfg.collect.noise > 0 else "")
    info = PolicyInfo(policy_id, base.obs_config, base.checkpoint)
    return CollectorPolicy(base, info, cfg.collect.envs, cfg.collect.noise, cfg.collect.seed)


def run(cfg: CollectPlannerConfig, stop: StopFlag | None = None) -> dict[str, Any]:
    """Collect with the planner; ``loco collect``'s summary plus ``planner_median_hz`` (per robot-step)."""
    check(cfg)
    policy = planner_collector_policy(cfg)
    try:
        summary = collect(replace(cfg.collect, policy=CollectConfig.policy), stop, policy)
    finally:
        base: Any = policy.base
        hz = base.median_hz()
        base.close()
    summary["planner_median_hz"] = round(hz, 1)
    return summary


@entry_point("loco collect-planner")
def main(argv: list[str]) -> int:
    """``loco collect-planner``: prints one JSON summary line on stdout (exit status as ``loco collect``)."""
    cfg = parse(CollectPlannerConfig, argv, "loco collect-planner", description=__doc__.split("\n\n")[0])
    check(cfg)
    with contextlib.suppress(AttributeError, ValueError, io.UnsupportedOperation):  # stderr without a descriptor
        faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 <pid>` dumps stacks
    stop = StopFlag()
    stop.install()
    return finish(cfg.collect, run(cfg, stop))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
