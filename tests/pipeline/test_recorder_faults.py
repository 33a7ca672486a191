"""Recorder under faults, with real processes: a collector SIGKILLed, the recorder SIGKILLed and
restarted (segments recovered, batches fetched again from the collectors' caches: zero loss)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.archive.mcapio import SegmentReader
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


@pytest.mark.timeout(90)
def test_sigkilled_collector_is_marked_lost_and_the_rest_carry_on(procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "kill1", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "3",
                                                      "--lost-grace-s", "1"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    victim = procs.start("c2", *collector_args(run, "c2", router, "--seconds", "60"))
    survivors = [
        procs.start(f"c{i}", *collector_args(run, f"c{i}", router, "--seconds", "5", "--seed", str(i)))
        for i in range(2)
    ]

    def victim_published() -> bool:
        manifest = read_manifest(out / run)
        account = manifest.collectors.get("c2") if manifest else None
        return account is not None and account.received >= 5

    wait_for(victim_published, 40, "c2's first batches")
    victim.send(signal.SIGKILL)
    victim.wait(10)
    for proc in survivors:
        assert proc.wait(60) == 0, proc.stderr
    assert recorder.wait(30) == 0, recorder.stderr

    summary = recorder.last_json()
    assert summary["lost"] == ["c2"] and summary["stopped"] == ["c0", "c1"]
    manifest = read_manifest(out / run)
    assert manifest is not None and manifest.finished
    seqs = mcap_seqs(out / run)
    lost = manifest.collectors["c2"]
    assert lost.lost and not lost.stopped
    assert lost.last_seq == max(seqs["c2"]) and sorted(seqs["c2"]) == list(range(lost.last_seq + 1))
    assert any("c2 lost" in e for e in manifest.errors)
    for proc in survivors:
        done = proc.last_json()
        account = manifest.collectors[proc.name]
        assert account.stopped and not account.lost and account.missing == 0
        assert sorted(seqs[proc.name]) == list(range(done["batches"]))
        assert account.transitions == done["transitions"]


@pytest.mark.timeout(120)
def test_recorder_killed_and_restarted_loses_nothing(procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "restart", tmp_path / "runs"
    run_dir = out / run
    # small segments, so that the killed recorder leaves finished segments and one unfinished one
    common = ("--segment-mb", "0.5", "--flush-s", "0.3", "--history", "2048")
    first = procs.start("recorder-a", *recorder_args(run, out, router, *common))
    wait_for(first.json_lines, 30, "the first recorder to subscribe")
    collectors = [
        procs.start(f"c{i}", *collector_args(run, f"c{i}", router, "--seconds", "9", "--seed", str(i),
                                             "--cache-depth", "2048"))
        for i in range(2)
    ]

    def enough_recorded() -> bool:
        manifest = read_manifest(run_dir)
        return manifest is not None and len(manifest.segments) >= 2 and all(
            manifest.collectors.get(f"c{i}") is not None and manifest.collectors[f"c{i}"].received >= 20
            for i in range(2)
        )

    wait_for(enough_recorded, 40, "a few segments from the first recorder")
    first.send(signal.SIGKILL)
    first.wait(10)
    killed_segments = {p.name for p in run_dir.glob("*.mcap")}
    time.sleep(1.0)  # the collectors go on publishing into their caches
    assert all(proc.popen.poll() is None for proc in collectors), "collectors ended before the restart"
    second = procs.start("recorder-b", *recorder_args(run, out, router, *common, "--until-collectors-stop", "2"))
    for proc in collectors:
        assert proc.wait(60) == 0, proc.stderr
    assert second.wait(40) == 0, second.stderr
    summary = second.last_json()
    assert summary["restored_batches"] > 0 and summary["recovered"] > 0 and summary["missing"] == 0, (
        summary, second.stderr[-3000:])

    # the killed recorder's finished segments read cleanly; its last one is unfinished (unless the kill
    # fell between a rotation and the next message: then there is none)
    reports = {name: SegmentReader(run_dir / name, strict=False).read_report() for name in sorted(killed_segments)}
    unfinished = [name for name, report in reports.items() if not report.complete]
    assert len(killed_segments) >= 2 and unfinished in ([], [max(killed_segments)])
    assert all(r.error is None for name, r in reports.items() if name not in unfinished)
    for name in unfinished:  # loco recover turns it into a finished segment
        damaged = run_dir / name
        fixed = tmp_path / "fixed.mcap"
        done = subprocess.run([sys.executable, "-m", "pipeline.cli", "recover", str(damaged), "-o", str(fixed)],
                              capture_output=True, text=True, timeout=60, cwd=REPO)
        assert done.returncode in (0, 1), done.stderr
        shutil.move(fixed, damaged)
    assert all(SegmentReader(p, strict=False).read_report().complete for p in run_dir.glob("*.mcap"))

    # zero loss, by exact count: every published seq is in the archive exactly once
    seqs = mcap_seqs(run_dir)
    manifest = read_manifest(run_dir)
    assert manifest is not None and manifest.finished
    for proc in collectors:
        published = proc.last_json()
        assert sorted(seqs[proc.name]) == list(range(published["batches"])), f"{proc.name}: loss or duplicates"
        account = manifest.collectors[proc.name]
        assert account.missing == 0 and account.stopped
        assert account.received + account.recovered == published["batches"]
        assert account.transitions == published["transitions"]
