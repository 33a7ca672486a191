"""``loco launch``: a router, a recorder and K collectors as separate processes on loopback.

Each child is ``python -m pipeline.cli <command> ...`` in its own process group (so a Ctrl-C reaches
only this launcher, which then stops the children in order: collectors first, so their stop events
and last batches reach the recorder, then the recorder, then the router). Their output goes to
``<out>/<run_id>/logs/<name>.{out,err}``. While they run, one refreshing line shows transitions/s per
collector, totals, missing and quarantined batches and lost collectors (read from the recorder's
``manifest.json``). When all collectors are done the recorder finishes (``--until-collectors-stop K``),
and the launcher prints the recorder's JSON summary as its last line and exits with its status.

With ``--policy planner`` each collector is ``loco collect-planner`` (the MPPI planner's own closed
loop over ``--variant`` from ``--checkpoints``, ``apps/collect_planner.py``) instead of ``loco collect``;
its rows land in the same archive schema, named ``planner:<variant>/<version>+dreamer/<version>+<preset>``.

Every argument (and an expert's or the planner's checkpoints' sha256) is checked before a process starts. When a child
dies, the launcher prints its own summary line (``"exit": "recorder_died"`` when the recorder left
none, with ``"failed"``: each failed child's status and last error line) and one stderr line naming the
child, its exit status and the last *error* line of its log (never a stack frame: a stack dump a
SIGKILL left is skipped), and exits non-zero. A collector that no recorder confirmed leaves its spool
in ``logs/spool-<collector>`` (``loco ingest`` merges it).

Example::

    loco launch --collectors 3 --envs 4 --policy scripted --transitions 20000
    loco launch --collectors 1 --envs 2 --policy planner --checkpoints runs/demo/checkpoints --variant bnn \
        --push kick --transitions 4000
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, fields
from datetime import datetime
from pathlib import Path
from typing import IO, Annotated, Any, Literal

import tyro

from collectors.policies import PolicyKind
from pipeline.bus import free_port, tcp_endpoint
from pipeline.cliutil import entry_point, last_json_line, parse
from pipeline.errors import UserError
from pipeline.provenance import packages_root
from pipeline.sim.config import PushKind
from planners.collect import PlannerPolicyConfig
from schemas import ID_PATTERN, RunManifest, SchemaError

LaunchPolicy = Literal[PolicyKind, "planner"]
"""``loco collect``'s policies, or ``planner``: collectors run ``loco collect-planner``."""


@dataclass(frozen=True)
class LaunchConfig:
    """Start a router, a recorder and K collectors on loopback."""

    run_id: str | None = None
    """Run id (default: run-<YYYYmmdd-HHMMSS>)."""
    out: Path = Path("runs")
    """Parent directory of the recording (``<out>/<run_id>/``)."""
    collectors: int = 2
    """Number of collector processes."""
    envs: int = 4
    """Robots per collector."""
    policy: LaunchPolicy = "scripted"
    """Collector policy (``planner``: the MPPI planner's closed loop, options below)."""
    checkpoint: Path | None = None
    """Expert checkpoint directory (with --policy expert)."""
    noise: float = 0.0
    """Gaussian exploration noise std on the collectors' actions."""
    batch: int = 64
    """Control steps per message."""
    transitions: int | None = None
    """Rows per collector before it stops (default: run until --seconds or Ctrl-C)."""
    seconds: float | None = None
    """Wall time per collector before it stops (s)."""
    seed: int = 0
    """Collector i uses seed + i."""
    episode_s: float | None = None
    """Episode length before truncation (s of sim time), passed to every collector (default: theirs)."""
    push: PushKind = "none"
    """Pushes in every collector's env: ``force`` impulses or ``kick`` base-velocity changes."""
    push_interval_s: float = 4.0
    """Mean time between pushes (s), with ``--push``."""
    command_scale: float = 1.0
    """Multiplies the collectors' command ranges (> 1: beyond the expert's range)."""
    port: int = 0
    """Router port on 127.0.0.1 (0: a free one)."""
    compression: Literal["zstd", "lz4", "none"] = "lz4"
    """Recorder chunk compression (zstd, lz4, none)."""
    refresh_s: float = 0.5
    """Progress refresh period (s)."""
    stop_timeout_s: float = 20.0
    """After a stop request, how long each child may take before SIGTERM, then SIGKILL."""
    progress: bool = True
    """Show the progress line on stderr."""
    planner: Annotated[PlannerPolicyConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=PlannerPolicyConfig)
    """With ``--policy planner``: the planner every collector runs."""


