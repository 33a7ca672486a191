"""Fault-tolerant, single-pass reading of one MCAP segment.

:class:`SegmentReader` reads a segment in one of two ways:

* **indexed** (the footer, summary and chunk indexes are intact): schemas, channels, metadata and
  attachments come from the summary, and chunks are read in file order through the chunk indexes;
* **sequential** (no footer: the writer was killed, the disk filled up, the file was cut or copied
  while being written): a forward scan of the records, as mcap's ``NonSeekingReader`` does, that stops
  at the first record that is cut off or unreadable. A chunk whose framing is intact but whose content
  is corrupt (bad CRC, bad compression) is skipped and the scan goes on after it.

Every error inside the file is turned into one line in :class:`ReadReport` (lenient) or an
:class:`~pipeline.archive.errors.ArchiveError` (strict), never a traceback from mcap internals. A chunk
is all-or-nothing: its messages are yielded only once the whole chunk has been decompressed, checked
(CRC) and parsed.

Messages come out as :class:`RawMessage` whose ``data`` is a zero-copy ``memoryview`` into the
decompressed chunk.
"""

from __future__ import annotations

import io
import os
import struct
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, NamedTuple

import lz4.frame
import pyarrow as pa
import zstandard
from isal.isal_zlib import crc32  # zlib's CRC-32, ~6x faster (ISA-L): the read path's biggest fixed cost
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from pipeline.archive.errors import ArchiveError

__all__ = [
    "MAGIC",
    "ChunkStats",
    "RawMessage",
    "ReadReport",
    "SegmentReader",
    "default_prefetch",
    "is_finished",
    "iter_chunk_payloads",
    "uncompressed_size",
]

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")  # opcode, record length
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_FOOTER_BODY = struct.Struct("<QQI")
_FOOTER_LEN = _REC.size + _FOOTER_BODY.size  # 29 bytes
_TAIL_LEN = _FOOTER_LEN + len(MAGIC)
_MAX_RECORD = 1 << 32  # records larger than 4 GiB are taken for corruption


