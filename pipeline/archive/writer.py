"""``SegmentWriter``: the recorder's MCAP writer (segments, rotation, bounded loss on a crash).

One writer owns one run directory and writes ``<run_id>-<NNNN>.mcap`` segments one after the other
(the first index is one past the highest already in the directory, so a restarted recorder never
overwrites). A segment is opened at the first message after the writer starts or rotates, and gets:
the MCAP header, a ``loco.run`` metadata record, the attachments (``go1.xml``, and
``checkpoint_manifest.json`` when known), then chunks. Schemas and channels are registered per
segment the first time the segment sees a message on them, inside the chunk that holds that message,
so every chunk on disk is readable on its own terms by a sequential scan.

Crash bound (``SIGKILL``, OOM kill; not power loss: there is no ``fsync``): the file is unbuffered,
so every finished chunk reaches the OS the moment mcap's Writer closes it; only the open chunk lives
in the process. The open chunk is closed when it reaches ``chunk_size`` uncompressed bytes, and
mcap's ``Writer.flush()`` closes it early whenever :meth:`SegmentWriter.maybe_flush` finds that
``flush_interval_s`` has passed since the last flush. Every ``write_*`` calls :meth:`maybe_flush`,
and the recorder also calls it from its loop (every <= 50 ms), so a killed recorder loses at most the
messages received in the last ``min(flush_interval_s, time to fill a chunk)`` plus one loop period
(measured: ``tests/pipeline/test_archive_writer.py::test_sigkill_loses_at_most_the_flush_interval``).

Write errors (``OSError``, e.g. ``ENOSPC``): the writer closes the file without writing anything more,
calls the segment hook with ``complete=False``, and raises :class:`ArchiveWriteError`; every chunk
flushed before is intact (``loco recover`` turns the file into a finished one). Later calls raise
:class:`ArchiveWriteError` again.

The writer is thread-safe (one lock around every public method).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import IO, Any, Literal

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter

from pipeline.archive import layout
from pipeline.archive.errors import ArchiveError, ArchiveWriteError
from schemas import EVENT_SCHEMA, ID_PATTERN, SCHEMA_NAME, CheckpointManifest

__all__ = ["SegmentInfo", "SegmentWriter", "WriterConfig"]

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_U32 = 1 << 32
_MESSAGE_OVERHEAD = 9 + 22  # record header + message fields, for the size estimate


@dataclass(frozen=True)
class WriterConfig:
    """How segments are written."""

    compression: Literal["zstd", "lz4", "none"] = "zstd"
    """Chunk compression."""
    chunk_size: int = 2 * 1024 * 1024
    """A chunk is closed once it holds this many uncompressed bytes (1-4 MiB keeps reads efficient)."""
    rotate_bytes: int = 256 * 1024 * 1024
    """Start a new segment once the current one (on disk plus the open chunk) reaches this size."""
    rotate_s: float = 600.0
    """Start a new segment once the current one is this old (s) and holds at least one message."""
    flush_interval_s: float = 1.0
    """Close the open chunk and hand it to the OS at least this often (s): the crash-loss bound."""
    attach_mjcf: bool = True
    """Attach the Go1 MJCF (``go1.xml``) to every segment."""

    def __post_init__(self) -> None:
        if self.compression not in _COMPRESSION:
            raise ArchiveError(f"compression must be one of {sorted(_COMPRESSION)}, got {self.compression!r}")
        if self.chunk_size < 1:
            raise ArchiveError(f"chunk_size must be >= 1 byte, got {self.chunk_size}")
        if self.rotate_bytes < 1 or self.rotate_s <= 0 or self.flush_interval_s <= 0:
            raise ArchiveError("rotate_bytes, rotate_s and flush_interval_s must be > 0")


@dataclass(frozen=True)
class SegmentInfo:
    """A segment the writer has finished with (passed to the ``on_segment_closed`` hook).

    Attributes:
        path: the file (``<run_dir>/<run_id>-<NNNN>.mcap``).
        index: its number ``NNNN``.
        complete: finished cleanly (summary and footer written); ``False`` after a write error.
        messages: messages written (all channels).
        bytes: file size.
        start_ns / end_ns: smallest / largest ``log_time`` written (0 if none).
        batches: collector_id -> transition batches written.
        seq_range: collector_id -> ``(min seq, max seq)`` of its batches in this segment.
        events: events written. quarantined: quarantine messages written.
    """

    path: Path
    index: int
    complete: bool
    messages: int
    bytes: int
    start_ns: int
    end_ns: int
    batches: dict[str, int] = field(default_factory=dict)
    seq_range: dict[str, tuple[int, int]] = field(default_factory=dict)
    events: int = 0
    quarantined: int = 0


class _CountingStream:
    """The file object handed to mcap's Writer: counts bytes (``tell``) and forwards the rest."""

    def __init__(self, raw: IO[bytes]) -> None:
        self.raw = raw
        self.count = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data).cast("B")
        total = len(view)
        while view:  # an unbuffered file may write less than asked
            n = self.raw.write(view)
            if not isinstance(n, int) or n >= len(view):
                break
            view = view[n:]
        self.count += total
        return total

    def tell(self) -> int:
        return self.count

    def flush(self) -> None:
        self.raw.flush()

    def close(self) -> None:
        self.raw.close()


