"""SegmentWriter: exact round trip, rotation, flush bound, crash bound, write errors (real MCAP files)."""

from __future__ import annotations

import errno
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from pipeline.archive import layout
from pipeline.archive.errors import ArchiveError, ArchiveWriteError
from pipeline.archive.mcapio import SegmentReader
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import SyntheticCollector, write_synthetic_run
from pipeline.archive.writer import SegmentInfo, SegmentWriter, WriterConfig
from schemas import CheckpointManifest, decode, decode_event

SMALL = WriterConfig(attach_mjcf=False, chunk_size=64 * 1024)


class FakeClock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _count_nonseeking(path: Path) -> int:
    """Messages mcap's own NonSeekingReader gets out of ``path`` before the data ends."""
    count = 0
    with open(path, "rb") as f:
        try:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                count += 1
        except (McapError, EOFError, ValueError):  # EndOfFile and friends at the cut
            pass
        except Exception as exc:  # struct.error on a cut record header
            if type(exc).__name__ != "error":
                raise
    return count


def test_round_trip_is_exact(tmp_path: Path) -> None:
    written, _ = write_synthetic_run(tmp_path / "run-1", quarantine=2)
    run = open_run(tmp_path / "run-1")
    got = list(run.iter_batches())
    want = [decode(p) for c in ("c0", "c1") for _, p in written.batches[c]]
    assert len(got) == len(want) == 12
    by_key = {(h.collector_id, h.seq): b for h, b in got}
    for header, batch in want:
        assert by_key[(header.collector_id, header.seq)].equals(batch)
    assert [(h.collector_id, h.seq) for h, _ in got] == [(c, s) for s in range(6) for c in ("c0", "c1")]
    assert [e for e in run.iter_events()] == [decode_event(e) for e in written.events]
    quarantined = list(run.iter_quarantine())
    assert [(q.source_key, q.payload, q.reason) for q in quarantined] == written.quarantined
    assert quarantined[0].collector_id == "c0"

    # MCAP level: topics, encodings, schema names, sequence = seq, times as written; the official
    # indexed reader agrees.
    with open(written.segments[0].path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: (c.message_encoding, summary.schemas.get(c.schema_id)) for c in summary.channels.values()}
        tx_encoding, tx_schema = topics["loco/run-1/tx/c0"]
        assert tx_encoding == "arrow.ipc" and tx_schema.name == "loco.TransitionBatch"
        assert tx_schema.encoding == "arrow.ipc"
        ev_encoding, ev_schema = topics["loco/run-1/ev/c1"]
        assert ev_encoding == "json" and ev_schema.name == "loco.Event" and ev_schema.encoding == "jsonschema"
        assert topics["loco/run-1/quarantine"] == ("loco.quarantine", None)
        messages = [(ch.topic, m) for _, ch, m in reader.iter_messages(log_time_order=False)]
    tx = [m for topic, m in messages if topic == "loco/run-1/tx/c1"]
    headers = [h for h, _ in written.batches["c1"]]
    assert [m.sequence for m in tx] == [h.seq for h in headers]
    assert [m.publish_time for m in tx] == [h.created_unix_ns for h in headers]
    assert all(m.log_time > 1_700_000_000_000_000_000 for m in tx)


def test_every_segment_has_run_metadata_and_attachments(tmp_path: Path) -> None:
    checkpoint = CheckpointManifest(
        variant="ppo_expert", version=3, created_unix_ns=1, git_rev="abc", config={"lr": 3e-4}, data_hash="d",
        samples=10, wall_time_s=1.5, metrics={"return": 1.0}, weights_file="weights.pt", sha256="0" * 64,
    )
    config = WriterConfig(chunk_size=16 * 1024, rotate_bytes=40_000)  # attach_mjcf: the real go1.xml
    written, _ = write_synthetic_run(
        tmp_path / "r", "r", config=config, run_config={"envs": 2}, checkpoint=checkpoint, events=False
    )
    assert len(written.segments) >= 3
    from pipeline.sim.scene import go1_mjcf_path

    mjcf = go1_mjcf_path().read_bytes()
    run = open_run(tmp_path / "r")
    for info in written.segments:
        meta = run.metadata() if info.index == 0 else None
        attachments = run.attachments(info.path)
        assert attachments[layout.ATTACHMENT_MJCF] == mjcf
        assert CheckpointManifest.from_json(attachments[layout.ATTACHMENT_CHECKPOINT]) == checkpoint
        records = [r for r in SegmentReader(info.path).records() if type(r).__name__ == "Metadata"]
        assert [r.name for r in records] == ["loco.run"]
        assert records[0].metadata["run_id"] == "r" and records[0].metadata["segment_index"] == str(info.index)
        assert '"envs": 2' in records[0].metadata["config"]
        if meta is not None:
            assert meta["loco.run"]["run_id"] == "r"


