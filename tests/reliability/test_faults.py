"""Faults during recording, with real processes: the disk fills up (a 2 MiB tmpfs as the run dir),
SIGTERM / SIGINT (files finished), SIGKILL of the recorder (every batch it acknowledged kept, the rest
recovered by ``loco recover``). The restart-after-SIGKILL zero-loss promise is proven by
tests/pipeline/test_recorder_faults.py::test_recorder_killed_and_restarted_loses_nothing."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from pipeline.archive.mcapio import SegmentReader
from tests.pipeline.test_recorder import loco_info
from tests.pipeline.test_recorder_harness import (
    REPO,
    Procs,
    collector_args,
    mcap_seqs,
    read_manifest,
    recorder_args,
    start_router,
    wait_for,
)


def _mount_tmpfs(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, timeout=10)
    return done.returncode == 0


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    path = tmp_path / "tiny"
    if not _mount_tmpfs(path, "2m"):
        pytest.skip("cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=10)


def _fill_the_disk(procs: Procs, tiny_disk: Path):
    router = start_router(procs)
    run = "full"
    recorder = procs.start("recorder", *recorder_args(run, tiny_disk, router, "--segment-mb", "0.4",
                                                      "--flush-s", "0.2", "--compression", "none"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collectors = [procs.start(f"c{i}", *collector_args(run, f"c{i}", router, "--seconds", "30", "--seed", str(i)))
                  for i in range(2)]
    code = recorder.wait(60)
    for proc in collectors:
        proc.send(signal.SIGTERM)
    return recorder, code, tiny_disk / run


@pytest.mark.timeout(90)
def test_full_disk_exits_nonzero_and_what_was_written_reads_back(procs: Procs, tiny_disk: Path) -> None:
    recorder, code, run_dir = _fill_the_disk(procs, tiny_disk)
    err = recorder.stderr
    assert code != 0, "the recorder went on although the disk is full"
    assert "No space left" in err, err[-2000:]
    segments = sorted(run_dir.glob("*.mcap"))
    assert segments, "nothing was written before the disk filled"
    reports = [SegmentReader(p, strict=False).read_report() for p in segments]
    # every segment but the one being written when the disk filled is finished and error-free
    assert all(r.complete and r.error is None for r in reports[:-1]), reports
    seqs = mcap_seqs_lenient(run_dir)
    assert sum(len(v) for v in seqs.values()) > 0
    for cid, got in seqs.items():  # what is there is a gap-free prefix per collector, in file order
        assert got == list(range(len(got))), (cid, got)
    print("full disk: batches readable", {k: len(v) for k, v in seqs.items()}, "segments", len(segments))


@pytest.mark.timeout(90)
def test_full_disk_is_reported_in_one_line_with_a_summary(procs: Procs, tiny_disk: Path) -> None:
    recorder, code, _ = _fill_the_disk(procs, tiny_disk)
    assert code == 1 and "Traceback" not in recorder.stderr, recorder.stderr[-3000:]
    assert recorder.last_json()["exit"] == "write_error"


def mcap_seqs_lenient(run_dir: Path) -> dict[str, list[int]]:
    from pipeline.archive.reader import open_run
    from pipeline.record import peek_batch

    out: dict[str, list[int]] = {}
    for _, info, message in open_run(run_dir, strict=False).iter_raw(("tx",)):
        out.setdefault(str(info.collector_id), []).append(peek_batch(message.data)[0])
    return out


@pytest.mark.timeout(90)
def test_sigint_collector_and_sigterm_recorder_finish_their_files(procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "term", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collector = procs.start("c0", *collector_args(run, "c0", router, "--seconds", "60"))

    def got(n: int) -> bool:
        m = read_manifest(out / run)
        return m is not None and m.collectors.get("c0") is not None and m.collectors["c0"].received >= n

    wait_for(lambda: got(10), 40, "c0's batches")
    collector.send(signal.SIGINT)
    assert collector.wait(30) == 0, collector.stderr
    done = collector.last_json()
    wait_for(lambda: read_manifest(out / run).collectors["c0"].stopped, 20, "the stop event")
    recorder.send(signal.SIGTERM)
    assert recorder.wait(30) == 0, recorder.stderr
    assert "Traceback" not in recorder.stderr + collector.stderr
    manifest = read_manifest(out / run)
    assert manifest is not None and manifest.finished
    for p in (out / run).glob("*.mcap"):
        report = SegmentReader(p, strict=True).read_report()
        assert report.complete and report.error is None
    info = loco_info(out / run)  # exit 0 asserted inside
    assert info["complete"] and info["collectors"]["c0"]["batches"] == done["batches"]
    assert sorted(mcap_seqs(out / run)["c0"]) == list(range(done["batches"]))


@pytest.mark.timeout(90)
def test_sigkilled_recorder_keeps_every_batch_it_acknowledged(procs: Procs, tmp_path: Path) -> None:
    """Promise 7, as a count: after a SIGKILL and ``loco recover``, every seq ``0..have`` of the last
    progress ack (``{"have": n}`` on ``loco/<run>/ack/c0``) the recorder sent before the kill is on
    disk, once, in order (whatever came after the last ack may be lost: the collector's replay ring and
spool hold it). The acks are watched by a subscriber of this test on the same router."""
    import json
    import threading

    import zenoh

    from pipeline.bus import ack_key
    from tests.reliability.zenoh_util import plain_config

    router = start_router(procs)
    run, out = "kill", tmp_path / "runs"
    run_dir = out / run
    acked: list[int] = []
    lock = threading.Lock()

    def on_ack(sample) -> None:
        body = json.loads(bytes(sample.payload.to_bytes()))
        if "have" in body:
            with lock:
                acked.append(int(body["have"]))

    watcher = zenoh.open(plain_config("peer", connect=[router]))
    sub = watcher.declare_subscriber(ack_key(run, "c0"), on_ack)
    try:
        recorder = procs.start("recorder", *recorder_args(run, out, router, "--flush-s", "0.3"))
        wait_for(recorder.json_lines, 30, "the recorder to subscribe")
        collector = procs.start("c0", *collector_args(run, "c0", router, "--seconds", "30"))
        wait_for(lambda: len(acked) >= 3 and acked[-1] >= 40, 60, "progress acks past seq 40")
        recorder.send(signal.SIGKILL)
        recorder.wait(10)
    finally:
        sub.undeclare()
        watcher.close()
    with lock:  # every ack it sent before it died counts: each one claims its batches are on disk
        confirmed = max(acked)
    collector.send(signal.SIGTERM)
    segments = sorted(run_dir.glob("*.mcap"))
    assert segments
    damaged = segments[-1]
    assert not SegmentReader(damaged, strict=False).read_report().complete, "expected an unfinished segment"
    fixed = tmp_path / "fixed.mcap"
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "recover", str(damaged), "-o", str(fixed)],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode in (0, 1), done.stderr
    assert "Traceback" not in done.stderr
    shutil.move(fixed, damaged)
    seqs = mcap_seqs(run_dir)["c0"]  # file order, duplicates kept
    assert seqs == list(range(len(seqs))), "recovered data has holes, duplicates or is out of order"
    assert len(seqs) >= confirmed + 1, f"acknowledged up to seq {confirmed}, only {len(seqs)} batches on disk"
    print(f"SIGKILL: {len(seqs)} batches recovered, the last ack before the kill confirmed 0..{confirmed}")
