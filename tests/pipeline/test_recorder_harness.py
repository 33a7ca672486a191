"""Multi-process harness for the recorder tests: real ``loco`` processes on loopback, real Zenoh.

Every process is ``python -m pipeline.cli ...`` in its own session, logging to files under the test's
tmp dir, and is killed (by pid) when the test ends. Ports are picked free per test. The helpers read
what the processes left behind: their JSON lines, the recorder's manifest, the MCAP segments.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from pipeline.bus import free_port, tcp_endpoint
from schemas import RunManifest, SchemaError

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Proc:
    """A started ``loco`` child process."""

    name: str
    popen: subprocess.Popen[bytes]
    out: Path
    err: Path

    def json_lines(self) -> list[dict[str, Any]]:
        """Every JSON-object line it printed on stdout so far."""
        found = []
        for line in self.out.read_text(errors="replace").splitlines():
            try:
                value = json.loads(line)
            except ValueError:
                continue
            if isinstance(value, dict):
                found.append(value)
        return found

    def last_json(self) -> dict[str, Any]:
        lines = self.json_lines()
        assert lines, f"{self.name} printed no JSON; stderr:\n{self.err.read_text()[-2000:]}"
        return lines[-1]

    def wait(self, timeout: float) -> int:
        """Exit code; fails the test (with the stderr tail) if it does not exit in time."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.send_signal(signal.SIGUSR1)  # stack dump into the log (faulthandler)
            time.sleep(0.5)
            pytest.fail(f"{self.name} did not exit within {timeout} s; stderr:\n{self.err.read_text()[-3000:]}")

    def send(self, sig: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    @property
    def stderr(self) -> str:
        return self.err.read_text(errors="replace")


class Procs:
    """Starts ``loco`` commands and kills whatever is left at the end of the test."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.logs = tmp / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.started: list[Proc] = []
        self.env = dict(os.environ)
        self.env["PYTHONPATH"] = str(REPO) + (os.pathsep + self.env["PYTHONPATH"] if self.env.get("PYTHONPATH") else "")

    def start(self, name: str, *args: str) -> Proc:
        out, err = self.logs / f"{name}.out", self.logs / f"{name}.err"
        with open(out, "wb") as fo, open(err, "wb") as fe:
            popen = subprocess.Popen(
                [sys.executable, "-m", "pipeline.cli", *args], stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                env=self.env, cwd=self.tmp, start_new_session=True,
            )
        proc = Proc(name, popen, out, err)
        self.started.append(proc)
        return proc

    def kill_all(self) -> None:
        for proc in self.started:
            if proc.popen.poll() is None:
                proc.popen.kill()
                proc.popen.wait(10)


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.1) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def read_manifest(run_dir: Path) -> RunManifest | None:
    """The recorder's manifest, or None while there is none (it is replaced atomically)."""
    try:
        return RunManifest.from_json((run_dir / "manifest.json").read_text())
    except (OSError, SchemaError):
        return None


def mcap_seqs(run_dir: Path) -> dict[str, list[int]]:
    """collector -> every batch seq stored in the run's segments, in file order (duplicates kept)."""
    from pipeline.archive.reader import open_run
    from pipeline.record import peek_batch

    out: dict[str, list[int]] = {}
    for _, info, message in open_run(run_dir, strict=True).iter_raw(("tx",)):
        seq, _, _ = peek_batch(message.data)
        out.setdefault(str(info.collector_id), []).append(seq)
    return out


def bus_args(endpoint: str) -> list[str]:
    """Flags that join a child to the test's router (and nothing else)."""
    return ["--connect", endpoint, "--listen", "tcp/127.0.0.1:0"]


def procs_in(tmp_path: Path) -> Iterator[Procs]:
    """Body of a ``procs`` fixture: a :class:`Procs` that kills what is left at teardown."""
    manager = Procs(tmp_path)
    try:
        yield manager
    finally:
        manager.kill_all()


def start_router(procs: Procs) -> str:
    """A ``loco router`` on a free loopback port; its endpoint."""
    endpoint = tcp_endpoint(free_port())
    proc = procs.start("router", "router", "--listen", endpoint)
    wait_for(lambda: proc.json_lines() or proc.popen.poll() is not None, 30, "the router")
    assert proc.popen.poll() is None, proc.stderr
    return endpoint


def collector_args(run_id: str, collector_id: str, endpoint: str, *extra: str) -> list[str]:
    """``loco collect`` for a small, cheap collector (2 robots, scripted gait)."""
    return ["collect", "--run-id", run_id, "--collector-id", collector_id, "--envs", "2", "--batch", "10",
            "--policy", "scripted", "--linger-s", "1.5", *bus_args(endpoint), *extra]


def recorder_args(run_id: str, out: Path, endpoint: str, *extra: str) -> list[str]:
    return ["record", "--run-id", run_id, "--out", str(out), "--no-attach-mjcf", *bus_args(endpoint), *extra]


def test_harness_reads_json_lines(tmp_path: Path) -> None:
    out = tmp_path / "x.out"
    out.write_text('noise\n{"a": 1}\n[1]\n{"b": 2}\n')
    proc = Proc("x", None, out, tmp_path / "x.err")  # type: ignore[arg-type]
    assert proc.json_lines() == [{"a": 1}, {"b": 2}] and proc.last_json() == {"b": 2}
