"""Recorder end to end: real collectors, router and recorder processes on loopback; exact counts.

Plus unit tests of the recorder's sequence accounting (:class:`pipeline.record.SeqSet`).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.bus import BusConfig, ev_key, open_session, tx_key
from pipeline.record import SeqSet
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


def loco_info(path: Path) -> dict:
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "info", str(path), "--json"], capture_output=True,
                         text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


# ------------------------------------------------------------------------------------ SeqSet


def test_seqset_gaps_by_hand() -> None:
    s = SeqSet()
    for seq in (0, 1, 2, 5, 7, 6, 9):
        assert s.add(seq)
    assert not s.add(6) and 6 in s and 3 not in s
    assert s.max == 9 and s.count == 7
    assert s.gaps(9) == [(3, 4), (8, 8)]
    assert s.gaps(12) == [(3, 4), (8, 8), (10, 12)]
    assert s.gaps(1) == []
    assert SeqSet().gaps(-1) == [] and SeqSet().gaps(2) == [(0, 2)]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 60), max_size=80), st.integers(-1, 70))
def test_seqset_matches_a_python_set(seqs: list[int], last: int) -> None:
    s, model = SeqSet(), set()
    for seq in seqs:
        assert s.add(seq) == (seq not in model)
        model.add(seq)
    assert s.count == len(model) and s.max == max(model, default=-1)
    expected = [q for q in range(last + 1) if q not in model]
    got = [q for a, b in s.gaps(last) for q in range(a, b + 1)]
    assert got == expected


# ------------------------------------------------------------------------------- multi-process


@pytest.mark.timeout(90)
def test_three_collectors_every_seq_exactly_once(procs: Procs, tmp_path: Path) -> None:
    router = start_router(procs)
    run, out = "three", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "3"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collectors = [
        procs.start(f"c{i}", *collector_args(run, f"c{i}", router, "--transitions", "600", "--seed", str(i)))
        for i in range(3)
    ]
    for proc in collectors:
        assert proc.wait(60) == 0, proc.stderr
    assert recorder.wait(30) == 0, recorder.stderr
    summary = recorder.last_json()
    assert summary["exit"] == "collectors_stopped" and summary["missing"] == 0 and summary["quarantined"] == 0

    reported = {proc.name: proc.last_json() for proc in collectors}
    seqs = mcap_seqs(out / run)
    manifest = read_manifest(out / run)
    assert manifest is not None and manifest.finished
    info = loco_info(out / run)
    for cid, done in reported.items():
        assert done["transitions"] == 600 and done["batches"] == 30 and done["last_seq"] == 29
        assert sorted(seqs[cid]) == list(range(done["batches"])), f"{cid}: not every seq exactly once"
        account = manifest.collectors[cid]
        assert account.stopped and not account.lost and account.missing == 0 and account.duplicates == 0
        assert account.received + account.recovered == done["batches"]
        assert account.transitions == done["transitions"] and account.last_seq == done["last_seq"]
        entry = info["collectors"][cid]
        assert (entry["batches"], entry["transitions"]) == (done["batches"], done["transitions"])
        assert entry["missing"] == 0 and entry["duplicates"] == 0
    assert info["totals"]["transitions"] == sum(d["transitions"] for d in reported.values())
    assert info["complete"] and info["totals"]["quarantined"] == 0


def _rewrite(payload: bytes, **meta: bytes) -> bytes:
    """The batch in ``payload`` with schema metadata keys ``loco.<key>`` replaced (bypasses encode())."""
    batch = pa.ipc.open_stream(pa.py_buffer(payload)).read_next_batch()
    metadata = dict(batch.schema.metadata)
    metadata.update({f"loco.{k}".encode(): v for k, v in meta.items()})
    batch = batch.replace_schema_metadata(metadata)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch)
    return sink.getvalue().to_pybytes()


@pytest.mark.timeout(90)
def test_foreign_payloads_are_quarantined_and_valid_data_is_intact(procs: Procs, tmp_path: Path) -> None:
    import zenoh

    from pipeline.archive.synthetic import SyntheticCollector

    router = start_router(procs)
    run, out = "foreign", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "1"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collector = procs.start("c0", *collector_args(run, "c0", router, "--seconds", "6"))

    _, valid = SyntheticCollector(run, "c0").next_payload()
    rng = np.random.default_rng(0)
    junk = [
        rng.bytes(1000),  # random bytes
        rng.bytes(64),
        b"",  # empty
        _rewrite(valid, version=b"3"),  # a future version
        _rewrite(valid, version=b"0"),  # an unknown version
        _rewrite(valid, collector_id=b"c9"),  # a header that does not match its key
        valid[: len(valid) // 2],  # cut in half
    ]
    session = open_session(BusConfig(connect=(router,), listen=()))
    try:
        publisher = session.declare_publisher(
            tx_key(run, "c0"), congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
        )
        events = session.declare_publisher(ev_key(run, "c0"), congestion_control=zenoh.CongestionControl.BLOCK)

        def c0_is_recording() -> bool:
            manifest = read_manifest(out / run)
            return manifest is not None and manifest.collectors.get("c0") is not None and (
                manifest.collectors["c0"].received > 0
            )

        wait_for(c0_is_recording, 40, "c0's first batches in the manifest")
        for payload in junk:
            publisher.put(payload)
        events.put(b'{"not": "an event"}')

        def all_quarantined() -> bool:
            manifest = read_manifest(out / run)
            return manifest is not None and manifest.collectors["c0"].quarantined == len(junk) + 1

        wait_for(all_quarantined, 20, "the foreign payloads to be quarantined")
        assert collector.popen.poll() is None, "the collector ended before the test could interfere"
        publisher.undeclare()
        events.undeclare()
    finally:
        session.close()
    assert collector.wait(60) == 0, collector.stderr
    assert recorder.wait(30) == 0, recorder.stderr

    done = collector.last_json()
    summary = recorder.last_json()
    assert summary["quarantined"] == len(junk) + 1 and summary["missing"] == 0
    assert "quarantined" in recorder.stderr
    assert sorted(mcap_seqs(out / run)["c0"]) == list(range(done["batches"]))
    manifest = read_manifest(out / run)
    assert manifest is not None and manifest.collectors["c0"].transitions == done["transitions"]
    info = loco_info(out / run)
    assert info["totals"]["quarantined"] == len(junk) + 1
    assert info["collectors"]["c0"]["batches"] == done["batches"] and info["collectors"]["c0"]["missing"] == 0
    reasons = " ".join(info["quarantine_reasons"])
    assert "newer than this reader" in reasons and "unknown version" in reasons and "c9" in reasons


def test_recorder_user_errors_are_one_line(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "record", "--run-id", "bad/id"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "run-id" in out.stderr
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "record", "--zenoh-config", "missing.json5"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2 and "no Zenoh config file" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not list(tmp_path.rglob("*.mcap"))  # refused, not run


@pytest.mark.timeout(90)
def test_recorder_fills_a_gap_from_the_collectors_replay_queryable(procs: Procs, tmp_path: Path) -> None:
    """A batch that never arrives live (a plain publisher, no Zenoh recovery) is fetched through
    ``loco/<run>/replay/<collector>``; the test plays the collector, so the gap is certain."""
    import zenoh

    from pipeline.archive.synthetic import SyntheticCollector
    from pipeline.bus import replay_key
    from schemas import Event, encode_event

    router = start_router(procs)
    run, out = "replay", tmp_path / "runs"
    recorder = procs.start("recorder", *recorder_args(run, out, router, "--until-collectors-stop", "1",
                                                      "--replay-after-s", "0.5"))
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    payloads = [payload for _, payload in SyntheticCollector(run, "c0").payloads(6)]
    asked: list[str] = []

    def on_query(query: zenoh.Query) -> None:
        with query:
            asked.append(str(query.parameters))
            first, last = int(query.parameters["first"]), int(query.parameters["last"])
            for seq in range(first, min(last, 5) + 1):
                query.reply(replay_key(run, "c0"), payloads[seq])

    session = open_session(BusConfig(connect=(router,), listen=()))
    try:
        queryable = session.declare_queryable(replay_key(run, "c0"), on_query)
        publisher = session.declare_publisher(tx_key(run, "c0"), congestion_control=zenoh.CongestionControl.BLOCK)
        events = session.declare_publisher(ev_key(run, "c0"), congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(1.0)  # let the routes settle (plain publishers have no history to fall back on)
        for seq in (0, 1, 2, 4, 5):  # seq 3 is never published live
            publisher.put(payloads[seq])
        stop = Event(run, "c0", "stop", time.time_ns(), {"last_seq": 5, "transitions": 6 * 32, "reason": "done"})
        events.put(encode_event(stop))
        assert recorder.wait(40) == 0, recorder.stderr
        for entity in (queryable, publisher, events):
            entity.undeclare()
    finally:
        session.close()
    summary = recorder.last_json()
    account = summary["per_collector"]["c0"]
    assert account["missing"] == 0 and account["recovered"] >= 1 and summary["replay_queries"] >= 1
    assert asked and "first=3" in asked[0]
    assert sorted(mcap_seqs(out / run)["c0"]) == list(range(6))


def test_a_lost_collector_counts_as_finished_only_after_the_grace_time(tmp_path: Path) -> None:
    from pipeline.record import RecordConfig, Recorder

    recorder = Recorder(RecordConfig(run_id="g", out=tmp_path, until_collectors_stop=2, lost_grace_s=5.0))
    recorder._on_alive("loco/g/alive/c0", True)
    recorder._on_alive("loco/g/alive/c1", True)
    recorder.collectors["c0"].stopped = True
    grace: list[float | None] = [None]
    recorder._on_alive("loco/g/alive/c1", False)  # a partition, or a crash: lost from now on
    assert recorder.collectors["c1"].lost and not recorder._done_waiting(grace)
    recorder._on_alive("loco/g/alive/c1", True)  # it came back: not lost
    assert not recorder.collectors["c1"].lost and not recorder._done_waiting(grace)
    recorder._on_alive("loco/g/alive/c1", False)
    recorder.collectors["c1"].lost_since = time.monotonic() - 6.0  # gone for longer than the grace time
    assert recorder._done_waiting(grace) and recorder.exit_reason == "collectors_stopped"
    assert recorder.manifest(finished=False).collectors["c1"].lost