def _default_opener(path: Path) -> IO[bytes]:
    # Unbuffered: mcap's Writer already assembles whole records, and every finished chunk then reaches
    # the OS at once (a Python-side buffer would hold small chunks back until the next flush).
    return open(path, "xb", buffering=0)


def _next_index(run_dir: Path, run_id: str) -> int:
    indexes = [-1]
    for path in run_dir.glob(f"{run_id}-*.mcap"):
        parsed = layout.parse_segment_name(path.name)
        if parsed and parsed[0] == run_id:
            indexes.append(parsed[1])
    return max(indexes) + 1


class _Segment:
    """State of the open segment."""

    def __init__(self, path: Path, index: int, stream: _CountingStream, writer: McapWriter, opened: float) -> None:
        self.path = path
        self.index = index
        self.stream = stream
        self.writer = writer
        self.opened = opened
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.sequences: dict[int, int] = {}
        self.messages = 0
        self.pending = 0  # uncompressed bytes added since the stream last grew (open chunk, estimate)
        self.start_ns = 0
        self.end_ns = 0
        self.batches: dict[str, int] = {}
        self.seq_range: dict[str, tuple[int, int]] = {}
        self.events = 0
        self.quarantined = 0

    def info(self, complete: bool) -> SegmentInfo:
        return SegmentInfo(
            path=self.path, index=self.index, complete=complete, messages=self.messages,
            bytes=self.stream.count, start_ns=self.start_ns, end_ns=self.end_ns, batches=dict(self.batches),
            seq_range=dict(self.seq_range), events=self.events, quarantined=self.quarantined,
        )


