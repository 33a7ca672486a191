"""A full disk on one host (RELIABILITY.md promise 32): the recorder's run folder and both collectors'
spools on one 4 MiB tmpfs, real processes.

The recorder fills the disk and stops (exit 1, "No space left"); flow control holds each collector
at most ``--cache-depth`` batches ahead of what the recorder confirmed durable, so once it is gone
they pause, stall after ``--stall-s`` and stop; their spools then land on the same full disk. Every
(collector, seq) a collector published is on disk in the run, in its spool, or named as lost in its
summary (``lost_seqs``), and no more than the cache depth is lost. A failed spool write is an error
(exit 4, one stderr line naming the seqs), no empty spool file is left, and ``loco ingest`` of what
is left reports exactly the gap. Needs root (mount); skipped otherwise.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from pipeline.archive.reader import open_run
from pipeline.record import peek_batch
from tests.pipeline.test_recorder_harness import (
    Procs,
    collector_args,
    procs_in,
    recorder_args,
    start_router,
    wait_for,
)

CACHE_DEPTH = 16


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    yield from procs_in(tmp_path)


@pytest.fixture
def shared_disk(tmp_path: Path) -> Iterator[Path]:
    path = tmp_path / "disk"
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(path)], capture_output=True,
                          timeout=10)
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=10)


def _seqs(path: Path) -> dict[str, set[int]]:
    """collector -> seqs readable in a run folder or spool segment (leniently: a cut tail is skipped)."""
    out: dict[str, set[int]] = {}
    for _, info, message in open_run(path, strict=False, warn=False).iter_raw(("tx",)):
        out.setdefault(str(info.collector_id), set()).add(peek_batch(message.data)[0])
    return out


def _expand(ranges: list[list[int]]) -> set[int]:
    return {seq for a, b in ranges for seq in range(a, b + 1)}


@pytest.mark.timeout(180)
def test_full_disk_shared_by_recorder_and_spools_loses_at_most_the_cache_depth(
        procs: Procs, shared_disk: Path, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "fulldisk", shared_disk / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--segment-mb", "0.4", "--flush-s", "0.2",
                                                      "--compression", "none"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collectors = [procs.start(f"c{i}", *collector_args(
        run, f"c{i}", router, "--seconds", "120", "--seed", str(i), "--cache-depth", str(CACHE_DEPTH),
        "--stall-s", "2", "--linger-s", "1", "--spool-dir", str(shared_disk / "spool" / f"c{i}"))) for i in range(2)]
    assert recorder.wait(90) == 1, recorder.stderr[-2000:]
    assert "No space left" in recorder.stderr and recorder.last_json()["exit"] == "write_error"
    codes = {proc.name: proc.wait(90) for proc in collectors}  # they stop by themselves: stalled

    run_dir = out / run
    on_disk = _seqs(run_dir)
    lost_total = 0
    for proc in collectors:
        done = proc.last_json()
        assert done["reason"] == "stalled", done  # flow control held it; no signal, no deadline
        published = set(range(done["last_seq"] + 1))
        spool_files = sorted((shared_disk / "spool" / proc.name).glob("*.mcap")) \
            if (shared_disk / "spool" / proc.name).exists() else []
        assert [str(p) for p in spool_files] == done["spool"], "a spool file the summary does not name"
        spooled: set[int] = set()
        for path in spool_files:  # no empty spool file: each holds what it says
            found = _seqs(path).get(proc.name, set())
            events = list(open_run(path, strict=False, warn=False).iter_raw(("ev",)))
            assert found or events, f"{path} holds nothing"
            spooled |= found
        assert len(spooled) == done["spooled"]
        lost = _expand(done["lost_seqs"])
        assert lost == _expand(done["spool_failed"]) - set(range(done["confirmed_seq"] + 1))
        accounted = on_disk.get(proc.name, set()) | spooled | lost
        assert accounted == published, (proc.name, sorted(published - accounted)[:20], sorted(accounted - published))
        assert len(lost) <= CACHE_DEPTH, (proc.name, done["lost_seqs"])
        assert done["lost"] == len(lost)
        lines = proc.stderr.strip().splitlines()
        if done["spool_failed"]:  # an error with its own exit status, one line naming the seqs
            assert codes[proc.name] == 4 and done["spool_error"], (codes, done)
            assert len(lines) == 1 and lines[0].startswith("loco collect: could not spool "), proc.stderr
            assert "No space left" in lines[0]
        else:
            assert codes[proc.name] == 3 and done["spooled"] > 0, (codes, done)
        lost_total += len(lost)
        print(f"full disk: {proc.name} published {len(published)}, on disk {len(on_disk.get(proc.name, ()))}, "
              f"spooled {len(spooled)}, lost {len(lost)} (cache depth {CACHE_DEPTH}), exit {codes[proc.name]}")

    # what is left, merged on a disk with room: ingest names exactly the seqs nowhere to be found
    merged_run = tmp_path / "merged" / run
    shutil.copytree(run_dir, merged_run, ignore=shutil.ignore_patterns(".lock"))
    spools = [str(p) for proc in collectors for p in proc.last_json()["spool"]]
    if spools:
        done = subprocess.run([sys.executable, "-m", "pipeline.cli", "ingest", *spools, "--run", str(merged_run)],
                              capture_output=True, text=True, timeout=120, env=procs.env, cwd=procs.tmp)
        result = json.loads(done.stdout.strip().splitlines()[-1])
        for proc in collectors:
            summary = proc.last_json()
            gaps = _expand(result["per_collector"][proc.name]["gaps"])
            assert gaps == _expand(summary["lost_seqs"]) - on_disk.get(proc.name, set()), proc.name
        assert done.returncode == (1 if result["missing"] else 0), done.stderr
        if result["missing"]:
            assert len(done.stderr.strip().splitlines()) == 1 and "still misses" in done.stderr
    print("full disk: lost in total", lost_total)


def test_ingest_names_the_gap_that_no_spool_fills(tmp_path: Path) -> None:
    """A run missing c0's seqs 5..9 and a spool holding 5..7 and the stop event (what a collector whose
    spool write failed at seq 8 leaves): ingest merges 5..7, then exits 1 with one stderr line naming
    c0's seqs 8-9; its JSON gives the gap per collector."""
    from collectors.spool import Spool
    from pipeline.archive.writer import SegmentWriter, WriterConfig

    fixture = Path(__file__).resolve().parents[1] / "fixtures" / "archives" / "typed-start"
    run = tmp_path / "typed-start"
    run.mkdir()
    shutil.copy(fixture / "manifest.json", run / "manifest.json")
    writer = SegmentWriter(run, "typed-start", WriterConfig(attach_mjcf=False), run_config={"run_id": "typed-start"})
    spool = Spool(tmp_path / "spool", "typed-start", "c0")
    for _, info, message in open_run(fixture).iter_raw(("tx", "ev")):
        data = bytes(message.data)
        seq = peek_batch(data)[0] if info.kind == "tx" else None
        if info.kind == "ev":
            writer.write_event(str(info.collector_id), data, message.log_time)
            if info.collector_id == "c0" and json.loads(data)["kind"] == "stop":
                assert spool.add_event(data)
        elif info.collector_id == "c0" and seq is not None and seq >= 5:
            if seq <= 7:
                assert spool.add_batch(seq, data)
        else:
            writer.write_batch(str(info.collector_id), seq, data, message.log_time, message.publish_time)
    writer.close()
    files = spool.close()
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "ingest", *map(str, files), "--run", str(run)],
                          capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(Path(__file__).resolve().parents[2]), "PATH": "/usr/bin:/bin"})
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["batches"] == 3 and result["per_collector"]["c0"]["gaps"] == [[8, 9]]
    assert result["per_collector"]["c1"]["gaps"] == [] and result["missing"] == 2
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1 and "c0 2 (seq 8-9)" in lines[0], done.stderr
    assert sorted(_seqs(run)["c0"]) == list(range(8))
