"""One writer per run folder (RELIABILITY.md promise 29): ``RUN/.lock`` (``flock``, pid and host inside)
is held by ``loco record``, ``loco ingest``, ``loco recover`` into a run and ``loco reindex``.

* Two recorders on one folder, with real processes: the second exits 2 with one line naming the
  first (its pid), changes nothing, and the first finishes with every (collector, seq) once and a
  manifest equal to what is on disk.
* After a SIGKILL the kernel has dropped the lock: the next recorder takes it at once (it subscribes
  and names itself in the lock file; no stale-lock timeout, no retry).
* The lock itself, in-process and across processes, and the other writers refused under it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.archive.reader import open_run
from pipeline.errors import UserError
from pipeline.runlock import LOCK_NAME, RunLock, RunLockedError, holder
from tests.pipeline.test_recorder_harness import (
    REPO,
    Procs,
    collector_args,
    mcap_seqs,
    procs_in,
    read_manifest,
    recorder_args,
    start_router,
    wait_for,
)

FIXTURE = REPO / "tests" / "fixtures" / "archives" / "typed-start"


@pytest.fixture
def procs(tmp_path: Path):
    yield from procs_in(tmp_path)


@pytest.mark.timeout(120)
def test_second_recorder_exits_2_with_one_line_and_the_first_records_every_seq_once(
        procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "twowriters", tmp_path / "runs"
    first = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "2"))
    wait_for(first.json_lines, 30, "the first recorder to subscribe")
    collectors = [procs.start(f"c{i}", *collector_args(run, f"c{i}", router, "--seconds", "60",
                                                       "--seed", str(i))) for i in range(2)]

    def recording() -> bool:
        manifest = read_manifest(out / run)
        return manifest is not None and len(manifest.collectors) == 2

    wait_for(recording, 60, "the first recorder's first batches")
    before = sorted(p.name for p in (out / run).iterdir())
    second = procs.start("recorder2", *recorder_args(run, out, router, "--until-collectors-stop", "2"))
    assert second.wait(60) == 2
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1, second.stderr
    assert f"pid {first.popen.pid} on " in lines[0] and "being written by loco record" in lines[0], lines[0]
    assert second.json_lines() == []  # it never subscribed
    assert holder(out / run)["pid"] == first.popen.pid  # and did not overwrite the holder's name
    assert set(before) <= {p.name for p in (out / run).iterdir()}

    assert all(proc.popen.poll() is None for proc in collectors)  # the second was refused mid-run
    for proc in collectors:  # SIGINT: stop event, the first recorder confirms, exit 0
        proc.send(signal.SIGINT)
    for proc in collectors:
        assert proc.wait(60) == 0, proc.stderr
    assert first.wait(30) == 0, first.stderr
    manifest = read_manifest(out / run)
    assert manifest is not None and manifest.finished
    seqs = mcap_seqs(out / run)
    assert manifest.segments == tuple(sorted(p.name for p in (out / run).glob("*.mcap")))
    rows: dict[str, int] = {}
    for _, info, message in open_run(out / run).iter_raw(("tx",)):
        from pipeline.record import peek_batch

        rows[str(info.collector_id)] = rows.get(str(info.collector_id), 0) + peek_batch(message.data)[1]
    for proc in collectors:
        done = proc.last_json()
        account = manifest.collectors[proc.name]
        assert sorted(seqs[proc.name]) == list(range(done["batches"])), proc.name  # every seq once
        assert account.received + account.recovered == len(seqs[proc.name]) == done["batches"]
        assert account.transitions == rows[proc.name] == done["transitions"]
        assert account.duplicates == 0 and account.missing == 0 and account.last_seq == done["last_seq"]


@pytest.mark.timeout(90)
def test_after_a_sigkill_the_next_recorder_takes_the_lock_at_once(procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "killed", tmp_path / "runs"
    first = procs.start("recorder", *recorder_args(run, out, router))
    wait_for(first.json_lines, 30, "the first recorder to subscribe")
    assert holder(out / run)["pid"] == first.popen.pid
    first.send(signal.SIGKILL)
    first.wait(10)
    assert (out / run / LOCK_NAME).exists()  # the file stays; the kernel dropped the lock with the process
    second = procs.start("recorder2", *recorder_args(run, out, router))
    up = wait_for(lambda: second.json_lines() or second.popen.poll() is not None, 30, "the second recorder")
    assert second.popen.poll() is None, second.stderr
    assert up[0]["recorder"] == "up" and holder(out / run)["pid"] == second.popen.pid
    second.send(signal.SIGTERM)
    assert second.wait(30) == 0, second.stderr


def test_the_lock_names_its_holder_and_is_released_by_a_killed_process(tmp_path: Path) -> None:
    run = tmp_path / "run"
    held = rf"being written by loco record \(pid {os.getpid()} on "
    with RunLock(run, "loco record"), pytest.raises(RunLockedError, match=held):
        RunLock(run, "loco ingest").acquire()  # a second open, even in the same process
    RunLock(run, "again").acquire().release()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pipeline.runlock import RunLock; "
         "RunLock(sys.argv[1], 'child').acquire(); print('held', flush=True); time.sleep(120)", str(run)],
        stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        with pytest.raises(RunLockedError, match=rf"child \(pid {child.pid} on "):
            RunLock(run, "parent").acquire()
        child.send_signal(signal.SIGKILL)
        child.wait(10)
        lock = RunLock(run, "parent").acquire()  # first try, no waiting: the kernel released it
        assert holder(run)["command"] == "parent"
        lock.release()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)


def test_ingest_reindex_and_recover_into_a_run_are_refused_while_it_is_written(tmp_path: Path) -> None:
    from pipeline.archive.ingest import ingest
    from pipeline.archive.recover import recover
    from pipeline.archive.reindex import reindex

    run = tmp_path / "typed-start"
    shutil.copytree(FIXTURE, run)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    with RunLock(run, "loco record"):
        for write in (lambda: ingest((FIXTURE,), run), lambda: reindex(run),
                      lambda: recover(run / "typed-start-0000.mcap")):
            with pytest.raises(UserError, match="being written by loco record"):
                write()
        env = dict(os.environ, PYTHONPATH=str(REPO))
        done = subprocess.run([sys.executable, "-m", "pipeline.cli", "ingest", str(FIXTURE), "--run", str(run)],
                              capture_output=True, text=True, timeout=120, env=env)
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
        assert f"pid {os.getpid()}" in done.stderr
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.name != LOCK_NAME}
    assert after == before  # nothing changed
    json.loads((run / LOCK_NAME).read_text())  # the holder's record is JSON
