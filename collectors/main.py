"""``loco collect``: batched Go1 rollouts published over Zenoh as transition batches.

One process steps ``--envs`` robots with a policy, packs ``--batch`` control steps (``batch x envs``
rows) per message and publishes them on ``loco/<run>/tx/<collector>`` with ``seq`` 0, 1, 2, ...
(see :mod:`collectors.publisher`). It stops after ``--transitions`` rows or ``--seconds`` of wall
time, or on SIGINT / SIGTERM, always flushing: the partial batch is published, then the stop event
(with ``last_seq`` and totals), then it lingers until a recorder confirms it has the stop event and
every batch (``loco/<run>/ack/<collector>``), at most ``--linger-s`` seconds, so a recorder can still
fetch missed batches from its cache. The last stdout line is a JSON summary of what it published
(``"acked"``: whether a recorder confirmed). What no recorder confirmed is kept in a local spool
(:mod:`collectors.spool`, ``--spool-dir``): then one stderr line says so and the exit status is 3;
``loco ingest`` merges the spool into the run. A spool write that fails (full disk) is an error: the
summary's ``spool_failed`` / ``lost_seqs`` name the seqs not saved, one stderr line says so, exit 4.

Flow control (``--flow-control``, on by default): the collector never runs more than
``--cache-depth`` batches ahead of what a recorder confirmed durable; it pauses the sim instead, and
after ``--stall-s`` without a new confirmation it stops (reason ``stalled``). So a recorder that stops
writing stops the run rather than losing it: at most the cache depth is at stake, and it is spooled.

Example::

    loco collect --run-id demo --collector-id c0 --envs 4 --policy scripted --transitions 20000
"""

from __future__ import annotations

import contextlib
import faulthandler
import json
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tyro

from collectors.batcher import Batcher
from collectors.policies import CollectorPolicy, PolicyKind, load_policy
from collectors.publisher import CollectorBus, PublishConfig
from collectors.spool import Spool
from pipeline.bus import BusConfig, open_session
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.sim.config import PushKind
from schemas import CURRENT_VERSION, FIELDS_BY_NAME, ID_PATTERN, StartInfo

SPOOLED_EXIT = 3
"""Exit status of a collector that left unconfirmed batches in its spool."""
SPOOL_FAILED_EXIT = 4
"""Exit status of a collector whose spool could not save some batches (full disk, I/O error): the
summary's ``spool_failed`` names them, ``lost`` those no recorder confirmed either."""


@dataclass(frozen=True)
class CollectConfig:
    """Run a collector: Go1 rollouts published over Zenoh."""

    run_id: str = "dev"
    """Run id (key expressions ``loco/<run_id>/...``; directory of the recording)."""
    collector_id: str = "c0"
    """This collector's id, unique within the run."""
    envs: int = 4
    """Robots simulated together."""
    policy: PolicyKind = "scripted"
    """Which policy drives the robots: the PPO expert checkpoint, the scripted trot or random actions."""
    checkpoint: Path | None = None
    """Expert checkpoint: store root, its ``expert/`` dir or a version dir (default: the shipped expert)."""
    noise: float = 0.0
    """Std of Gaussian exploration noise added to each action (the noiseless one goes to policy_action)."""
    batch: int = 64
    """Control steps per published message (a message holds batch x envs rows)."""
    transitions: int | None = None
    """Stop after this many rows (rounded up to whole steps of all envs)."""
    seconds: float | None = None
    """Stop after this much wall time (s)."""
    seed: int = 0
    """Seeds the env, the random policy and the noise."""
    episode_s: float = 20.0
    """Episode length before truncation (s of sim time)."""
    push: PushKind = "none"
    """Pushes while collecting: ``force`` impulses on the trunk or ``kick`` base-velocity changes,
    at random times (so random gait phases); ``none`` disables them."""
    push_interval_s: float = 4.0
    """Mean time between pushes (s), with ``--push``."""
    command_scale: float = 1.0
    """Multiplies the command ranges (vx, vy, wz): > 1 covers commands beyond the expert's range."""
    heartbeat_s: float = 1.0
    """Period of heartbeat events (s)."""
    linger_s: float = 2.0
    """After the stop event, keep the session (and the cache) up until a recorder confirms it has the
    stop and every batch (``loco/<run>/ack/<collector>``), at most this long (s): what a recorder can
    still recover after a late network cut. Without a recorder the collector waits all of it."""
    spool_dir: Path | None = None
    """Where batches no recorder confirmed are kept at exit (an MCAP segment; default
    ``spool/<run_id>/<collector_id>``); merge them into the run with ``loco ingest``."""
    publish: Annotated[PublishConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=PublishConfig)
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)