class SegmentWriter:
    """Write a run's messages into rotating MCAP segments (see the module docstring).

    Args:
        run_dir: ``runs/<run_id>/`` (created if missing).
        run_id: the run id (:data:`schemas.ID_PATTERN`).
        config: :class:`WriterConfig`.
        run_config: the run's configuration (JSON object), stored in every segment's ``loco.run``
            metadata record.
        checkpoint: the policy checkpoint the collectors run, attached as ``checkpoint_manifest.json``
            (change it with :meth:`set_checkpoint`; applies from the next segment).
        on_segment_closed: called with a :class:`SegmentInfo` each time a segment is finished (rotation,
            :meth:`close`, or a write error with ``complete=False``), after its file is closed.
        mjcf_path: MJCF to attach; ``None`` means :func:`pipeline.sim.scene.go1_mjcf_path`.
        opener: opens a new segment file for writing (tests inject failing files). Default: exclusive
            create, so an existing file is never overwritten.
        clock: monotonic seconds, for flush and rotation timing (tests inject a fake clock).
    """

    def __init__(
        self,
        run_dir: Path | str,
        run_id: str,
        config: WriterConfig = WriterConfig(),
        *,
        run_config: Mapping[str, Any] | None = None,
        checkpoint: CheckpointManifest | None = None,
        on_segment_closed: Callable[[SegmentInfo], None] | None = None,
        mjcf_path: Path | None = None,
        opener: Callable[[Path], IO[bytes]] = _default_opener,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not isinstance(run_id, str) or not ID_PATTERN.fullmatch(run_id):
            raise ArchiveError(f"run_id {run_id!r} must match {ID_PATTERN.pattern}")
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.run_id = run_id
        self.config = config
        self._run_config_json = json.dumps(dict(run_config or {}), sort_keys=True, allow_nan=False)
        self._checkpoint = checkpoint
        self._hook = on_segment_closed
        self._opener = opener
        self._clock = clock
        self._mjcf: bytes | None = None
        if config.attach_mjcf:
            if mjcf_path is None:
                from pipeline.sim.scene import go1_mjcf_path  # lazy: pulls in mujoco

                mjcf_path = go1_mjcf_path()
            self._mjcf = Path(mjcf_path).read_bytes()
        self._lock = threading.RLock()
        self._segment: _Segment | None = None
        self._next = _next_index(self.run_dir, run_id)
        self._last_flush = clock()
        self._failed: ArchiveWriteError | None = None
        self._closed = False
        self.finished: list[SegmentInfo] = []
        """Every segment finished so far, in order."""

    # ------------------------------------------------------------------------------ public API

    @property
    def current_path(self) -> Path | None:
        """The segment being written, ``None`` between segments."""
        return self._segment.path if self._segment else None

    def set_checkpoint(self, checkpoint: CheckpointManifest | None) -> None:
        """Attach ``checkpoint`` to the segments opened from now on."""
        with self._lock:
            self._checkpoint = checkpoint

    def write_batch(
        self, collector_id: str, seq: int, payload: bytes, log_time_ns: int, publish_time_ns: int
    ) -> None:
        """Append one transition batch (Arrow IPC bytes, already validated by the caller).

        Args:
            collector_id: the publishing collector.
            seq: the batch's sequence number (stored as the MCAP ``sequence``, modulo 2**32; the
                authoritative value is the batch header's).
            payload: the encoded batch, stored unchanged.
            log_time_ns: receive time, ns since the Unix epoch.
            publish_time_ns: the batch's ``created_unix_ns``.
        """
        with self._lock:
            segment = self._open()
            topic = layout.tx_topic(self.run_id, collector_id)
            channel = segment.channels.get(topic)
            if channel is None:
                _check_id(collector_id)
                channel = self._channel(segment, topic, layout.TX_ENCODING, self._tx_schema(segment),
                                        {"collector_id": collector_id})
            self._add(segment, channel, log_time_ns, payload, publish_time_ns, seq % _U32)
            segment.batches[collector_id] = segment.batches.get(collector_id, 0) + 1
            lo, hi = segment.seq_range.get(collector_id, (seq, seq))
            segment.seq_range[collector_id] = (min(lo, seq), max(hi, seq))
            self._after_write()

    def write_event(self, collector_id: str, payload: bytes, log_time_ns: int) -> None:
        """Append one event (``schemas.encode_event`` bytes) of ``collector_id``."""
        with self._lock:
            segment = self._open()
            topic = layout.event_topic(self.run_id, collector_id)
            channel = segment.channels.get(topic)
            if channel is None:
                _check_id(collector_id)
                channel = self._channel(segment, topic, layout.EVENT_ENCODING, self._event_schema(segment),
                                        {"collector_id": collector_id})
            self._add(segment, channel, log_time_ns, payload, log_time_ns, self._next_sequence(segment, channel))
            segment.events += 1
            self._after_write()

    def write_quarantine(self, source_key: str, payload: bytes, reason: str, log_time_ns: int) -> None:
        """Set aside ``payload`` (raw bytes from ``source_key`` that failed validation for ``reason``)."""
        with self._lock:
            segment = self._open()
            topic = layout.quarantine_topic(self.run_id)
            channel = segment.channels.get(topic)
            if channel is None:
                meta = {"layout": "u32le n, n bytes of JSON {reason, size, source_key}, raw payload"}
                channel = self._channel(segment, topic, layout.QUARANTINE_ENCODING, 0, meta)
            data = layout.encode_quarantine(source_key, reason, payload)
            self._add(segment, channel, log_time_ns, data, log_time_ns, self._next_sequence(segment, channel))
            segment.quarantined += 1
            self._after_write()

    def maybe_flush(self) -> bool:
        """Flush the open chunk if ``flush_interval_s`` has passed since the last flush, and rotate if the
        segment is older than ``rotate_s``. Cheap when there is nothing to do; call it often (the
        recorder calls it from a timer, every ``write_*`` calls it). Returns True if it flushed."""
        with self._lock:
            self._check_usable()
            return self._maybe_flush_locked()

    @property
    def unflushed_bytes(self) -> int:
        """Bytes written since the file last grew (the open chunk, an estimate): 0 when every message
        so far is on the OS's side, where a SIGKILL of this process cannot lose it."""
        segment = self._segment
        return 0 if segment is None else segment.pending

    def flush(self) -> None:
        """Close the open chunk now and hand everything to the OS (no fsync)."""
        with self._lock:
            self._check_usable()
            if self._segment is not None:
                self._guard(self._segment, self._segment.writer.flush)
                self._segment.pending = 0
            self._last_flush = self._clock()

    def rotate(self) -> SegmentInfo | None:
        """Finish the current segment now (the next message opens a new one); its info, or None."""
        with self._lock:
            self._check_usable()
            return self._close_segment()

    def close(self) -> None:
        """Finish the open segment (summary, footer) and stop. Idempotent; after a write error it
        does nothing more (the file was already closed)."""
        with self._lock:
            if self._closed or self._failed is not None:
                self._closed = True
                return
            try:
                self._close_segment()
            finally:
                self._closed = True

    def __enter__(self) -> SegmentWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------- internals

    def _check_usable(self) -> None:
        if self._failed is not None:
            earlier = OSError(f"writer stopped after an earlier error: {self._failed}")
            raise ArchiveWriteError(self._failed.path, earlier)
        if self._closed:
            raise ArchiveError("SegmentWriter is closed")

    def _open(self) -> _Segment:
        self._check_usable()
        if self._segment is not None:
            return self._segment
        index = self._next
        path = self.run_dir / layout.segment_name(self.run_id, index)
        while path.exists():
            index += 1
            path = self.run_dir / layout.segment_name(self.run_id, index)
        self._next = index + 1
        try:
            raw = self._opener(path)
        except OSError as err:
            self._failed = ArchiveWriteError(path, err)
            raise self._failed from err
        stream = _CountingStream(raw)
        cfg = self.config
        writer = McapWriter(stream, chunk_size=cfg.chunk_size, compression=_COMPRESSION[cfg.compression])  # type: ignore[arg-type]
        segment = _Segment(path, index, stream, writer, self._clock())
        self._segment = segment

        def start() -> None:
            writer.start(profile="loco", library=_library())
            now = time.time_ns()
            writer.add_metadata(layout.RUN_METADATA, {
                "run_id": self.run_id,
                "segment_index": str(index),
                "created_unix_ns": str(now),
                "config": self._run_config_json,
                "writer": json.dumps(asdict(cfg), sort_keys=True),
            })
            if self._mjcf is not None:
                writer.add_attachment(now, now, layout.ATTACHMENT_MJCF, "application/xml", self._mjcf)
            if self._checkpoint is not None:
                data = self._checkpoint.to_json().encode()
                writer.add_attachment(now, now, layout.ATTACHMENT_CHECKPOINT, "application/json", data)
            stream.flush()

        self._guard(segment, start)
        return segment

    def _tx_schema(self, segment: _Segment) -> int:
        if SCHEMA_NAME not in segment.schemas:
            data = layout.transition_schema_data()
            segment.schemas[SCHEMA_NAME] = self._guard(
                segment, lambda: segment.writer.register_schema(SCHEMA_NAME, layout.TX_SCHEMA_ENCODING, data)
            )
        return segment.schemas[SCHEMA_NAME]

    def _event_schema(self, segment: _Segment) -> int:
        if EVENT_SCHEMA not in segment.schemas:
            data = layout.event_schema_data()
            segment.schemas[EVENT_SCHEMA] = self._guard(
                segment, lambda: segment.writer.register_schema(EVENT_SCHEMA, layout.EVENT_SCHEMA_ENCODING, data)
            )
        return segment.schemas[EVENT_SCHEMA]

    def _channel(self, segment: _Segment, topic: str, encoding: str, schema_id: int, meta: dict[str, str]) -> int:
        metadata = {"run_id": self.run_id, **meta}
        channel_id = self._guard(
            segment, lambda: segment.writer.register_channel(topic, encoding, schema_id, metadata)
        )
        segment.channels[topic] = channel_id
        return channel_id

    @staticmethod
    def _next_sequence(segment: _Segment, channel: int) -> int:
        value = segment.sequences.get(channel, 0)
        segment.sequences[channel] = (value + 1) % _U32
        return value

    def _add(
        self, segment: _Segment, channel: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        before = segment.stream.count
        self._guard(segment, lambda: segment.writer.add_message(channel, log_time, data, publish_time, sequence))
        segment.pending = 0 if segment.stream.count != before else segment.pending + len(data) + _MESSAGE_OVERHEAD
        if segment.messages == 0:
            segment.start_ns = segment.end_ns = log_time
        else:
            segment.start_ns = min(segment.start_ns, log_time)
            segment.end_ns = max(segment.end_ns, log_time)
        segment.messages += 1

    def _after_write(self) -> None:
        segment = self._segment
        assert segment is not None
        if segment.stream.count + segment.pending >= self.config.rotate_bytes:
            self._close_segment()
        else:
            self._maybe_flush_locked()

    def _maybe_flush_locked(self) -> bool:
        now = self._clock()
        segment = self._segment
        if segment is not None and segment.messages and now - segment.opened >= self.config.rotate_s:
            self._close_segment()
            self._last_flush = now
            return True
        if now - self._last_flush < self.config.flush_interval_s:
            return False
        if segment is not None:
            self._guard(segment, segment.writer.flush)
            segment.pending = 0
        self._last_flush = now
        return True

    def _close_segment(self) -> SegmentInfo | None:
        segment = self._segment
        if segment is None:
            return None

        def finish() -> None:
            segment.writer.finish()
            segment.stream.flush()
            segment.stream.close()

        self._guard(segment, finish)
        self._segment = None
        info = segment.info(complete=True)
        self.finished.append(info)
        if self._hook is not None:
            self._hook(info)
        return info

    def _guard(self, segment: _Segment, action: Callable[[], Any]) -> Any:
        """Run a write ``action``; on ``OSError`` close the file, call the hook, raise ArchiveWriteError."""
        try:
            return action()
        except OSError as err:
            self._failed = ArchiveWriteError(segment.path, err)
            self._segment = None
            with contextlib.suppress(OSError):  # the buffered tail may fail too; earlier chunks are on disk
                segment.stream.close()
            info = replace(segment.info(complete=False), bytes=_size(segment.path))
            self.finished.append(info)
            if self._hook is not None:
                with contextlib.suppress(Exception):  # the write error is what the caller must see
                    self._hook(info)
            raise self._failed from err


def _check_id(collector_id: str) -> None:
    if not isinstance(collector_id, str) or not ID_PATTERN.fullmatch(collector_id):
        raise ArchiveError(f"collector_id {collector_id!r} must match {ID_PATTERN.pattern}")


def _size(path: Path) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0


@functools.cache
def _library() -> str:
    """Library string of the MCAP header: loco's version and mcap's identifier."""
    try:
        from importlib.metadata import version

        loco = version("loco")
    except Exception:
        loco = "0"
    return f"loco/{loco} {LIBRARY_IDENTIFIER}"
