"""Nothing lost, nothing poisoned: real processes on loopback (router, recorder, collectors), real Zenoh,
real MCAP.

* A hostile peer: a schema-valid batch of another layout under a new collector id, a forged far-future
  seq on a real collector's key and an oversized payload are all quarantined (the oversized one by
  reference), the real collector is still confirmed, and ``loco learn RUN`` trains on the run.
* The recorder's end game: the recorder is SIGKILLed, the collectors finish unconfirmed and spool
  (exit 3); a recorder restarted after they left exits within ``--lost-grace-s`` + a few seconds and
  names them as lost; ``loco ingest`` of the spools leaves every (collector, seq) exactly once on disk
  and an exact manifest; ingesting again adds nothing.
* ``--collectors`` / ``--exclude-collectors``: an archive holding a batch of another layout trains once
  that collector is left out.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from pipeline.bus import BusConfig, open_session, tx_key
from tests.pipeline.go1_archive import write_go1_run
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


def _loco(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=REPO)


def _with_seq(payload: bytes, seq: int) -> bytes:
    """The batch in ``payload`` with its header seq replaced (schema-valid, as a forger would)."""
    batch = pa.ipc.open_stream(pa.py_buffer(payload)).read_next_batch()
    meta = dict(batch.schema.metadata)
    meta[b"loco.seq"] = str(seq).encode()
    batch = batch.replace_schema_metadata(meta)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch)
    return sink.getvalue().to_pybytes()


def _seqs(run_dir: Path) -> dict[str, list[int]]:
    """collector -> every batch seq on disk (duplicates kept), read leniently: the SIGKILLed recorder's
    last segment has no footer."""
    from pipeline.archive.reader import open_run
    from pipeline.record import peek_batch

    out: dict[str, list[int]] = {}
    run = open_run(run_dir, strict=False)
    for _, info, message in run.iter_raw(("tx",)):
        out.setdefault(str(info.collector_id), []).append(peek_batch(message.data)[0])
    assert not [r for r in run.reports.values() if r.error], "lost data in a segment"
    return out


def _quarantine(run_dir: Path) -> list:
    from pipeline.archive.reader import open_run

    return list(open_run(run_dir, strict=False).iter_quarantine())


@pytest.mark.timeout(300)
def test_hostile_batches_are_quarantined_the_collector_is_acked_and_learn_trains(procs: Procs, tmp_path: Path) -> None:
    import zenoh

    from pipeline.archive.synthetic import SyntheticCollector

    router = start_router(procs)
    run, out = "hostile", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "1",
                                                      "--max-payload-mb", "1"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collector = procs.start("c0", *collector_args(run, "c0", router, "--seconds", "6",
                                                  "--spool-dir", str(tmp_path / "spool")))
    session = open_session(BusConfig(connect=(router,), listen=()))
    real: list[bytes] = []
    try:
        tap = session.declare_subscriber(tx_key(run, "c0"), lambda s: real.append(s.payload.to_bytes()))
        wait_for(lambda: len(real) >= 3, 60, "c0's first batches")
        forged_seq = _with_seq(real[0], 10**9)  # on c0's own key
        _, foreign = SyntheticCollector(run, "evil", obs_dim=5).next_payload()  # valid, obs 5 wide
        huge = np.random.default_rng(0).bytes(20 * 2**20)  # 20 MiB > --max-payload-mb 1
        block = zenoh.CongestionControl.BLOCK
        session.put(tx_key(run, "c0"), forged_seq, congestion_control=block)
        session.put(tx_key(run, "evil"), foreign, congestion_control=block)
        session.put(tx_key(run, "c0"), huge, congestion_control=block)

        def quarantined() -> bool:
            manifest = read_manifest(out / run)
            return manifest is not None and "evil" in manifest.collectors and (
                manifest.collectors["c0"].quarantined == 2 and manifest.collectors["evil"].quarantined == 1)

        wait_for(quarantined, 30, "the hostile payloads to be quarantined")
        assert collector.popen.poll() is None, "the collector ended before the test could interfere"
        tap.undeclare()
    finally:
        session.close()
    assert collector.wait(60) == 0, collector.stderr
    assert recorder.wait(30) == 0, recorder.stderr
    done = collector.last_json()
    assert done["acked"] and done["spooled"] == 0 and done["spool"] == []  # confirmed despite the forgery
    manifest = read_manifest(out / run)
    assert manifest is not None and manifest.finished
    c0 = manifest.collectors["c0"]
    assert c0.missing == 0 and c0.last_seq == done["last_seq"] and c0.transitions == done["transitions"]
    assert sorted(mcap_seqs(out / run)["c0"]) == list(range(done["batches"]))
    assert manifest.config["layout"]["obs_dim"] == 42 and manifest.config["layout"]["pinned_by"] == "c0's start event"
    reasons = {q.reason: q for q in _quarantine(out / run)}
    text = " | ".join(reasons)
    assert "layout mismatch: obs_dim 5, the run's is 42" in text
    assert "implausible seq 1000000000" in text
    oversized = next(q for r, q in reasons.items() if r.startswith("oversized payload"))
    assert oversized.payload == b"" and hashlib.sha256(huge).hexdigest() in oversized.reason  # by reference
    assert str(20 * 2**20) in oversized.reason
    learned = _loco("learn", str(out / run), "--variant", "bnn", "--steps", "3", "--eval-every", "1",
                    "--checkpoints", str(tmp_path / "ck"), "--no-progress")
    assert learned.returncode == 0, learned.stderr[-3000:]
    assert any((tmp_path / "ck" / "bnn").iterdir())


@pytest.mark.timeout(300)
def test_killed_recorder_spools_then_restart_and_ingest_leave_every_seq_exactly_once(
        procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "endgame", tmp_path / "runs"
    first = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "2",
                                                   "--flush-s", "0.3"))
    wait_for(first.json_lines, 30, "the recorder to subscribe")
    spools = {cid: tmp_path / "spool" / cid for cid in ("c0", "c1")}
    collectors = {cid: procs.start(cid, *collector_args(run, cid, router, "--seconds", "5", "--seed", str(i),
                                                        "--linger-s", "1", "--spool-dir", str(spools[cid])))
                  for i, cid in enumerate(spools)}

    def both_recording() -> bool:
        manifest = read_manifest(out / run)
        return manifest is not None and all(
            cid in manifest.collectors and manifest.collectors[cid].received >= 5 for cid in spools)

    wait_for(both_recording, 60, "both collectors' first batches in the manifest")
    time.sleep(1.0)  # > --flush-s 0.3: what the manifest counts is in a flushed chunk on disk
    first.send(signal.SIGKILL)
    first.wait(10)
    done = {}
    for cid, proc in collectors.items():
        assert proc.wait(60) == 3, proc.stderr  # unconfirmed: spooled, distinct exit status
        done[cid] = proc.last_json()
        assert done[cid]["spooled"] > 0 and done[cid]["spool"] and not done[cid]["acked"]
        assert "spooled to" in proc.stderr and "loco ingest" in proc.stderr
    # a recorder started after the collectors have left: both count as finished once --lost-grace-s
    # has run out (not stopped: lost), so --until-collectors-stop 2 ends it; it names the loss
    second = procs.start("recorder2", *recorder_args(run, out, router, "--until-collectors-stop", "2",
                                                     "--lost-grace-s", "3"))
    assert second.wait(60) == 0, second.stderr  # a hang guard, not a speed claim
    summary = second.last_json()
    assert summary["exit"] == "collectors_stopped", summary
    assert summary["lost"] == ["c0", "c1"] and summary["restored_batches"] > 0
    manifest = read_manifest(out / run)
    assert manifest is not None
    for cid in spools:
        assert manifest.collectors[cid].lost and not manifest.collectors[cid].stopped
        assert any(f"collector {cid} left without a stop event" in e for e in manifest.errors)
    # merge the spools: every (collector, seq) exactly once, the manifest exact
    merged = _loco("ingest", str(spools["c0"]), str(spools["c1"]), "--run", str(out / run))
    assert merged.returncode == 0, merged.stderr
    result = json.loads(merged.stdout.strip().splitlines()[-1])
    assert result["batches"] > 0 and result["missing"] == 0
    seqs = _seqs(out / run)
    manifest = read_manifest(out / run)
    assert manifest is not None
    for cid, d in done.items():
        assert sorted(seqs[cid]) == list(range(d["batches"])), cid  # every seq once: no gap, no duplicate
        account = manifest.collectors[cid]
        assert account.stopped and not account.lost and account.missing == 0 and account.gaps == ()
        assert account.last_seq == d["last_seq"] and account.transitions == d["transitions"]
        assert account.received + account.recovered == d["batches"]
    again = _loco("ingest", str(spools["c0"]), str(spools["c1"]), "--run", str(out / run))
    assert again.returncode == 0 and json.loads(again.stdout.strip().splitlines()[-1])["batches"] == 0
    assert {k: sorted(v) for k, v in _seqs(out / run).items()} == {k: sorted(v) for k, v in seqs.items()}
    info = _loco("info", str(out / run), "--json")
    assert info.returncode in (0, 1), info.stderr  # 1: the killed recorder's segment has no footer
    totals = json.loads(info.stdout)["totals"]
    assert totals["missing"] == 0 and totals["batches"] == sum(d["batches"] for d in done.values())


def test_collectors_flag_leaves_a_collector_of_another_layout_out(tmp_path: Path) -> None:
    from pipeline.archive.synthetic import SyntheticCollector
    from pipeline.archive.writer import SegmentWriter, WriterConfig

    run = tmp_path / "mixed"
    write_go1_run(run, run_id="mixed", batches=4, steps=25)
    writer = SegmentWriter(run, "mixed", WriterConfig(attach_mjcf=False))
    _, foreign = SyntheticCollector("mixed", "evil", obs_dim=5).next_payload()
    now = time.time_ns()
    writer.write_batch("evil", 0, foreign, now, now)
    writer.close()
    args = ("learn", str(run), "--variant", "bnn", "--steps", "2", "--eval-every", "1",
            "--checkpoints", str(tmp_path / "ck"), "--no-progress")
    mixed = _loco(*args)
    assert mixed.returncode == 2 and "width" in mixed.stderr and len(mixed.stderr.strip().splitlines()) == 1
    left_out = _loco(*args, "--exclude-collectors", "evil")
    assert left_out.returncode == 0, left_out.stderr[-2000:]
    only = _loco(*args, "--collectors", "c0")
    assert only.returncode == 0, only.stderr[-2000:]
    typo = _loco(*args, "--collectors", "c7")
    assert typo.returncode == 2 and "no collector 'c7'" in typo.stderr