def test_rotation_by_size_gives_segments_that_all_read(tmp_path: Path) -> None:
    config = WriterConfig(attach_mjcf=False, chunk_size=8 * 1024, rotate_bytes=40_000)
    written, writer = write_synthetic_run(tmp_path / "run-1", batches=10, config=config)
    segments = written.segments
    assert len(segments) >= 4
    assert [s.index for s in segments] == list(range(len(segments)))
    assert all(s.complete and s.path.name == f"run-1-{s.index:04d}.mcap" for s in segments)
    payload = max(len(p) for c in written.batches.values() for _, p in c)
    assert all(s.bytes <= config.rotate_bytes + config.chunk_size + payload for s in segments[:-1])
    assert writer.finished == segments
    run = open_run(tmp_path / "run-1")
    assert run.segments == tuple(s.path for s in segments)
    reports = run.check()
    assert all(r.complete and r.indexed and r.error is None for r in reports)
    assert sum(r.messages for r in reports) == sum(s.messages for s in segments)
    assert sum(1 for _ in run.iter_batches()) == 20
    assert sum(s.batches.get("c0", 0) for s in segments) == 10
    assert segments[0].seq_range["c0"][0] == 0
    assert max(s.seq_range["c1"][1] for s in segments if "c1" in s.seq_range) == 9


def test_rotation_by_time_and_no_empty_segments(tmp_path: Path) -> None:
    clock = FakeClock()
    closed: list[SegmentInfo] = []
    writer = SegmentWriter(tmp_path, "t", WriterConfig(attach_mjcf=False, rotate_s=10.0), clock=clock,
                           on_segment_closed=closed.append)
    gen = SyntheticCollector("t", "c0")
    for _ in range(3):
        header, payload = gen.next_payload()
        writer.write_batch("c0", header.seq, payload, 1, 1)
        clock.now += 4.0  # 0, 4, 8 s: the third write is still in the first segment
    assert closed == []
    clock.now = 10.5
    writer.maybe_flush()
    assert [c.messages for c in closed] == [3]
    clock.now = 100.0  # idle: no segment is open, none is created
    writer.maybe_flush()
    assert writer.current_path is None and len(list(tmp_path.glob("*.mcap"))) == 1
    header, payload = gen.next_payload()
    writer.write_batch("c0", header.seq, payload, 2, 2)
    writer.close()
    writer.close()  # idempotent
    assert [c.index for c in closed] == [0, 1]
    with pytest.raises(ArchiveError, match="closed"):
        writer.write_batch("c0", 9, payload, 3, 3)


def test_flush_puts_every_earlier_message_on_disk(tmp_path: Path) -> None:
    clock = FakeClock()
    config = WriterConfig(attach_mjcf=False, chunk_size=64 * 1024 * 1024, flush_interval_s=1.0)
    writer = SegmentWriter(tmp_path, "f", config, clock=clock)
    gen = SyntheticCollector("f", "c0")
    copy = tmp_path / "copy.mcap"
    written = 0
    for round_ in range(3):
        for _ in range(4):
            header, payload = gen.next_payload()
            writer.write_batch("c0", header.seq, payload, header.seq, header.seq)
            written += 1
            clock.now += 0.1
        shutil.copyfile(writer.current_path, copy)  # type: ignore[arg-type]
        assert _count_nonseeking(copy) == 4 * round_  # the open chunk is not on disk yet
        clock.now += 1.0
        assert writer.maybe_flush()
        assert not writer.maybe_flush()  # nothing more to do within the interval
        shutil.copyfile(writer.current_path, copy)  # type: ignore[arg-type]
        assert _count_nonseeking(copy) == written
        report = SegmentReader(copy, strict=True).read_report()
        assert report.messages == written and not report.complete and report.error is None
    writer.close()