class StopFlag:
    """Set by SIGINT / SIGTERM; the second signal also cuts the linger short."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signals = 0
        self.hard = threading.Event()

    def __call__(self, signum: int, frame: object) -> None:
        self.signals += 1
        self.event.set()
        if self.signals > 1:
            self.hard.set()

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self)
            signal.signal(signal.SIGTERM, self)


def check_config(cfg: CollectConfig) -> None:
    """Raise :class:`UserError` for arguments a collector cannot run with (before it starts anything)."""
    for name in ("run_id", "collector_id"):
        if not ID_PATTERN.fullmatch(getattr(cfg, name)):
            raise UserError(f"--{name.replace('_', '-')} {getattr(cfg, name)!r} must match {ID_PATTERN.pattern}")
    if cfg.envs < 1 or cfg.batch < 1:
        raise UserError("--envs and --batch must be >= 1")
    if cfg.transitions is not None and cfg.transitions < 1:
        raise UserError("--transitions must be >= 1")
    if cfg.seconds is not None and cfg.seconds <= 0:
        raise UserError("--seconds must be > 0")
    if cfg.push_interval_s <= 0 or cfg.command_scale <= 0:
        raise UserError("--push-interval-s and --command-scale must be > 0")
    if cfg.linger_s < 0 or cfg.heartbeat_s <= 0:
        raise UserError("--linger-s must be >= 0 and --heartbeat-s > 0")
    if cfg.publish.cache_depth < 1 or cfg.publish.queue_size < 1:
        raise UserError("--cache-depth and --queue-size must be >= 1")
    if cfg.publish.stall_s <= 0:
        raise UserError("--stall-s must be > 0")


def collector_env_config(cfg: CollectConfig, obs: Any = None) -> Any:
    """The collector's env config: ``--envs``, seed, episode length, pushes, command ranges, ``obs``."""
    from pipeline.sim.config import CommandConfig, EnvConfig, RandomizationConfig, with_pushes

    c = CommandConfig()
    s = cfg.command_scale
    commands = CommandConfig(vx=(c.vx[0] * s, c.vx[1] * s), vy=(c.vy[0] * s, c.vy[1] * s),
                             wz=(c.wz[0] * s, c.wz[1] * s))
    kw: dict[str, Any] = {} if obs is None else {"obs": obs}
    return EnvConfig(num_envs=cfg.envs, seed=cfg.seed, episode_s=cfg.episode_s, commands=commands,
                     randomization=with_pushes(RandomizationConfig(), cfg.push, cfg.push_interval_s), **kw)


