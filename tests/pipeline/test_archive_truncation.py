"""Truncated and corrupt segments: info / reader / recover never trace back, recover keeps every
complete chunk. The reference (chunk offsets, messages per chunk) comes from mcap's own reader."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from pipeline.archive import info, layout, recover
from pipeline.archive.errors import ArchiveError
from pipeline.archive.mcapio import SegmentReader
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.archive.writer import WriterConfig
from schemas import decode


@pytest.fixture(scope="module")
def segment(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One finished segment with ~10 chunks, and its layout according to mcap's reader."""
    root = tmp_path_factory.mktemp("trunc")
    config = WriterConfig(attach_mjcf=False, chunk_size=12 * 1024)
    written, _ = write_synthetic_run(root / "run-1", batches=8, config=config, quarantine=1)
    path = written.segments[0].path
    data = path.read_bytes()
    chunks = []  # (end offset, messages, transition-batch messages)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        tx_channels = {i for i, c in summary.channels.items() if c.message_encoding == layout.TX_ENCODING}
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            msgs = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
            n_tx = sum(m.channel_id in tx_channels for m in msgs)
            chunks.append((index.chunk_start_offset + index.chunk_length, len(msgs), n_tx))
    boundaries, pos = [], 8  # top-level record boundaries, by walking the 9-byte record headers
    data_end = None
    while pos < len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        boundaries.append(pos)
        if opcode == 0x0F:
            data_end = pos
        pos += 9 + length
    assert len(chunks) >= 8 and data_end is not None
    assert sum(n for _, _, n in chunks) == 16  # 8 seqs x 2 collectors, each batch one message
    tx = [decode(p) for s in range(8) for c in ("c0", "c1") for h, p in written.batches[c] if h.seq == s]
    return {"path": path, "data": data, "chunks": chunks, "boundaries": set(boundaries), "data_end": data_end,
            "batches": tx, "messages": sum(n for _, n, _ in chunks)}


def _offsets(segment: dict) -> list[int]:
    size = len(segment["data"])
    first_end = segment["chunks"][0][0]
    rng = np.random.default_rng(0)
    picked = {0, 5, 8, 12, first_end - 1, first_end, first_end + 1, segment["data_end"], size - 30, size - 1, size}
    picked |= set(rng.integers(9, segment["data_end"], 12).tolist())
    return sorted(picked)


def _batches_before(segment: dict, cut: int) -> int:
    """Transition batches in chunks entirely before ``cut``: what a lenient reader must return."""
    return sum(n_tx for end, _, n_tx in segment["chunks"] if end <= cut)


def _expected(segment: dict, cut: int) -> tuple[int, bool]:
    """Messages in chunks entirely before ``cut``, and whether data is detectably lost."""
    messages = sum(n for end, n, _ in segment["chunks"] if end <= cut)
    lost = cut < segment["data_end"] and cut not in segment["boundaries"] and cut >= 8
    return messages, lost or cut < 8


