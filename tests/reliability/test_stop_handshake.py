"""The stop handshake in-process: the recorder confirms (``loco/<run>/ack/<collector>``) only a stopped
collector whose batches 0..last_seq are all there; a collector's linger ends on such a confirmation and
not on a smaller one. The multi-host run of the same (a link cut, then the handshake) is
``test_netns.py::test_three_second_link_cut_until_collectors_stop``."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from pipeline.bus import BusConfig, ack_key, block_wait_before_close_us, build_config, open_session


def _acks(recorder, progress: list | None = None) -> list[tuple[str, int]]:
    """The final acks queued (``progress`` collects the ``{"have": n}`` progress acks)."""
    out = []
    while not recorder._replays.empty():
        verb, key, payload = recorder._replays.get_nowait()
        assert verb == "put"
        message = json.loads(payload)
        if "have" in message:
            (progress if progress is not None else []).append((key, message["have"]))
            continue
        out.append((key, message["last_seq"]))
    return out


def _payload(collector_id: str, seq: int) -> bytes:
    """A real, schema-valid transition batch (2 zero rows) from ``collector_id``."""
    from schemas.transition import BatchHeader, allocate_columns, encode_columns

    header = BatchHeader(run_id="h", collector_id=collector_id, seq=seq, obs_dim=4, policy_id="scripted",
                         created_unix_ns=time.time_ns(), reward_terms=("r",))
    return encode_columns(header, allocate_columns(2, 4, 1))


def _staged_recorder(tmp_path: Path, flush_s: float, **kw):
    """A recorder with its real writer thread (what ``run()`` builds), not yet listening."""
    from pipeline.archive.writer import SegmentWriter, WriterConfig
    from pipeline.record import RecordConfig, Recorder
    from pipeline.record.stage import WriteStage

    recorder = Recorder(RecordConfig(run_id="h", out=tmp_path, **kw))
    recorder.run_dir.mkdir(parents=True)
    writer = SegmentWriter(recorder.run_dir, "h", WriterConfig(flush_interval_s=flush_s, rotate_s=3600.0,
                                                               attach_mjcf=False))
    recorder.stage = WriteStage(writer, 16)
    return recorder


def _settle(stage, timeout: float = 5.0) -> None:
    """Wait until the writer thread has run every call submitted so far."""
    deadline = time.monotonic() + timeout
    while stage.done < stage.submitted:
        assert stage.error is None, stage.error
        if time.monotonic() > deadline:  # a hang guard, not a speed claim
            raise TimeoutError(f"the writer thread ran {stage.done} of {stage.submitted} calls in {timeout} s")
        time.sleep(0.01)


def test_progress_acks_confirm_only_batches_the_writer_handed_to_the_os(tmp_path: Path) -> None:
    """A recorder SIGKILLed right after an ack must have every batch it confirmed in its file: batches
    still in the writer's open chunk are not confirmed (progress or final); after the flush they are."""
    recorder = _staged_recorder(tmp_path, flush_s=3600.0)
    recorder._on_alive("loco/h/alive/c0", True)
    for seq in (0, 1, 2):
        recorder._on_tx("loco/h/tx/c0", _payload("c0", seq), time.time_ns())
    _settle(recorder.stage)
    state = recorder.collectors["c0"]
    assert state.seen.prefix == 2 and recorder.stage.writer.unflushed_bytes > 0
    progress: list = []
    recorder._send_acks(time.monotonic())
    assert _acks(recorder, progress) == [] and progress == []  # all 3 are in the open chunk: none confirmed
    recorder.stage.submit("flush")
    _settle(recorder.stage)
    assert recorder.stage.durable == recorder.stage.submitted
    recorder._send_acks(time.monotonic() + 1.0)
    assert _acks(recorder, progress) == [] and progress == [(ack_key("h", "c0"), 2)]
    recorder._on_tx("loco/h/tx/c0", _payload("c0", 3), time.time_ns())  # seq 3 arrives after the flush
    _settle(recorder.stage)
    recorder._send_acks(time.monotonic() + 2.0)
    assert _acks(recorder, progress) == [] and progress[-1] == (ack_key("h", "c0"), 2)  # still 2, not 3
    state.stopped, state.stop_last_seq = True, 3  # its stop event: complete, but seq 3 is not durable
    submitted = recorder.stage.submitted
    recorder._send_acks(time.monotonic() + 3.0)
    assert _acks(recorder) == [] and recorder.stage.submitted == submitted + 1  # no final ack; a flush asked
    _settle(recorder.stage)
    recorder._send_acks(time.monotonic() + 3.1)
    assert _acks(recorder) == [(ack_key("h", "c0"), 3)]  # the next tick confirms it
    recorder.stage.close()
    from pipeline.archive.reader import open_run
    from pipeline.record.recorder import peek_batch

    seqs = sorted(peek_batch(m.data)[0] for _, info, m in open_run(recorder.run_dir).iter_raw() if info.kind == "tx")
    assert seqs == [0, 1, 2, 3]