def test_write_error_surfaces_and_keeps_earlier_data(tmp_path: Path) -> None:
    class DiskFull:
        """A file that accepts ``budget`` bytes, then fails like a full disk (ENOSPC)."""

        def __init__(self, path: Path, budget: int) -> None:
            self.f = open(path, "wb")  # noqa: SIM115 - closed by the writer
            self.budget = budget
            self.closed = False

        def write(self, data: bytes) -> int:
            if len(data) > self.budget:
                self.f.write(bytes(data)[: self.budget])
                self.budget = 0
                raise OSError(errno.ENOSPC, "No space left on device")
            self.budget -= len(data)
            return self.f.write(data)

        def flush(self) -> None:
            self.f.flush()

        def close(self) -> None:
            self.closed = True
            self.f.close()

    files: list[DiskFull] = []

    def opener(path: Path) -> DiskFull:
        files.append(DiskFull(path, budget=120_000))
        return files[-1]

    closed: list[SegmentInfo] = []
    writer = SegmentWriter(tmp_path, "e", SMALL, opener=opener, on_segment_closed=closed.append)  # type: ignore[arg-type]
    gen = SyntheticCollector("e", "c0", envs=2, steps=5)
    flushed = 0
    with pytest.raises(ArchiveWriteError) as info:
        for _ in range(200):
            header, payload = gen.next_payload()
            writer.write_batch("c0", header.seq, payload, 1, 1)
            writer.flush()
            flushed += 1
    assert info.value.errno == errno.ENOSPC and "No space left" in str(info.value)
    assert files[0].closed and [c.complete for c in closed] == [False]
    assert 0 < flushed < 200
    run = open_run(tmp_path, strict=False)
    assert sum(1 for _ in run.iter_batches()) == flushed  # everything flushed before the error
    assert run.reports[Path(files[0].f.name)].error is not None
    with pytest.raises(ArchiveWriteError, match="earlier error"):
        writer.write_batch("c0", 999, payload, 1, 1)
    writer.close()  # does not raise again


def test_open_error_and_bad_ids(tmp_path: Path) -> None:
    def opener(path: Path):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    writer = SegmentWriter(tmp_path, "p", SMALL, opener=opener)
    with pytest.raises(ArchiveWriteError, match="Permission denied"):
        writer.write_event("c0", b"{}", 1)
    with pytest.raises(ArchiveError, match="run_id"):
        SegmentWriter(tmp_path, "bad/run", SMALL)
    with pytest.raises(ArchiveError, match="collector_id"):
        SegmentWriter(tmp_path, "p2", SMALL).write_batch("no such/collector", 0, b"x", 1, 1)
    with pytest.raises(ArchiveError, match="compression"):
        WriterConfig(compression="gzip")  # type: ignore[arg-type]


def test_restarted_writer_continues_numbering(tmp_path: Path) -> None:
    first, _ = write_synthetic_run(tmp_path, "r", batches=2, events=False)
    second, _ = write_synthetic_run(tmp_path, "r", batches=2, events=False, config=WriterConfig(
        attach_mjcf=False, compression="lz4"))
    assert [s.index for s in first.segments] == [0] and [s.index for s in second.segments] == [1]
    run = open_run(tmp_path)
    assert len(run.segments) == 2 and sum(1 for _ in run.iter_batches()) == 8


def test_compressions_read_back(tmp_path: Path) -> None:
    for compression in ("zstd", "lz4", "none"):
        config = WriterConfig(attach_mjcf=False, compression=compression, chunk_size=32 * 1024)
        written, _ = write_synthetic_run(tmp_path / compression, "r", batches=3, config=config, events=False)
        report = SegmentReader(written.segments[0].path).read_report()
        assert report.messages == 6 and report.complete
        assert (report.compressed_bytes == report.uncompressed_bytes) == (compression == "none")


CHILD = textwrap.dedent(
    """
    import sys, time
    from pipeline.archive.writer import SegmentWriter, WriterConfig

    class Clock:  # fake monotonic time: 0.25 s per write
        now = 0.0
        def __call__(self):
            return self.now

    clock = Clock()
    cfg = WriterConfig(attach_mjcf=False, chunk_size=1 << 30, flush_interval_s=float(sys.argv[2]))
    writer = SegmentWriter(sys.argv[1], "k", cfg, clock=clock)
    payload = bytes(2000)
    for i in range(int(sys.argv[3])):
        writer.write_batch("c0", i, payload, i, i)
        print(i, clock.now, flush=True)
        clock.now += 0.25
    print("done", flush=True)
    time.sleep(120)  # killed here, with the last chunk still open
    """
)


def test_sigkill_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    """A writer killed with SIGKILL keeps every message written at least ``flush_interval_s`` (of its
    clock, a fake one here) before its last write; chunks are huge, so only the time-based flush puts
    anything on disk, and the messages after the last flush are lost (the kill is not vacuous)."""
    interval, n = 1.0, 40
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path), str(interval), str(n)],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    lines: list[tuple[int, float]] = []
    for line in child.stdout:
        if line.strip() == "done":
            break
        seq, t = line.split()
        lines.append((int(seq), float(t)))
    child.kill()
    child.wait()
    assert [seq for seq, _ in lines] == list(range(n))
    last_t = lines[-1][1]
    must_keep = sum(1 for _, t in lines if t <= last_t - interval)  # 0..35 at 0.25 s per write
    kept = SegmentReader(tmp_path / "k-0000.mcap", strict=False).read_report().messages
    assert must_keep == 36
    assert must_keep <= kept < n, kept