def test_truncation_at_many_offsets(segment: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lenient_counts = []
    for i, cut in enumerate(_offsets(segment)):
        path = tmp_path / f"run-1-{cut:04d}.mcap"
        path.write_bytes(segment["data"][:cut])
        messages, lost = _expected(segment, cut)

        report = SegmentReader(path, strict=False).read_report()
        assert report.messages == messages, cut
        assert (report.error is not None) == lost, (cut, report)
        assert report.complete == (cut == len(segment["data"]))

        capsys.readouterr()
        code = info.main([str(path), "--json"])  # in-process: what `loco info --json` prints
        out = capsys.readouterr()
        assert code == (1 if cut < len(segment["data"]) else 0)
        summary = json.loads(out.out)
        assert summary["totals"]["messages"] == messages
        assert bool(summary["errors"]) == (cut < len(segment["data"]))
        assert len(out.err.strip().splitlines()) == (1 if code else 0), out.err

        run = open_run(path)
        if lost:
            with pytest.raises(ArchiveError) as err:
                run.read_columns(["reward"])
            assert "\n" not in str(err.value)
        else:
            run.read_columns(["reward"])
        if i % 3 == 0:  # lenient: the batches before the cut, exactly (how many, then each one)
            batches = list(open_run(path, strict=False).iter_batches())
            assert len(batches) == _batches_before(segment, cut), cut
            lenient_counts.append(len(batches))
            for (h, b), (h0, b0) in zip(batches, segment["batches"]):
                assert h == h0 and b.equals(b0)

        result = recover.recover(path, tmp_path / f"out-{cut}.mcap")
        assert result.messages == messages, cut
        assert result.exit_code == (0 if not lost else (1 if messages else 2)), (cut, result.report)
        if result.exit_code == 2:  # nothing readable: no output that looks like a recovered segment
            assert not result.output.exists()
            continue
        with open(result.output, "rb") as f:  # a valid, finished MCAP for mcap's own indexed reader
            reader = make_reader(f)
            assert sum(1 for _ in reader.iter_messages()) == messages
            if cut > segment["chunks"][0][0]:
                assert [m.name for m in reader.iter_metadata()] == ["loco.run"]
    # the lenient checks saw empty, partial and whole reads, not only one kind
    assert 0 in lenient_counts and 16 in lenient_counts and set(lenient_counts) - {0, 16}, lenient_counts


def test_recover_complete_file_keeps_everything(segment: dict, tmp_path: Path) -> None:
    result = recover.recover(segment["path"], tmp_path / "copy.mcap")
    assert result.exit_code == 0 and not result.lost and result.messages == segment["messages"]
    assert result.schemas == 2 and result.channels == 5 and result.metadata == 1
    original = [(h, b) for h, b in open_run(segment["path"]).iter_batches()]
    again = list(open_run(tmp_path / "copy.mcap").iter_batches())
    assert len(again) == len(original) and all(a[1].equals(b[1]) for a, b in zip(again, original))
    assert len(list(open_run(tmp_path / "copy.mcap").iter_quarantine())) == 1
    with pytest.raises(ArchiveError, match="exists"):
        recover.recover(segment["path"], tmp_path / "copy.mcap")


def test_corrupt_chunk_in_the_middle_is_skipped(segment: dict, tmp_path: Path) -> None:
    data = bytearray(segment["data"])
    (end2, n2, _) = segment["chunks"][2]
    data[end2 - 100] ^= 0xFF  # inside the third chunk's compressed records
    path = tmp_path / "run-1-0000.mcap"
    path.write_bytes(bytes(data))
    # The footer is intact, so this goes through the index: the chunk fails its CRC and is skipped.
    report = SegmentReader(path, strict=False).read_report()
    assert report.messages == segment["messages"] - n2 and report.bad_chunks == 1 and "corrupt chunk" in report.error
    with pytest.raises(ArchiveError, match="corrupt chunk"):
        SegmentReader(path).read_report()
    result = recover.recover(path, tmp_path / "fixed.mcap")
    assert result.exit_code == 1 and result.messages == segment["messages"] - n2 and result.dropped_bytes > 0
    summary = info.summarize(path)
    assert summary["segments"][0]["bad_chunks"] == 1 and summary["errors"]
    # Without the footer the sequential scan also skips the bad chunk and reads on.
    path.write_bytes(bytes(data[: segment["data_end"]]))
    report = SegmentReader(path, strict=False).read_report()
    assert not report.indexed and report.bad_chunks == 1 and report.messages == segment["messages"] - n2


def test_not_mcap_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    for path in (empty, junk):
        assert info.main([str(path)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not an MCAP file" in err[0]
        assert recover.main([str(path), "-o", str(tmp_path / "x.mcap"), "--force"]) == 2
        assert "nothing could be read" in capsys.readouterr().err
    assert info.main([str(tmp_path / "missing.mcap")]) == 2
    assert capsys.readouterr().err.strip() == f"loco info: error: {tmp_path / 'missing.mcap'} does not exist"


def test_loco_info_on_truncated_file_prints_one_line_no_traceback(segment: dict, tmp_path: Path) -> None:
    path = tmp_path / "run-1-0000.mcap"
    (end3, _, _), (end4, _, _) = segment["chunks"][3:5]
    path.write_bytes(segment["data"][: (end3 + end4) // 2])  # inside the fifth chunk
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "info", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert "cut off" in out.stderr and "counted" in out.stderr
    assert "run-1-0000.mcap" in out.stdout


def test_flipped_summary_offset_is_damaged_recoverable(segment: dict, tmp_path: Path) -> None:
    """A flipped byte in the footer's summary offset: the data all reads by a scan, but not through the
    index (the mcap library's reader fails): ``loco info`` says damaged (recoverable), exit 1; ``loco
    recover`` rewrites it complete with every message."""
    data = bytearray(segment["data"])
    summary_start_at = len(data) - 8 - 20  # footer body: summary_start u64, summary_offset_start u64, crc u32
    data[summary_start_at] ^= 0x01
    path = tmp_path / "run-1-0000.mcap"
    path.write_bytes(bytes(data))
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - whatever the mcap library raises
        list(make_reader(f).iter_messages())
    report = SegmentReader(path, strict=True).read_report()
    assert report.index_damaged and not report.complete and report.error is None
    assert report.messages == segment["messages"]  # every message still reads
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "info", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "damaged (recoverable)" in out.stderr and "damaged (recoverable)" in out.stdout
    fixed = tmp_path / "fixed.mcap"
    assert recover.main([str(path), "-o", str(fixed)]) == 0
    assert info.summarize(fixed)["complete"]
    with open(fixed, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == report.messages