def planner_args(cfg: PlannerPolicyConfig) -> list[str]:
    """``loco collect-planner`` flags for the options of ``cfg`` that differ from the defaults."""
    default = PlannerPolicyConfig()
    args: list[str] = []
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if value == getattr(default, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + f.name.replace("_", "-"))
        else:
            args += [flag, str(value)]
    return args


@dataclass
class Child:
    """A started child process and its log files."""

    name: str
    proc: subprocess.Popen[bytes]
    out_path: Path
    err_path: Path
    files: tuple[IO[bytes], IO[bytes]]

    def last_json(self) -> dict[str, Any] | None:
        """The last JSON object line the child printed on stdout."""
        return last_json_line(self.out_path)


def spawn(name: str, args: list[str], log_dir: Path) -> Child:
    """Start ``python -m pipeline.cli *args`` in its own session, logging to ``log_dir/name.{out,err}``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    out_path, err_path = log_dir / f"{name}.out", log_dir / f"{name}.err"
    out, err = open(out_path, "wb"), open(err_path, "wb")  # noqa: SIM115 - closed in stop_child
    env = dict(os.environ)
    root = str(packages_root())
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", *args], stdout=out, stderr=err, stdin=subprocess.DEVNULL,
        start_new_session=True, env=env,
    )
    return Child(name, proc, out_path, err_path, (out, err))


def stop_child(child: Child, timeout_s: float, first: int = signal.SIGINT, *, signalled: bool = False) -> int:
    """Signal ``child`` (``first``, then SIGTERM, then SIGKILL, ``timeout_s`` apart); its exit code.

    ``signalled``: ``first`` was already sent (by the caller, to every child at once), so wait for it
    before escalating. A second signal at once would be read as a hard stop: a collector then cuts its
    linger for the recorder's last confirmation short and spools what it holds (exit 3)."""
    for sig in (first, signal.SIGTERM, signal.SIGKILL):
        if child.proc.poll() is not None:
            break
        try:
            if sig == signal.SIGKILL:  # leave a stack dump in its log first (see faulthandler in the CLIs)
                child.proc.send_signal(signal.SIGUSR1)
                time.sleep(0.5)
            if not (signalled and sig == first):
                child.proc.send_signal(sig)
        except ProcessLookupError:
            break
        try:
            child.proc.wait(timeout_s if sig != signal.SIGKILL else 10)
        except subprocess.TimeoutExpired:
            continue
    for f in child.files:
        f.close()
    return child.proc.wait()


class Progress:
    """One refreshing status line from the recorder's manifest."""

    def __init__(self, manifest_path: Path, enabled: bool) -> None:
        self.path = manifest_path
        self.enabled = enabled
        self.prev: dict[str, tuple[float, int]] = {}
        self.rates: dict[str, float] = {}
        self.tty = sys.stderr.isatty()
        self.last_print = 0.0

    def line(self) -> str | None:
        try:
            manifest = RunManifest.from_json(self.path.read_text())
        except (OSError, SchemaError, UnicodeDecodeError):
            return None
        now = time.monotonic()
        parts = []
        for cid, acct in sorted(manifest.collectors.items()):
            t0, n0 = self.prev.get(cid, (now, acct.transitions))
            if now - t0 >= 0.2:
                self.rates[cid] = (acct.transitions - n0) / (now - t0)
                self.prev[cid] = (now, acct.transitions)
            elif cid not in self.prev:
                self.prev[cid] = (now, acct.transitions)
            state = " stopped" if acct.stopped else (" LOST" if acct.lost else "")
            parts.append(f"{cid} {self.rates.get(cid, 0.0):,.0f}/s{state}")
        accounts = manifest.collectors.values()
        total = sum(a.transitions for a in accounts)
        missing = sum(a.missing for a in accounts)
        quarantined = sum(a.quarantined for a in accounts)
        return (f"{' | '.join(parts) or 'waiting for collectors'} || total {total:,} transitions, "
                f"{sum(self.rates.values()):,.0f}/s, missing {missing}, quarantined {quarantined}, "
                f"segments {len(manifest.segments)}")

    def show(self, force: bool = False) -> None:
        """Refresh the line (on a terminal), or print it every 5 s (and when ``force``d) into a log."""
        if not self.enabled:
            return
        text = self.line()
        if text is None:
            return
        if self.tty:
            print(f"\r\x1b[K{text}", end="", file=sys.stderr, flush=True)
        elif force or time.monotonic() - self.last_print >= 5.0:  # logs: a line every 5 s
            print(text, file=sys.stderr, flush=True)
            self.last_print = time.monotonic()

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr, flush=True)


