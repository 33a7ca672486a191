"""Chunk decompression and chunk reads of ``pipeline.archive.mcapio``: Arrow's codecs with a fallback,
a scratch buffer reused from chunk to chunk. The reference is mcap's own reader."""

from __future__ import annotations

import io
import os
import struct
from pathlib import Path

import lz4.frame
import numpy as np
import pyarrow as pa
import pytest
import zstandard
from mcap.reader import make_reader

from pipeline.archive.errors import ArchiveError
from pipeline.archive.mcapio import SegmentReader, _Corrupt, _decompress, _read_chunk_body, iter_chunk_payloads
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.archive.writer import WriterConfig
from schemas import FIELD_NAMES, decode

PAYLOAD = os.urandom(50_000) + bytes(70_000)  # half incompressible, half runs


@pytest.mark.parametrize("store_size", [True, False])
def test_lz4_frames_with_and_without_a_stored_size_decompress_exactly(store_size: bool) -> None:
    packed = lz4.frame.compress(PAYLOAD, store_size=store_size)
    assert bytes(_decompress("lz4", memoryview(packed), len(PAYLOAD))) == PAYLOAD


def test_zstd_and_uncompressed_chunks_decompress_exactly() -> None:
    packed = zstandard.ZstdCompressor().compress(PAYLOAD)
    assert bytes(_decompress("zstd", memoryview(packed), len(PAYLOAD))) == PAYLOAD
    assert bytes(_decompress("", memoryview(PAYLOAD), len(PAYLOAD))) == PAYLOAD


@pytest.mark.parametrize("compression, packed", [
    ("lz4", lz4.frame.compress(PAYLOAD)),
    ("lz4", lz4.frame.compress(PAYLOAD, store_size=False)),
    ("zstd", zstandard.ZstdCompressor().compress(PAYLOAD)),
    ("", PAYLOAD),
])
@pytest.mark.parametrize("delta", [-1, 1])
def test_a_size_that_disagrees_with_the_chunk_header_is_corrupt(compression: str, packed: bytes, delta: int) -> None:
    """Arrow's lz4 would hand back a buffer of the claimed size with garbage at the end: the frame's
    own size is checked first, and every codec's result length after."""
    with pytest.raises(_Corrupt, match=r"decompressed to|lz4|zstd"):
        _decompress(compression, memoryview(packed), len(PAYLOAD) + delta)


@pytest.mark.parametrize("compression, packed", [
    ("lz4", b"junk" * 10),
    ("lz4", lz4.frame.compress(PAYLOAD)[:-100]),
    ("zstd", b"junk" * 10),
    ("zstd", zstandard.ZstdCompressor().compress(PAYLOAD)[:-100]),
    ("gzip", b"whatever"),
])
def test_junk_truncated_or_unknown_compression_is_corrupt_not_a_traceback(compression: str, packed: bytes) -> None:
    with pytest.raises(_Corrupt):
        _decompress(compression, memoryview(packed), len(PAYLOAD))


def test_a_flipped_byte_in_an_lz4_chunk_is_caught_by_the_crc(tmp_path: Path) -> None:
    """lz4 frames carry no checksum of their own: a flipped literal decompresses "fine", and only the
    chunk CRC tells. The chunk is reported and skipped, the others read."""
    config = WriterConfig(attach_mjcf=False, compression="lz4", chunk_size=16 * 1024)
    written, _ = write_synthetic_run(tmp_path / "run", batches=6, config=config, events=False)
    path = written.segments[0].path
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 3
    index = summary.chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[index.chunk_start_offset + index.chunk_length // 2] ^= 0xFF  # inside the compressed records
    path.write_bytes(bytes(data))
    reader = SegmentReader(path, strict=False)
    messages = sum(1 for _ in reader.messages())
    assert reader.report is not None and reader.report.bad_chunks == 1
    assert 0 < messages < 12
    with pytest.raises(ArchiveError, match=r"CRC|lz4"):
        sum(1 for _ in SegmentReader(path).messages())


def test_a_chunk_read_past_the_end_of_the_file_is_corrupt() -> None:
    with pytest.raises(_Corrupt, match="cut off"):
        _read_chunk_body(io.BytesIO(b"x" * 10), 20)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("prefetch", [0, 2])
def test_messages_of_earlier_chunks_survive_later_reads(tmp_path: Path, compression: str, prefetch: int) -> None:
    """Chunks are read into one scratch buffer per thread: every message must still be intact after all
    the chunks behind it have been read (uncompressed chunks are copied out of the scratch)."""
    config = WriterConfig(attach_mjcf=False, compression=compression, chunk_size=8 * 1024)
    written, _ = write_synthetic_run(tmp_path / "run", batches=8, envs=4, steps=8, config=config, events=False)
    path = written.segments[0].path
    with open(path, "rb") as f:
        reference = [bytes(m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    reader = SegmentReader(path, prefetch=prefetch)
    kept = [m.data for _, m in reader.messages()]  # views, held until every chunk is read
    assert reader.chunk_stats.chunks >= 8
    assert [bytes(v) for v in kept] == reference
    sequential = SegmentReader(path, sequential=True)
    assert [bytes(m.data) for _, m in sequential.messages()] == reference


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_chunk_payloads_equal_what_mcap_decompresses(tmp_path: Path, compression: str) -> None:
    config = WriterConfig(attach_mjcf=False, compression=compression, chunk_size=8 * 1024)
    written, _ = write_synthetic_run(tmp_path / "run", batches=6, config=config, events=False)
    path = written.segments[0].path
    payloads = [bytes(p) for p in iter_chunk_payloads(path)]
    with open(path, "rb") as f:
        messages = [bytes(m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert len(payloads) >= 6
    # parse the decompressed records (opcode u8, length u64, content; a Message is opcode 0x05 with
    # channel u16, sequence u32, log and publish time u64, then the data): the same messages, in order
    from_chunks = []
    for payload in payloads:
        pos = 0
        while pos < len(payload):
            opcode, length = struct.unpack_from("<BQ", payload, pos)
            if opcode == 0x05:
                from_chunks.append(payload[pos + 9 + 22 : pos + 9 + length])
            pos += 9 + length
        assert pos == len(payload)  # whole records, nothing left over
    assert from_chunks == messages
    assert sum(len(p) for p in payloads) == SegmentReader(path).read_report().uncompressed_bytes


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_read_columns_equals_mcaps_messages_decoded_one_by_one(tmp_path: Path, compression: str) -> None:
    config = WriterConfig(attach_mjcf=False, compression=compression, chunk_size=8 * 1024)
    written, _ = write_synthetic_run(tmp_path / "run", batches=5, envs=3, steps=4, config=config, events=False)
    columns = open_run(tmp_path / "run").read_columns(list(FIELD_NAMES))
    with open(written.segments[0].path, "rb") as f:
        batches = [decode(m.data)[1] for _, c, m in make_reader(f).iter_messages(log_time_order=False)
                   if "/tx/" in c.topic]
    assert len(columns["obs"]) == sum(b.num_rows for b in batches) == 2 * 5 * 3 * 4
    for name in ("obs", "action", "reward", "episode_id", "terminated"):
        expected = np.concatenate([_numpy(b.column(name)) for b in batches])
        np.testing.assert_array_equal(columns[name], expected)


def _numpy(column: pa.Array) -> np.ndarray:
    if isinstance(column, pa.FixedSizeListArray):
        return column.flatten().to_numpy().reshape(len(column), column.type.list_size)
    return column.to_numpy(zero_copy_only=False)