def collect(cfg: CollectConfig, stop: StopFlag | None = None, policy: CollectorPolicy | None = None) -> dict[str, Any]:
    """Run the collector until done; returns the summary that ``main`` prints.

    Args:
        cfg: the collector's options.
        stop: the stop flag (SIGINT / SIGTERM); default a fresh one.
        policy: drive the robots with this policy (for ``cfg.envs`` robots; its ``info`` names it in the
            data and gives the env's observation config) instead of ``cfg.policy`` / ``cfg.checkpoint``:
            how a room above ``collectors`` (``loco collect-planner``) runs its own policy here.
    """
    from pipeline.sim.env import Go1BatchEnv

    check_config(cfg)
    stop = stop or StopFlag()
    if policy is None:
        policy = load_policy(cfg.policy, cfg.checkpoint, cfg.envs, cfg.noise, cfg.seed)
    elif policy.num_envs != cfg.envs:
        raise ValueError(f"the policy drives {policy.num_envs} robots, the collector {cfg.envs}")
    env_cfg = collector_env_config(cfg, policy.info.obs_config)
    env = Go1BatchEnv(env_cfg)
    policy.bind(env)
    reward_terms = tuple(env.reward_terms)
    batcher = Batcher(cfg.envs, cfg.batch, env.obs_dim, len(reward_terms))
    steps_wanted = None if cfg.transitions is None else -(-cfg.transitions // cfg.envs)

    spool = Spool(cfg.spool_dir or Path("spool") / cfg.run_id / cfg.collector_id, cfg.run_id, cfg.collector_id)
    session = open_session(cfg.bus)
    bus: CollectorBus | None = None
    spooled: list[Path] = []
    reason = "done"
    acked = False
    episodes = 0
    steps = 0
    t_start = time.perf_counter()
    try:
        bus = CollectorBus(
            session, cfg.run_id, cfg.collector_id, env.obs_dim, policy.policy_id, reward_terms, cfg.publish
        )
        bus.on_evict = spool.add_batch
        deadline = None if cfg.seconds is None else time.monotonic() + cfg.seconds
        bus.cancel = lambda: stop.event.is_set() or (deadline is not None and time.monotonic() >= deadline)
        bus.event("start", StartInfo(
            schema_version=CURRENT_VERSION, obs_dim=env.obs_dim, obs_extras=tuple(env_cfg.obs.extras()),
            action_dim=int(FIELDS_BY_NAME["action"].resolve_width(env.obs_dim, len(reward_terms)) or 0),
            ctrl_dt=float(env.ctrl_dt),
            sim_dt=float(env_cfg.scene.sim_dt), reward_terms=reward_terms, policy_id=policy.policy_id, envs=cfg.envs,
            batch_steps=cfg.batch, seed=cfg.seed, noise=float(cfg.noise), episode_s=float(cfg.episode_s),
            checkpoint=str(policy.info.checkpoint) if policy.info.checkpoint else None, pid=os.getpid(),
            host=socket.gethostname(),
        ).to_data())
        obs = env.reset()
        policy.reset()
        returns = np.zeros(cfg.envs)
        next_heartbeat = time.monotonic() + cfg.heartbeat_s
        while True:
            if stop.event.is_set():
                reason = "signal"
                break
            if bus.stalled:
                reason = "stalled"
                break
            if steps_wanted is not None and steps >= steps_wanted:
                break
            if deadline is not None and time.monotonic() >= deadline:
                break
            action, clean = policy.act(obs)
            out = env.step(action)
            obs = env.obs
            steps += 1
            batcher.add(out, clean)
            returns += out.reward
            done = np.flatnonzero(out.terminated | out.truncated)
            if len(done):
                policy.reset(done)
                for i in done:
                    bus.event("episode_end", {
                        "env_id": int(i), "episode_id": int(out.episode_id[i]), "length": int(out.step[i]) + 1,
                        "return": float(returns[i]),
                        "reason": "terminated" if out.terminated[i] else "truncated",
                    })
                returns[done] = 0.0
                episodes += len(done)
            if batcher.full and not bus.submit(batcher.take()):
                reason = "signal" if stop.event.is_set() else "stalled" if bus.stalled else "done"
                break  # flow control held the sim and the collector gave up (its rows got no seq)
            now = time.monotonic()
            if now >= next_heartbeat:
                next_heartbeat = now + cfg.heartbeat_s
                elapsed = time.perf_counter() - t_start
                bus.event("heartbeat", {
                    "last_seq": bus.stats.last_seq, "transitions": bus.stats.transitions,
                    "batches": bus.stats.batches, "episodes": episodes, "steps": steps,
                    "transitions_per_s": round(steps * cfg.envs / max(elapsed, 1e-9), 1), "queued": bus.queued,
                })
        if reason != "done" or (deadline is not None and time.monotonic() >= deadline):
            bus.abandon_if_paused()  # a stop by signal / deadline does not wait for a recorder
        if batcher.rows and not bus.submit(batcher.take()) and bus.stalled:
            reason = "stalled"
        bus.flush()
        if bus.stalled:
            reason = "stalled"
        if bus.error is not None:
            raise RuntimeError(f"publishing failed: {bus.error}") from bus.error
    except BaseException as err:
        reason = "error"
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.event("error", {"message": f"{type(err).__name__}: {err}"[:500]})
        raise
    finally:
        if bus is not None:
            bus.flush()
            elapsed = time.perf_counter() - t_start
            stats = bus.stats
            with contextlib.suppress(Exception):
                bus.event("stop", {"last_seq": stats.last_seq, "transitions": stats.transitions, "reason": reason})
            if reason != "error":
                acked = bus.wait_acked(cfg.linger_s, stop.hard)
            bus.close()
            if acked:
                spool.discard()  # everything 0..last_seq is confirmed: nothing to keep
            else:  # what only this collector holds first, then its events, then what a recorder has too
                confirmed = bus.confirmed_seq
                ring = bus.unconfirmed()
                for seq, payload in ring:
                    if seq > confirmed:
                        spool.add_batch(seq, payload)
                for payload in bus.lifecycle:
                    spool.add_event(payload)
                for seq, payload in ring:
                    if seq <= confirmed:
                        spool.add_batch(seq, payload)
            spooled = spool.close()
        session.close()
    stats = bus.stats
    confirmed = bus.confirmed_seq
    lost = sorted(seq for seq in set(spool.failed) if seq > confirmed)
    return {
        "collector": cfg.collector_id,
        "run_id": cfg.run_id,
        "policy_id": policy.policy_id,
        "transitions": stats.transitions,
        "batches": stats.batches,
        "last_seq": stats.last_seq,
        "episodes": episodes,
        "dropped_rows": stats.dropped_rows,
        "seconds": round(elapsed, 3),
        "transitions_per_s": round(stats.transitions / max(elapsed, 1e-9), 1),
        "reason": reason,
        "acked": acked,
        "spooled": spool.batches,
        "spool": [str(p) for p in spooled],
        "spool_failed": _ranges(sorted(set(spool.failed))),
        "spool_error": spool.error,
        "lost": len(lost),
        "lost_seqs": _ranges(lost),
        "confirmed_seq": confirmed,
        "unpublished_rows": stats.unpublished_rows,
        "paused_s": round(stats.paused_s, 3),
    }


def _ranges(seqs: list[int]) -> list[list[int]]:
    """Sorted ints as inclusive ``[first, last]`` runs."""
    out: list[list[int]] = []
    for seq in seqs:
        if out and seq == out[-1][1] + 1:
            out[-1][1] = seq
        else:
            out.append([seq, seq])
    return out


def _ranges_text(ranges: list[list[int]], limit: int = 4) -> str:
    text = ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in ranges[:limit])
    return text + (",..." if len(ranges) > limit else "")