def _check(cfg: LaunchConfig, run_id: str) -> None:
    """Validate everything before a process starts: the launcher's flags, every collector's and the
    recorder's arguments, and (``--policy expert``) the checkpoint, sha256 included."""
    from collectors.main import CollectConfig, check_config
    from collectors.policies import load_policy
    from pipeline.record import RecordConfig, Recorder

    if not ID_PATTERN.fullmatch(run_id):
        raise UserError(f"--run-id {run_id!r} must match {ID_PATTERN.pattern}")
    if cfg.collectors < 1 or cfg.envs < 1 or cfg.batch < 1:
        raise UserError("--collectors, --envs and --batch must be >= 1")
    if not 0 <= cfg.port < 65536:
        raise UserError("--port must be in 0..65535")
    if cfg.noise < 0:
        raise UserError(f"--noise must be >= 0, got {cfg.noise}")
    if cfg.policy == "planner" and cfg.checkpoint is not None:
        raise UserError("--checkpoint names an expert; the planner's models come from --checkpoints ROOT")
    for i in range(cfg.collectors):
        check_config(CollectConfig(
            run_id=run_id, collector_id=f"c{i}", envs=cfg.envs,
            policy="expert" if cfg.policy == "planner" else cfg.policy, checkpoint=cfg.checkpoint,
            noise=cfg.noise, batch=cfg.batch, transitions=cfg.transitions, seconds=cfg.seconds, seed=cfg.seed + i,
            **({} if cfg.episode_s is None else {"episode_s": cfg.episode_s}),
        ))
    Recorder(RecordConfig(run_id=run_id, out=cfg.out, compression=cfg.compression,
                          until_collectors_stop=cfg.collectors))
    if cfg.policy == "expert":  # loads and verifies the checkpoint (sha256) as each collector will
        load_policy(cfg.policy, cfg.checkpoint, 1, cfg.noise, cfg.seed)
    elif cfg.policy == "planner":  # the same for every model the planner loads
        from planners.collect import load_planner_policy

        load_planner_policy(cfg.planner).close()
    if Path(cfg.out).exists() and not Path(cfg.out).is_dir():
        raise UserError(f"--out {cfg.out} is not a directory")


def _signal_name(code: int) -> str:
    """``-9`` -> ``"signal SIGKILL"``, ``3`` -> ``"status 3"``."""
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"status {code}"


_STACK_LINE = re.compile(r"^(\s|Traceback \(most recent call last\)|Thread 0x|Current thread 0x|Stack \(most recent"
                         r"|Fatal Python error|During handling of the above|The above exception|Extension modules:)")
"""Lines of a Python traceback or a faulthandler stack dump (frames, source lines, their headers)."""
_ERROR_WORDS = re.compile(r"error|exception|failed|fail:|no space|refus|denied|cannot|could not|lost|killed|"
                          r"interrupted|timed out", re.IGNORECASE)