class RawMessage(NamedTuple):
    """One message record. ``data`` is a ``memoryview`` into the decompressed chunk (zero-copy)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


@dataclass
class ChunkStats:
    """Chunk counters of a segment (compressed = bytes of chunk data on disk)."""

    chunks: int = 0
    compressed_bytes: int = 0
    uncompressed_bytes: int = 0
    compression: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class ReadReport:
    """What reading one segment gave.

    Attributes:
        segment: the file.
        messages: message records read (all channels).
        complete: the segment has a valid footer and summary and every record in it was read.
        error: one line describing what was lost (cut or corrupt record), ``None`` if nothing was.
            A segment without a footer whose records all read cleanly has ``complete=False`` and
            ``error=None`` (unfinished, nothing detectably lost).
        indexed: read through the summary's chunk indexes (else by a sequential scan).
        chunks: chunks read successfully.
        bad_chunks: chunks skipped because their content was corrupt (framing intact).
        file_bytes: size of the file when reading started.
        valid_bytes: offset just past the last record that read cleanly.
        dropped_bytes: bytes of the file whose content could not be used (corrupt chunks and the cut
            tail; 0 for a complete file).
        compressed_bytes / uncompressed_bytes: chunk data bytes on disk / after decompression.
        index_damaged: the file ends with a footer, but the footer's summary offset does not lead to a
            readable summary (e.g. a flipped byte): the data read by a scan is all there, but readers
            that go through the index (the ``mcap`` library's) cannot read the file; ``loco recover``
            rewrites it. Such a file is not ``complete``.
    """

    segment: Path
    messages: int
    complete: bool
    error: str | None
    indexed: bool = False
    chunks: int = 0
    bad_chunks: int = 0
    file_bytes: int = 0
    valid_bytes: int = 0
    dropped_bytes: int = 0
    compressed_bytes: int = 0
    uncompressed_bytes: int = 0
    index_damaged: bool = False

    @property
    def lost(self) -> bool:
        """True when some data could not be read."""
        return self.error is not None

    def summary_line(self) -> str:
        """One line for a terminal."""
        state = "complete" if self.complete else ("damaged" if self.error else "unfinished (no footer)")
        if self.index_damaged and not self.error:
            state = f"damaged (recoverable): {INDEX_DAMAGED}"
        text = f"{self.segment.name}: {state}, {self.messages} messages in {self.chunks} chunks"
        if self.error:
            text += f"; {self.error}"
        return text


INDEX_DAMAGED = "the footer's summary offset leads to no readable summary (index unreadable; `loco recover`)"


class _Corrupt(Exception):
    """Internal: a record that cannot be used (message is one line)."""


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode-0x{opcode:02x}"


def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(body)))


_LOCAL = threading.local()  # per thread: a zstd context (not thread-safe) and the chunk scratch buffer

#: Arrow's codecs (C++, GIL released, output from Arrow's memory pool, which reuses its pages): on
#: 4-7 MiB chunks lz4 decompresses ~3x faster than ``lz4.frame.decompress`` (which also copies its
#: output once more into a ``bytes``) and zstd ~1.4x faster than ``zstandard`` (`loco bench pipeline`).
#: Both need the exact decompressed size up front, which the chunk header gives.
_ARROW_CODECS = {"lz4": pa.Codec("lz4"), "zstd": pa.Codec("zstd")}
_LZ4_MAGIC = 0x184D2204


def _lz4_content_size(data: memoryview) -> int | None:
    """The content size in an LZ4 frame header (``None`` if the frame does not store one)."""
    if len(data) < 15 or _U32.unpack_from(data, 0)[0] != _LZ4_MAGIC:
        raise _Corrupt("lz4: not an LZ4 frame")
    flags = data[4]
    if flags >> 6 != 1:
        raise _Corrupt(f"lz4: unknown frame version {flags >> 6}")
    return _U64.unpack_from(data, 6)[0] if flags & 0x08 else None


def _decompress(compression: str, data: memoryview, size: int) -> bytes | memoryview | pa.Buffer:
    """Chunk records ``data`` decompressed to exactly ``size`` bytes (the chunk header's), else
    :class:`_Corrupt`. lz4 frames that do not store their size (other writers) and zstd when Arrow
    refuses take the Python libraries, which find the size themselves. ``data`` lives in the scratch
    buffer of :func:`_read_chunk_body`, so uncompressed records are copied out of it."""
    try:
        if compression == "lz4":
            stored = _lz4_content_size(data)
            if stored is not None and stored != size:
                raise _Corrupt(f"chunk decompressed to {stored} bytes, header says {size}")
            out = _ARROW_CODECS["lz4"].decompress(data, size) if stored is not None else lz4.frame.decompress(data)
        elif compression == "zstd":
            try:
                out = _ARROW_CODECS["zstd"].decompress(data, size)
            except (OSError, pa.ArrowException):  # e.g. a size mismatch: let zstandard say which
                dctx = getattr(_LOCAL, "dctx", None)
                if dctx is None:
                    dctx = _LOCAL.dctx = zstandard.ZstdDecompressor()
                out = dctx.decompress(data, max_output_size=size)
        elif compression == "":
            out = data.tobytes()
        else:
            raise _Corrupt(f"unsupported chunk compression {compression!r}")
    except zstandard.ZstdError as exc:
        raise _Corrupt(f"zstd: {exc}") from None
    except (RuntimeError, OSError, pa.ArrowException) as exc:  # lz4.frame: RuntimeError; Arrow: OSError
        raise _Corrupt(f"{compression}: {exc}") from None
    if len(out) != size:
        raise _Corrupt(f"chunk decompressed to {len(out)} bytes, header says {size}")
    return out


def _parse_chunk_head(body: memoryview) -> tuple[str, memoryview, int, int]:
    """``(compression, compressed records view, uncompressed size, crc)`` of a chunk record body."""
    _, _, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    compression = bytes(body[pos : pos + n]).decode("utf-8")
    pos += n
    (length,) = _U64.unpack_from(body, pos)
    pos += 8
    if pos + length > len(body):
        raise _Corrupt("chunk records run past the chunk record")
    return compression, body[pos : pos + length], size, crc


_MAX_SCRATCH = 64 << 20  # bytes of chunk record a thread keeps a scratch buffer for


def _read_chunk_body(f: IO[bytes], length: int) -> memoryview:
    """The next ``length`` bytes of ``f`` (a chunk record body) in this thread's scratch buffer, reused
    from chunk to chunk: a fresh 4-8 MiB ``bytes`` per chunk costs more in page faults than the read
    itself. The view is valid until the next call in this thread, so a chunk must be decompressed
    (:func:`_decompress`, which copies uncompressed records out) before the next is read. Raises
    :class:`_Corrupt` if the file ends first."""
    scratch: bytearray | None = getattr(_LOCAL, "scratch", None)
    if scratch is None or len(scratch) < length:
        scratch = bytearray(max(length, 1 << 20))
        if length <= _MAX_SCRATCH:  # an outsized chunk gets a buffer of its own, not kept
            _LOCAL.scratch = scratch
    view = memoryview(scratch)[:length]
    got = f.readinto(view)  # type: ignore[attr-defined]
    if got != length:
        raise _Corrupt(f"chunk record cut off ({got} of {length} bytes)")
    return view


def _chunk_records(
    body: memoryview, validate_crc: bool, stats: ChunkStats
) -> list[Schema | Channel | RawMessage]:
    """Decompress and parse one chunk record body (read by :func:`_read_chunk_body`): all of it or
    :class:`_Corrupt`."""
    try:
        compression, packed, size, crc = _parse_chunk_head(body)
        if size > _MAX_RECORD:
            raise _Corrupt(f"chunk claims {size} uncompressed bytes")
        raw = memoryview(_decompress(compression, packed, size))
        if validate_crc and crc and crc32(raw) != crc:
            raise _Corrupt("chunk CRC mismatch")
        out: list[Schema | Channel | RawMessage] = []
        pos, end = 0, len(raw)
        while pos < end:
            if end - pos < _REC.size:
                raise _Corrupt("chunk ends inside a record header")
            opcode, length = _REC.unpack_from(raw, pos)
            pos += _REC.size
            if length > end - pos:
                raise _Corrupt(f"{_opname(opcode)} record in chunk runs past the chunk")
            if opcode == Opcode.MESSAGE:
                if length < _MSG.size:
                    raise _Corrupt("message record too short")
                channel_id, sequence, log_time, publish_time = _MSG.unpack_from(raw, pos)
                data = raw[pos + _MSG.size : pos + length]
                out.append(RawMessage(channel_id, sequence, log_time, publish_time, data))
            elif opcode == Opcode.SCHEMA:
                out.append(Schema.read(_stream(raw[pos : pos + length])))
            elif opcode == Opcode.CHANNEL:
                out.append(Channel.read(_stream(raw[pos : pos + length])))
            pos += length
    except _Corrupt:
        raise
    except Exception as exc:  # struct.error, UnicodeDecodeError, ... from garbage bytes
        raise _Corrupt(f"unreadable chunk ({type(exc).__name__}: {exc})") from None
    stats.chunks += 1
    stats.compressed_bytes += len(packed)
    stats.uncompressed_bytes += size
    stats.compression[compression or "none"] = stats.compression.get(compression or "none", 0) + 1
    return out


def _read_attachment(body: memoryview) -> Attachment:
    record = Attachment.read(_stream(body))
    (crc,) = _U32.unpack_from(body, len(body) - 4)
    if crc and crc32(body[:-4]) != crc:
        raise _Corrupt(f"attachment {record.name!r} CRC mismatch")
    return record


@dataclass
class _Summary:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    statistics: Statistics | None = None


Record = Header | Schema | Channel | Metadata | Attachment | RawMessage


class SegmentReader:
    """One pass over one MCAP segment (see the module docstring).

    Args:
        path: the ``.mcap`` file.
        strict: raise :class:`ArchiveError` at the first lost data (after yielding everything before
            it); otherwise stop (cut) or skip (corrupt chunk) and note it in :attr:`report`.
        sequential: never use the summary index (``loco recover`` scans the records themselves).
        read_attachments: load attachment records (otherwise they are skipped).
        validate_crcs: check chunk CRCs (cheap next to decompression).
        prefetch: chunks read and decompressed ahead by a worker thread on the indexed path (0: none;
            ``None``: :func:`default_prefetch`).

    Attributes:
        header: the MCAP header record (``None`` until read).
        schemas / channels: by id, filled in as they are read (from the summary when indexed).
        statistics: the summary's statistics record (indexed reads only).
        chunk_stats: chunk counters so far.
        report: the :class:`ReadReport`, set once :meth:`records` is exhausted.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        strict: bool = True,
        sequential: bool = False,
        read_attachments: bool = False,
        validate_crcs: bool = True,
        prefetch: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.prefetch = default_prefetch() if prefetch is None else prefetch
        self.strict = strict
        self.sequential = sequential
        self.read_attachments = read_attachments
        self.validate_crcs = validate_crcs
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.statistics: Statistics | None = None
        self.chunk_stats = ChunkStats()
        self.report: ReadReport | None = None
        self._messages = 0
        self._bad_chunks = 0
        self._dropped = 0
        self._orphans = 0
        self._errors: list[str] = []  # skipped corrupt chunks, in file order
        self._used = False

    # ------------------------------------------------------------------------------------ public

    def records(self) -> Iterator[Record]:
        """Yield header, schemas, channels, metadata, attachments and messages in file order.

        Schemas and channels are also collected in :attr:`schemas` / :attr:`channels` (use them to
        resolve ``RawMessage.channel_id``). Single use.
        """
        if self._used:
            raise RuntimeError("SegmentReader.records() can only be iterated once")
        self._used = True
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed in finally, generator
        except IsADirectoryError:
            raise ArchiveError(f"{self.path} is a directory, not an MCAP file") from None
        except PermissionError as exc:
            raise ArchiveError(f"cannot open {self.path}: {exc.strerror}") from None
        try:
            size = f.seek(0, io.SEEK_END)
            f.seek(0)
            yield from self._read(f, size)
        finally:
            f.close()

    def messages(self, channel_filter: Callable[[Channel], bool] | None = None) -> Iterator[tuple[Channel, RawMessage]]:
        """Yield ``(channel, message)`` for the messages whose channel passes ``channel_filter``."""
        keep: dict[int, bool] = {}
        for record in self.records():
            if type(record) is RawMessage:
                channel = self.channels[record.channel_id]
                ok = keep.get(record.channel_id)
                if ok is None:
                    ok = keep[record.channel_id] = channel_filter is None or channel_filter(channel)
                if ok:
                    yield channel, record

    def read_report(self) -> ReadReport:
        """Consume the whole segment (discarding records) and return the report."""
        for _ in self.records():
            pass
        assert self.report is not None
        return self.report

    # ---------------------------------------------------------------------------------- reading

    def _read(self, f: IO[bytes], size: int) -> Iterator[Record]:
        if size < len(MAGIC):
            what = "empty file (0 bytes)" if size == 0 else f"{size} bytes, shorter than the MCAP magic"
            self._finish(size, 0, complete=False, error=f"not an MCAP file: {what}", indexed=False)
            return
        if f.read(len(MAGIC)) != MAGIC:
            self._finish(size, 0, complete=False, error="not an MCAP file (bad magic)", indexed=False)
            return
        summary = None if self.sequential else self._read_summary(f, size)
        if summary is not None:
            yield from self._read_indexed(f, size, summary)
        else:
            yield from self._read_sequential(f, size)

    def _finish(self, size: int, valid: int, *, complete: bool, error: str | None, indexed: bool,
                index_damaged: bool = False) -> None:
        """Set :attr:`report`; in strict mode raise if anything was lost."""
        problems = [*self._errors, *([error] if error else [])]
        if self._orphans:
            problems.append(f"{self._orphans} messages on unknown channels dropped")
        error = "; ".join(problems[:3]) + (f" (+{len(problems) - 3} more)" if len(problems) > 3 else "") or None
        stats = self.chunk_stats
        self.report = ReadReport(
            segment=self.path,
            messages=self._messages,
            complete=complete and error is None and not index_damaged,
            error=error,
            index_damaged=index_damaged,
            indexed=indexed,
            chunks=stats.chunks,
            bad_chunks=self._bad_chunks,
            file_bytes=size,
            valid_bytes=valid,
            dropped_bytes=self._dropped + max(size - valid, 0),
            compressed_bytes=stats.compressed_bytes,
            uncompressed_bytes=stats.uncompressed_bytes,
        )
        if error is not None and self.strict:
            raise ArchiveError(
                f"{self.path.name}: {error}; read {stats.chunks} chunks, {self._messages} messages before it "
                f"(run `loco recover {self.path}`: every reader then uses the recovered copy in its place)"
            )

    def _bad_chunk(self, size: int, offset: int, length: int, why: str, indexed: bool) -> None:
        """Note a skipped chunk (``length`` = record body bytes); strict mode raises here."""
        self._bad_chunks += 1
        self._dropped += _REC.size + length
        self._errors.append(f"corrupt chunk at byte {offset}: {why}")
        if self.strict:
            self._finish(size, size, complete=False, error=None, indexed=indexed)

    def _read_summary(self, f: IO[bytes], size: int) -> _Summary | None:
        """The summary when the footer and summary are intact, else ``None`` (then scan)."""
        if size < len(MAGIC) * 2 + _FOOTER_LEN:
            return None
        f.seek(size - _TAIL_LEN)
        tail = f.read(_TAIL_LEN)
        if tail[-len(MAGIC) :] != MAGIC:
            return None
        opcode, length = _REC.unpack_from(tail, 0)
        if opcode != Opcode.FOOTER or length != _FOOTER_BODY.size:
            return None
        start, _, crc = _FOOTER_BODY.unpack_from(tail, _REC.size)
        footer_at = size - _TAIL_LEN
        if start == 0 or not len(MAGIC) <= start <= footer_at:
            return None
        f.seek(start)
        data = f.read(footer_at - start)
        if crc and crc32(tail[: _FOOTER_LEN - 4], crc32(data)) != crc:
            return None
        summary = _Summary()
        view, pos = memoryview(data), 0
        try:
            while pos < len(view):
                opcode, length = _REC.unpack_from(view, pos)
                pos += _REC.size
                body = view[pos : pos + length]
                if len(body) != length:
                    return None
                if opcode == Opcode.SCHEMA:
                    schema = Schema.read(_stream(body))
                    summary.schemas[schema.id] = schema
                elif opcode == Opcode.CHANNEL:
                    channel = Channel.read(_stream(body))
                    summary.channels[channel.id] = channel
                elif opcode == Opcode.CHUNK_INDEX:
                    summary.chunk_indexes.append(ChunkIndex.read(_stream(body)))
                elif opcode == Opcode.ATTACHMENT_INDEX:
                    summary.attachment_indexes.append(AttachmentIndex.read(_stream(body)))
                elif opcode == Opcode.METADATA_INDEX:
                    summary.metadata_indexes.append(MetadataIndex.read(_stream(body)))
                elif opcode == Opcode.STATISTICS:
                    summary.statistics = Statistics.read(_stream(body))
                pos += length
        except Exception:  # an unreadable summary: fall back to the sequential scan
            return None
        if any(c.schema_id and c.schema_id not in summary.schemas for c in summary.channels.values()):
            return None
        if summary.statistics and summary.statistics.chunk_count != len(summary.chunk_indexes):
            return None
        if summary.statistics and summary.statistics.message_count and not summary.chunk_indexes:
            return None  # messages outside chunks: only a scan finds them
        return summary

    def _read_record_at(
        self, f: IO[bytes], offset: int, size: int, want: int, *, scratch: bool = False
    ) -> memoryview:
        """The body of the ``want`` record at ``offset`` (``scratch``: a chunk, in
        :func:`_read_chunk_body`'s buffer)."""
        f.seek(offset)
        head = f.read(_REC.size)
        if len(head) < _REC.size:
            raise _Corrupt(f"index points past the end of the file (byte {offset})")
        opcode, length = _REC.unpack(head)
        if opcode != want or length > size - offset - _REC.size:
            raise _Corrupt(f"index points at a bad {_opname(want)} record (byte {offset})")
        return _read_chunk_body(f, length) if scratch else memoryview(f.read(length))

    def _read_indexed(self, f: IO[bytes], size: int, summary: _Summary) -> Iterator[Record]:
        self.statistics = summary.statistics
        error: str | None = None
        try:
            f.seek(len(MAGIC))
            head = f.read(_REC.size)
            opcode, length = _REC.unpack(head)
            if opcode == Opcode.HEADER:
                self.header = Header.read(_stream(f.read(length)))
                yield self.header
            for schema in summary.schemas.values():
                self.schemas[schema.id] = schema
                yield schema
            for channel in summary.channels.values():
                self.channels[channel.id] = channel
                yield channel
            for index in summary.metadata_indexes:
                yield Metadata.read(_stream(self._read_record_at(f, index.offset, size, Opcode.METADATA)))
            if self.read_attachments:
                for index in summary.attachment_indexes:
                    yield _read_attachment(self._read_record_at(f, index.offset, size, Opcode.ATTACHMENT))
        except _Corrupt as exc:
            error = str(exc)
        except Exception as exc:
            error = f"unreadable summary record ({type(exc).__name__}: {exc})"
        if error is not None:
            self._finish(size, size, complete=False, error=error, indexed=True)
            return
        indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

        def load(index: ChunkIndex) -> list[Schema | Channel | RawMessage]:
            body = self._read_record_at(f, index.chunk_start_offset, size, Opcode.CHUNK, scratch=True)
            return _chunk_records(body, self.validate_crcs, self.chunk_stats)

        # Read-ahead: one worker thread reads and decompresses the next chunks (zstd, file reads and
        # crc32 release the GIL) while the caller decodes the current one. It is the only user of ``f``
        # from here on, and it processes chunks in order, so the counters stay consistent.
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-readahead") if self.prefetch else None
        ahead: list[Future[list[Schema | Channel | RawMessage]]] = []
        try:
            for i, index in enumerate(indexes):
                try:
                    if pool is None:
                        records = load(index)
                    else:
                        while len(ahead) < self.prefetch and i + len(ahead) < len(indexes):
                            ahead.append(pool.submit(load, indexes[i + len(ahead)]))
                        records = ahead.pop(0).result()
                except _Corrupt as exc:
                    length = index.chunk_length - _REC.size
                    self._bad_chunk(size, index.chunk_start_offset, length, str(exc), indexed=True)
                    continue
                yield from self._emit(records)
        finally:
            if pool is not None:
                for future in ahead:
                    future.cancel()
                pool.shutdown(wait=True)
        self._finish(size, size, complete=True, error=error, indexed=True)

    def _emit(self, records: list[Schema | Channel | RawMessage]) -> Iterator[Record]:
        for record in records:
            if type(record) is RawMessage:
                if record.channel_id not in self.channels:
                    self._orphans += 1
                    continue
                self._messages += 1
            elif isinstance(record, Schema):
                if self.schemas.get(record.id) == record:
                    continue
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                if self.channels.get(record.id) == record:
                    continue
                self.channels[record.id] = record
            yield record

    def _read_sequential(self, f: IO[bytes], size: int) -> Iterator[Record]:
        pos = len(MAGIC)
        f.seek(pos)
        error: str | None = None
        complete = False
        index_damaged = False
        while True:
            if pos == size:
                break  # ends on a record boundary: unfinished, nothing detectably lost
            if size - pos < _REC.size:
                error = f"file cut inside a record header at byte {pos}"
                break
            opcode, length = _REC.unpack(f.read(_REC.size))
            if length > size - pos - _REC.size or length > _MAX_RECORD:
                left = size - pos - _REC.size
                error = f"{_opname(opcode)} record at byte {pos} is cut off (needs {length} bytes, {left} left)"
                break
            try:
                if opcode == Opcode.CHUNK:
                    body = _read_chunk_body(f, length)
                    try:
                        records = _chunk_records(body, self.validate_crcs, self.chunk_stats)
                    except _Corrupt as exc:
                        self._bad_chunk(size, pos, length, str(exc), indexed=False)
                        records = []
                    yield from self._emit(records)
                elif opcode == Opcode.ATTACHMENT and not self.read_attachments:
                    f.seek(length, io.SEEK_CUR)
                elif opcode in _TOP_LEVEL:
                    record = _TOP_LEVEL[opcode](memoryview(f.read(length)))
                    if isinstance(record, Header):
                        self.header = record
                    if isinstance(record, Schema | Channel | RawMessage):
                        yield from self._emit([record])
                    else:
                        yield record
                elif opcode == Opcode.DATA_END:
                    # The data section is over; what follows is the summary (not data).
                    complete = self._footer_ok(f, size)
                    index_damaged = complete and not self._summary_ok(f, size)
                    pos = size
                    break
                elif opcode == Opcode.FOOTER:
                    pos = size
                    break
                else:  # index records and unknown opcodes: skip
                    f.seek(length, io.SEEK_CUR)
            except _Corrupt as exc:
                error = f"bad {_opname(opcode)} record at byte {pos}: {exc}"
                break
            except Exception as exc:
                error = f"bad {_opname(opcode)} record at byte {pos} ({type(exc).__name__}: {exc})"
                break
            pos += _REC.size + length
            f.seek(pos)
        self._finish(size, pos, complete=complete, error=error, indexed=False, index_damaged=index_damaged)

    def _summary_ok(self, f: IO[bytes], size: int) -> bool:
        """The footer says there is no summary, or the summary it points at reads (CRC, records)."""
        f.seek(size - _TAIL_LEN)
        tail = f.read(_TAIL_LEN)
        start = _FOOTER_BODY.unpack_from(tail, _REC.size)[0]
        return start == 0 or self._read_summary(f, size) is not None

    def _footer_ok(self, f: IO[bytes], size: int) -> bool:
        if size < len(MAGIC) * 2 + _FOOTER_LEN:
            return False
        f.seek(size - _TAIL_LEN)
        tail = f.read(_TAIL_LEN)
        opcode, length = _REC.unpack_from(tail, 0)
        return tail[-len(MAGIC) :] == MAGIC and opcode == Opcode.FOOTER and length == _FOOTER_BODY.size


def _top_message(body: memoryview) -> RawMessage:
    channel_id, sequence, log_time, publish_time = _MSG.unpack_from(body, 0)
    return RawMessage(channel_id, sequence, log_time, publish_time, body[_MSG.size :])


_TOP_LEVEL: dict[int, Callable[[memoryview], Record]] = {
    Opcode.HEADER: lambda body: Header.read(_stream(body)),
    Opcode.SCHEMA: lambda body: Schema.read(_stream(body)),
    Opcode.CHANNEL: lambda body: Channel.read(_stream(body)),
    Opcode.METADATA: lambda body: Metadata.read(_stream(body)),
    Opcode.ATTACHMENT: _read_attachment,
    Opcode.MESSAGE: _top_message,
}


def default_prefetch() -> int:
    """Chunks a :class:`SegmentReader` reads ahead by default: 2 when this process may use more than two
    CPUs, else 0. On two CPUs the worker thread competes with the consumer (and the GIL) for the same
    cores: on a shared 2-vCPU machine ``Run.read_columns`` measured no faster with it at moderate load
    and about 30% slower under heavy load (medians of interleaved runs)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cpus = os.cpu_count() or 1
    return 2 if cpus > 2 else 0


def is_finished(path: Path | str) -> bool:
    """True if ``path`` ends with a valid MCAP footer and magic (the writer called ``finish``): the cheap
    test a follower uses before reading a segment (reads 37 bytes)."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, io.SEEK_END)
            if size < len(MAGIC) * 2 + _FOOTER_LEN:
                return False
            f.seek(0)
            if f.read(len(MAGIC)) != MAGIC:
                return False
            f.seek(size - _TAIL_LEN)
            tail = f.read(_TAIL_LEN)
    except OSError:
        return False
    opcode, length = _REC.unpack_from(tail, 0)
    return tail[-len(MAGIC) :] == MAGIC and opcode == Opcode.FOOTER and length == _FOOTER_BODY.size


def uncompressed_size(path: Path | str) -> int | None:
    """Uncompressed bytes of all chunks of a finished segment, from its summary (chunk indexes); ``None``
    when the file has no usable summary (unfinished, damaged) or cannot be read. Reads only the tail."""
    reader = SegmentReader(path, strict=False)
    try:
        with open(path, "rb") as f:
            size = f.seek(0, io.SEEK_END)
            summary = reader._read_summary(f, size)
    except OSError:
        return None
    if summary is None:
        return None
    return sum(index.uncompressed_size for index in summary.chunk_indexes)


def iter_chunk_payloads(path: Path | str) -> Iterator[bytes | memoryview | pa.Buffer]:
    """Decompressed chunk contents of a segment, in file order, without parsing them (the "floor"
    read of :func:`pipeline.archive.bench.read_rates`). Stops quietly at a cut record."""
    with open(path, "rb") as f:
        size = f.seek(0, io.SEEK_END)
        pos = f.seek(len(MAGIC))
        while size - pos >= _REC.size:
            opcode, length = _REC.unpack(f.read(_REC.size))
            if length > size - pos - _REC.size or opcode in (Opcode.DATA_END, Opcode.FOOTER):
                return
            if opcode == Opcode.CHUNK:
                compression, data, usize, _ = _parse_chunk_head(_read_chunk_body(f, length))
                yield _decompress(compression, data, usize)
            else:
                f.seek(length, io.SEEK_CUR)
            pos += _REC.size + length