def test_recorder_confirms_only_complete_stopped_collectors(tmp_path: Path) -> None:
    recorder = _staged_recorder(tmp_path, flush_s=1e-6, until_collectors_stop=2)
    for cid in ("c0", "c1", "c2"):
        recorder._on_alive(f"loco/h/alive/{cid}", True)
    c0, c1 = (recorder.collectors[c] for c in ("c0", "c1"))
    for seq in (0, 1, 2):
        recorder._on_tx("loco/h/tx/c0", _payload("c0", seq), time.time_ns())
    for seq in (0, 2):  # seq 1 missing
        recorder._on_tx("loco/h/tx/c1", _payload("c1", seq), time.time_ns())
    recorder._on_tx("loco/h/tx/c2", _payload("c2", 0), time.time_ns())  # written and flushed at once (flush_s ~0)
    _settle(recorder.stage)
    c0.stopped = c1.stopped = True
    c0.stop_last_seq = c1.stop_last_seq = 2
    now = time.monotonic()
    recorder._send_acks(now)
    progress: list = []
    assert _acks(recorder, progress) == [(ack_key("h", "c0"), 2)]  # c1 has a gap, c2 has not stopped
    assert progress == [(ack_key("h", "c2"), 0)]  # running c2: told it holds 0..0
    recorder._send_acks(now + 0.1)
    assert _acks(recorder) == []  # repeated every 0.5 s, not every tick
    recorder._on_tx("loco/h/tx/c1", _payload("c1", 1), time.time_ns())
    _settle(recorder.stage)
    recorder._send_acks(now + 0.6)
    assert _acks(recorder) == [(ack_key("h", "c0"), 2), (ack_key("h", "c1"), 2)]
    recorder._on_alive("loco/h/alive/c0", False)  # gone: nobody to confirm to
    recorder._send_acks(now + 1.2, force=True)
    assert _acks(recorder) == [(ack_key("h", "c1"), 2)]
    assert recorder._done_waiting([None]) and recorder.exit_reason == "collectors_stopped"


@pytest.mark.timeout(60)
def test_collector_linger_ends_on_a_confirmation_of_its_last_seq() -> None:
    from collectors.publisher import CollectorBus

    session = open_session(BusConfig(mode="peer", connect=(), listen=()))
    try:
        bus = CollectorBus(session, "h", "c0", 42, "scripted", ("r",))
        bus.stats.last_seq = 7
        assert not bus.wait_acked(0.2)  # nobody confirms: the linger runs out unconfirmed

        def ack(last_seq: int | str) -> SimpleNamespace:
            payload = last_seq.encode() if isinstance(last_seq, str) else json.dumps({"last_seq": last_seq}).encode()
            return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload))

        bus._on_ack(ack("not json"))
        bus._on_ack(ack(6))  # the recorder still misses seq 7
        assert bus.acked_seq == 6 and not bus.wait_acked(0.1)
        threading.Timer(0.2, bus._on_ack, args=(ack(7),)).start()
        # the confirmation ends the wait: a linger far beyond the test's timeout (60 s) returns True,
        # so the wait was ended by the ack, not by running its time out
        assert bus.wait_acked(3600.0) and bus.acked_seq == 7
        cancel = threading.Event()
        cancel.set()
        bus.stats.last_seq = 9
        assert not bus.wait_acked(5.0, cancel)  # a second Ctrl-C cuts the linger short
        bus.close()
    finally:
        session.close()


def test_block_close_after_follows_a_short_lease(tmp_path: Path) -> None:
    key = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    assert block_wait_before_close_us(10_000) == 10_000_000  # Zenoh's default lease: 10 s as before
    assert block_wait_before_close_us(1_000) == 2_000_000
    assert block_wait_before_close_us(100) == 1_000_000 and block_wait_before_close_us(60_000) == 10_000_000
    path = tmp_path / "lease.json5"
    path.write_text("{ transport: { link: { tx: { lease: 1000 } } } }")
    assert json.loads(build_config(BusConfig(zenoh_config=path)).get_json(key)) == 2_000_000
    path.write_text("{ transport: { link: { tx: { lease: 1000, queue: { congestion_control: "
                    "{ block: { wait_before_close: 3000000 } } } } } } }")
    assert json.loads(build_config(BusConfig(zenoh_config=path)).get_json(key)) == 3_000_000  # the file wins
