"""Load: 8 collectors at full rate into one recorder. Zero loss by exact count, the recorder's peak
RSS sampled with psutil and bounded, bytes on disk close to transitions x compressed bytes per row.
Default ~20 s; the 5-minute version is ``@pytest.mark.slow``."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import psutil
import pytest

from tests.pipeline.test_recorder import loco_info
from tests.pipeline.test_recorder_harness import (
    Procs,
    collector_args,
    mcap_seqs,
    read_manifest,
    recorder_args,
    start_router,
    wait_for,
)

N_COLLECTORS = 8
RSS_LIMIT_MB = 600


def _sample_rss(pid: int, stop: threading.Event, peak: list[int]) -> None:
    proc = psutil.Process(pid)
    while not stop.is_set():
        try:
            peak[0] = max(peak[0], proc.memory_info().rss)
        except psutil.Error:
            return
        stop.wait(0.1)


def _compressed_bytes_per_row(run_dir: Path) -> float:
    """lz4 of the first payloads (as the recorder's default MCAP chunk compression), per row."""
    import lz4.frame

    from pipeline.archive.reader import open_run
    from pipeline.record import peek_batch

    blobs, rows = [], 0
    for _, _, message in open_run(run_dir, strict=True).iter_raw(("tx",)):
        blobs.append(bytes(message.data))
        rows += peek_batch(message.data)[1]
        if len(blobs) >= 50:
            break
    return len(lz4.frame.compress(b"".join(blobs))) / rows


def _run_load(procs: Procs, tmp_path: Path, seconds: float) -> dict:
    router = start_router(procs)
    run, out = "load", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", str(N_COLLECTORS),
                                                      "--history", "4096"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    stop, peak = threading.Event(), [0]
    sampler = threading.Thread(target=_sample_rss, args=(recorder.popen.pid, stop, peak), daemon=True)
    sampler.start()
    t0 = time.monotonic()
    collectors = [procs.start(f"c{i}", *collector_args(run, f"c{i}", router, "--seconds", str(seconds),
                                                       "--seed", str(i), "--cache-depth", "4096"))
                  for i in range(N_COLLECTORS)]
    for proc in collectors:
        assert proc.wait(seconds + 90) == 0, proc.stderr
    assert recorder.wait(60) == 0, recorder.stderr
    wall = time.monotonic() - t0
    stop.set()
    sampler.join(5)
    summary = recorder.last_json()
    assert summary["missing"] == 0 and summary["quarantined"] == 0 and summary["lost"] == [], summary

    run_dir = out / run
    seqs = mcap_seqs(run_dir)
    manifest = read_manifest(run_dir)
    assert manifest is not None and manifest.finished
    transitions = 0
    for proc in collectors:
        done = proc.last_json()
        assert sorted(seqs[proc.name]) == list(range(done["batches"])), f"{proc.name}: loss or duplicates"
        assert manifest.collectors[proc.name].transitions == done["transitions"]
        transitions += done["transitions"]
    info = loco_info(run_dir)
    assert info["complete"] and info["totals"]["transitions"] == transitions

    disk = sum(p.stat().st_size for p in run_dir.glob("*.mcap"))
    per_row = _compressed_bytes_per_row(run_dir)
    expected = transitions * per_row
    figures = {
        "collectors": N_COLLECTORS, "seconds": seconds, "wall_s": round(wall, 1), "transitions": transitions,
        "transitions_per_s": round(transitions / seconds, 1), "batches": sum(len(v) for v in seqs.values()),
        "lost_batches": 0, "recorder_peak_rss_mb": round(peak[0] / 2**20, 1), "disk_bytes": disk,
        "disk_bytes_per_row": round(disk / transitions, 1), "lz4_bytes_per_row": round(per_row, 1),
    }
    print("load figures", json.dumps(figures))
    assert 0 < peak[0] < RSS_LIMIT_MB * 2**20, figures
    assert 0.5 * expected < disk < 2.0 * expected, figures
    return figures


@pytest.mark.timeout(240)
def test_eight_collectors_twenty_seconds(procs: Procs, tmp_path: Path) -> None:
    _run_load(procs, tmp_path, seconds=20)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_eight_collectors_five_minutes(procs: Procs, tmp_path: Path) -> None:
    _run_load(procs, tmp_path, seconds=300)