def last_error_line(child: Child) -> str:
    """The last *error* line of the child's stderr log (else of its stdout), at most 200 characters:
    the last line naming an error (``loco record: writing stopped: ...``, a traceback's final
    ``XError: ...`` line), never a stack frame or a faulthandler dump (what a SIGKILL by the launcher
    leaves); without one, the last line that is not part of a stack."""
    for path in (child.err_path, child.out_path):
        try:
            lines = [ln.rstrip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            continue
        plain = [ln.strip() for ln in lines if not _STACK_LINE.match(ln)]
        errors = [ln for ln in plain if _ERROR_WORDS.search(ln)]
        if errors or plain:
            return (errors or plain)[-1][:200]
    return "(its log holds no error line)"


def child_failures(recorder: Child, collectors: list[Child], interrupted: bool) -> list[tuple[Child, int]]:
    """The children that did not end well, the recorder first: ``(child, exit code)``."""
    ok = {0, None} | ({-signal.SIGINT, 130, -signal.SIGTERM, 143} if interrupted else set())
    failed = [(c, c.proc.returncode) for c in collectors if c.proc.returncode not in ok]
    summary = recorder.last_json() or {}
    if recorder.proc.returncode not in ok or "exit" not in summary:
        failed.insert(0, (recorder, recorder.proc.returncode if recorder.proc.returncode is not None else -1))
    return failed


def launch(cfg: LaunchConfig, interrupted: list[bool]) -> tuple[int, dict[str, Any]]:
    """Run everything; returns the exit code (the recorder's, or 3 when another child failed) and the
    summary (the recorder's, or the launcher's own when the recorder died without one)."""
    run_id = cfg.run_id or datetime.now().strftime("run-%Y%m%d-%H%M%S")
    _check(cfg, run_id)
    run_dir = Path(cfg.out) / run_id
    log_dir = run_dir / "logs"
    endpoint = tcp_endpoint(cfg.port or free_port())
    bus = ["--connect", endpoint, "--listen", "tcp/127.0.0.1:0"]
    children: list[Child] = []
    router = spawn("router", ["router", "--listen", endpoint], log_dir)
    children.append(router)
    recorder_args = ["record", "--run-id", run_id, "--out", str(cfg.out), "--compression", cfg.compression,
                     "--until-collectors-stop", str(cfg.collectors), *bus]
    recorder = spawn("recorder", recorder_args, log_dir)
    children.append(recorder)
    collectors = []
    for i in range(cfg.collectors):
        if cfg.policy == "planner":
            args = ["collect-planner", *planner_args(cfg.planner)]
        else:
            args = ["collect", "--policy", cfg.policy]
        args += ["--run-id", run_id, "--collector-id", f"c{i}", "--envs", str(cfg.envs),
                 "--noise", str(cfg.noise), "--batch", str(cfg.batch),
                 "--seed", str(cfg.seed + i), "--spool-dir", str(log_dir / f"spool-c{i}"), *bus]
        if cfg.checkpoint is not None:
            args += ["--checkpoint", str(cfg.checkpoint)]
        if cfg.episode_s is not None:
            args += ["--episode-s", str(cfg.episode_s)]
        if cfg.push != "none":
            args += ["--push", cfg.push, "--push-interval-s", str(cfg.push_interval_s)]
        if cfg.command_scale != 1.0:
            args += ["--command-scale", str(cfg.command_scale)]
        if cfg.transitions is not None:
            args += ["--transitions", str(cfg.transitions)]
        if cfg.seconds is not None:
            args += ["--seconds", str(cfg.seconds)]
        collectors.append(spawn(f"c{i}", args, log_dir))
    children += collectors
    print(json.dumps({"launch": run_id, "dir": str(run_dir), "router": endpoint,
                      "pids": {c.name: c.proc.pid for c in children}}), flush=True)
    progress = Progress(run_dir / "manifest.json", cfg.progress)
    try:
        while not interrupted[0]:
            if recorder.proc.poll() is not None:
                break
            if all(c.proc.poll() is not None for c in collectors):
                break  # the recorder ends itself once their stop events are in (waited for below)
            if router.proc.poll() is not None:
                print(f"loco launch: the router exited ({router.proc.returncode}); see {router.err_path}",
                      file=sys.stderr)
                break
            progress.show()
            time.sleep(cfg.refresh_s)
    finally:
        progress.show(force=True)
        progress.close()
        limited = cfg.transitions is not None or cfg.seconds is not None
        if limited and not interrupted[0]:  # they end by themselves: give them time to flush and linger
            deadline = time.monotonic() + cfg.stop_timeout_s
            for child in collectors:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.proc.wait(max(0.1, deadline - time.monotonic()))
        for child in collectors:  # stop the rest at once, then wait for each
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGINT)
        for child in collectors:
            stop_child(child, cfg.stop_timeout_s, signalled=True)
        if recorder.proc.poll() is None:
            with contextlib.suppress(subprocess.TimeoutExpired):  # it ends itself once every stop is in
                recorder.proc.wait(min(cfg.stop_timeout_s, 5.0) if interrupted[0] else cfg.stop_timeout_s)
        code = stop_child(recorder, cfg.stop_timeout_s)
        stop_child(router, cfg.stop_timeout_s)
    failures = child_failures(recorder, collectors, interrupted[0])
    summary = recorder.last_json()
    if summary is None or "exit" not in summary:  # the recorder died before its summary: ours instead
        summary = {"launch": run_id, "dir": str(run_dir), "exit": "recorder_died",
                   "children": {c.name: c.proc.returncode for c in children}}
    if failures:
        summary = {**summary, "failed": {c.name: {"status": n, "last_error": last_error_line(c)} for c, n in failures}}
        child, status = failures[0]
        more = "; also " + ", ".join(f"{c.name} {_signal_name(n)}" for c, n in failures[1:]) if failures[1:] else ""
        print(f"loco launch: {child.name} exited with {_signal_name(status)}: {last_error_line(child)} "
              f"(log {child.err_path}){more}", file=sys.stderr)
        code = code if code and code > 0 else 3
    return code, summary


@entry_point("loco launch")
def main(argv: list[str]) -> int:
    """``loco launch``: prints a start line, then the recorder's summary as the last line."""
    cfg = parse(LaunchConfig, argv, "loco launch", description=__doc__.split("\n\n")[0])
    interrupted = [False]

    def handler(signum: int, frame: object) -> None:
        interrupted[0] = True

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    code, summary = launch(cfg, interrupted)
    print(json.dumps(summary), flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