@entry_point("loco collect")
def main(argv: list[str]) -> int:
    """``loco collect``: prints one JSON summary line on stdout."""
    cfg = parse(CollectConfig, argv, "loco collect", description=__doc__.split("\n\n")[0])
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 <pid>` dumps stacks
    stop = StopFlag()
    stop.install()
    return finish(cfg, collect(cfg, stop))


def finish(cfg: CollectConfig, summary: dict[str, Any]) -> int:
    """Print the summary line (stdout) and, if batches were spooled, the stderr line; the exit status."""
    print(json.dumps(summary), flush=True)
    if summary["reason"] == "error":
        return 1
    if summary["spool_failed"]:
        failed = sum(b - a + 1 for a, b in summary["spool_failed"])
        lost = (f"{summary['lost']} of them (seq {_ranges_text(summary['lost_seqs'])}) no recorder confirmed: lost"
                if summary["lost"] else "every one of them a recorder confirmed: nothing lost")
        saved = f"; {summary['spooled']} spooled to {summary['spool'][0]}" if summary["spool"] else ""
        print(f"loco collect: could not spool {failed} batch(es) of {cfg.collector_id} "
              f"(seq {_ranges_text(summary['spool_failed'])}): {summary['spool_error']}; {lost}{saved}",
              file=sys.stderr, flush=True)
        return SPOOL_FAILED_EXIT
    if summary["spool"]:
        print(f"loco collect: no recorder confirmed {summary['spooled']} batch(es) of {cfg.collector_id}; spooled to "
              f"{summary['spool'][0]} (merge with `loco ingest {summary['spool'][0]} --run runs/{cfg.run_id}`)",
              file=sys.stderr, flush=True)
        return SPOOLED_EXIT
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
