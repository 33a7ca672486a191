"""Python reader API of the archive: what learners call.

Typical use::

    run = open_run("runs/run-1")                       # a run directory or one .mcap file
    cols = run.read_columns(["obs", "action", "next_obs", "episode_id", "collector_id"])
    split = assign_split(cols["collector_id"], cols["episode_id"], val_frac=0.1, test_frac=0.1, seed=0)
    train = to_torch({k: v[split == TRAIN] for k, v in cols.items() if k != "collector_id"})

Segments are read through :class:`pipeline.archive.mcapio.SegmentReader`: indexed when the footer is
there, a sequential scan otherwise (unfinished or truncated segments). ``strict=True`` (the default)
raises a one-line :class:`ArchiveError` at the first lost data (a cut or corrupt record);
``strict=False`` yields everything readable and records what was lost in :attr:`Run.reports`.
Segments without a footer whose records all read cleanly (a recorder that is still running, or was
killed right after a flush) read fine in both modes.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.archive import layout
from pipeline.archive.errors import ArchiveError
from pipeline.archive.mcapio import RawMessage, ReadReport, SegmentReader, is_finished, uncompressed_size
from schemas import (
    FIELD_NAMES,
    FIELDS,
    BatchHeader,
    Event,
    RunManifest,
    SchemaError,
    arrow_schema,
    decode,
    decode_event,
    header_of,
)
from schemas.transition import check_column_values, decode_layout

if TYPE_CHECKING:
    import torch
    from mcap.records import Channel

__all__ = [
    "PSEUDO_COLUMNS",
    "TEST",
    "TRAIN",
    "VAL",
    "BatchRecord",
    "EpisodeSplit",
    "ReadReport",
    "Run",
    "assign_split",
    "episode_split",
    "finished_segments",
    "open_run",
    "recovered_copy",
    "recovered_or",
    "split_of",
    "to_torch",
]

#: Per-row columns that :meth:`Run.read_columns` adds to the batch fields: the batch's collector id
#: (``np.str_``), sequence number (int64) and receive time (int64 ns).
PSEUDO_COLUMNS: tuple[str, ...] = ("collector_id", "seq", "log_time_ns")
TRAIN, VAL, TEST = 0, 1, 2
_SPLIT_NAMES = ("train", "val", "test")


_WARNED: set[str] = set()
"""Unreadable manifests already warned about in this process."""


def open_run(path: Path | str, *, strict: bool = True, warn: bool = True) -> Run:
    """Open a run directory (``runs/<run_id>/``) or a single ``.mcap`` segment.

    A directory's segments are its files named ``<run_id>-<NNNN>.mcap``, in index order (the run id
    comes from ``manifest.json`` when present, else from the file names). Raises
    :class:`ArchiveError` for a path that is missing, holds no segment, or mixes run ids, and, when
    ``strict``, for segments the manifest lists that are missing.

    The manifest is derived data (``loco reindex`` rebuilds it from the segments): an unreadable
    ``manifest.json`` (cut short by a SIGKILL, damaged) does not make the run unreadable. The run is
    then read from its segments alone, :attr:`Run.manifest` is ``None``, :attr:`Run.manifest_problem`
    says why, and (``warn``) one warning line goes to stderr (once per process).
    """
    path = Path(path)
    if not path.exists():
        raise ArchiveError(f"{path} does not exist")
    manifest = None
    problem: str | None = None
    if path.is_dir():
        manifest_path = path / "manifest.json"
        if manifest_path.is_file():
            try:
                manifest = RunManifest.from_json(manifest_path.read_text())
            except (SchemaError, OSError, UnicodeDecodeError) as exc:
                problem = f"{manifest_path} is unreadable ({' '.join(str(exc).split())[:160]})"
                if warn and problem not in _WARNED:  # once per process and damage, however often it is opened
                    _WARNED.add(problem)
                    print(f"warning: {problem}; reading the segments instead (rebuild it with "
                          f"`loco reindex {path}`)", file=sys.stderr, flush=True)
        found: dict[str, list[tuple[int, Path]]] = {}
        for file in path.glob("*.mcap"):
            parsed = layout.parse_segment_name(file.name)
            if parsed is not None:
                found.setdefault(parsed[0], []).append((parsed[1], file))
        if manifest is not None:
            run_id = manifest.run_id
            missing = [s for s in manifest.segments if not (path / s).is_file()]
            if missing and strict:
                raise ArchiveError(f"{path}: manifest lists {len(missing)} missing segment(s), first {missing[0]}")
        elif len(found) == 1:
            run_id = next(iter(found))
        elif not found:
            raise ArchiveError(f"{path} holds no MCAP segment (<run_id>-<NNNN>.mcap)")
        else:
            raise ArchiveError(f"{path} holds segments of several runs: {', '.join(sorted(found))}")
        segments = tuple(recovered_or(file) for _, file in sorted(found.get(run_id, [])))
        if not segments:
            raise ArchiveError(f"{path} holds no MCAP segment of run {run_id!r}")
        run = Run(path, run_id, segments, manifest, strict)
        run.manifest_problem = problem
        return run
    if path.suffix != ".mcap":
        raise ArchiveError(f"{path} is neither a run directory nor an .mcap file")
    parsed = layout.parse_segment_name(path.name)
    run_id = parsed[0] if parsed else None
    manifest_path = path.parent / "manifest.json"
    if manifest_path.is_file():
        try:
            candidate = RunManifest.from_json(manifest_path.read_text())
            if run_id in (None, candidate.run_id):
                manifest, run_id = candidate, candidate.run_id
        except (SchemaError, OSError, UnicodeDecodeError):
            pass
    return Run(path, run_id, (path,), manifest, strict)


def recovered_copy(segment: Path) -> Path:
    """Where ``loco recover`` writes a segment's repaired copy: ``<stem>.recovered.mcap`` beside it."""
    return segment.with_name(f"{segment.stem}.recovered.mcap")


def recovered_or(segment: Path) -> Path:
    """The finished recovered copy of ``segment`` if ``loco recover`` wrote one, else ``segment``: every
    reader of a run (``info``, ``learn``, ``export``, ``view``) uses the repaired data in place of the damaged."""
    copy = recovered_copy(segment)
    return copy if copy.is_file() and is_finished(copy) else segment


def finished_segments(run_dir: Path | str) -> list[Path]:
    """The run's segments that are finished (valid footer), in index order: what a follower
    (``--follow``) may read completely; the segment being written is left out. Cheap (37 bytes read per
    file), so it can be polled."""
    found = []
    for file in Path(run_dir).glob("*.mcap"):
        parsed = layout.parse_segment_name(file.name)
        if parsed is not None:
            file = recovered_or(file)
            if is_finished(file):
                found.append((parsed, file))
    return [file for _, file in sorted(found)]


class BatchRecord(NamedTuple):
    """A decoded batch with where and when it was recorded."""

    segment: Path
    header: BatchHeader
    batch: pa.RecordBatch
    log_time_ns: int
    publish_time_ns: int


class Run:
    """A run's segments, read lazily. Create with :func:`open_run`.

    Attributes:
        path: the run directory or file given to :func:`open_run`.
        run_id: the run id (``None`` for a lone file whose name and topics do not say).
        segments: segment files in order.
        manifest: the parsed ``manifest.json``, if there is one.
        strict: see the module docstring.
        reports: segment -> :class:`ReadReport` of the last full pass over it.
    """

    def __init__(
        self, path: Path, run_id: str | None, segments: Sequence[Path], manifest: RunManifest | None, strict: bool
    ) -> None:
        self.path = path
        self.run_id = run_id
        self.segments: tuple[Path, ...] = tuple(segments)
        self.manifest = manifest
        self.strict = strict
        self.reports: dict[Path, ReadReport] = {}
        self.manifest_problem: str | None = None
        """Why ``manifest.json`` could not be read (then :attr:`manifest` is None), or None."""
        self._collectors: tuple[str, ...] | None = None

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, run_id={self.run_id!r}, segments={len(self.segments)})"

    @property
    def collectors(self) -> tuple[str, ...]:
        """Sorted ids of the collectors with a tx or ev channel in some segment (plus those the manifest
        names). Cheap for finished segments (their summary lists the channels); an unfinished one is
        scanned."""
        if self._collectors is None:
            found = set(self.manifest.collectors) if self.manifest else set()
            for segment in self.segments:
                reader = SegmentReader(segment, strict=False)
                for record in reader.records():
                    if type(record) is RawMessage and reader.report is None and reader.statistics is not None:
                        break  # indexed: every channel came from the summary before the first message
                for channel in reader.channels.values():
                    info = layout.parse_topic(channel.topic)
                    if info is not None and info.collector_id is not None:
                        found.add(info.collector_id)
            self._collectors = tuple(sorted(found))
        return self._collectors

    # ------------------------------------------------------------------------------ raw access

    def iter_raw(
        self, kinds: Iterable[str] = ("tx", "ev", "quarantine"), collectors: Iterable[str] | None = None,
        *, strict: bool | None = None,
    ) -> Iterator[tuple[Path, layout.TopicInfo, RawMessage]]:
        """``(segment, topic info, raw message)`` for the loco channels of the given ``kinds``, in file
        order, segment after segment (``collectors`` filters tx/ev channels)."""
        wanted_kinds = frozenset(kinds)
        wanted = None if collectors is None else frozenset(collectors)
        strict = self.strict if strict is None else strict
        for segment in self.segments:
            for info, message in self._segment_raw(segment, wanted_kinds, wanted, strict):
                yield segment, info, message

    def _segment_raw(
        self, segment: Path, kinds: frozenset[str], collectors: frozenset[str] | None, strict: bool
    ) -> Iterator[tuple[layout.TopicInfo, RawMessage]]:
        """:meth:`iter_raw` for one segment (``collectors=None``: all); records its report."""
        reader = SegmentReader(segment, strict=strict)
        cache: dict[int, layout.TopicInfo | None] = {}

        def keep(channel: Channel) -> bool:
            info = layout.parse_topic(channel.topic)
            if info is not None and (info.kind not in kinds or (
                collectors is not None and info.kind != "quarantine" and info.collector_id not in collectors
            )):
                info = None
            cache[channel.id] = info
            return info is not None

        try:
            for channel, message in reader.messages(keep):
                info = cache[channel.id]
                assert info is not None
                yield info, message
        finally:
            if reader.report is not None:  # also when strict mode raised at lost data
                self.reports[segment] = reader.report

    def check(self) -> list[ReadReport]:
        """Read every segment (without decoding payloads) and return the reports (never raises for
        damaged segments; read errors are in the reports)."""
        out = []
        for segment in self.segments:
            report = SegmentReader(segment, strict=False).read_report()
            self.reports[segment] = report
            out.append(report)
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records (name -> key/value) of the first segment; the ``loco.run`` record has
        ``run_id``, ``segment_index``, ``created_unix_ns``, ``config`` (JSON) and ``writer`` (JSON)."""
        return {m.name: dict(m.metadata) for m in self._segment_records(self.segments[0], "metadata")}

    def recorder_metadata(self) -> tuple[int | None, dict[str, Any] | None]:
        """``(created_unix_ns, recorder config)`` from the first segment a recorder wrote (spools and
        ``loco ingest`` write segments with other configs), or ``(None, None)``: what a lost manifest's
        header is rebuilt from. ``created_unix_ns`` is the run's (stored beside the config since issue
        23, :data:`~pipeline.archive.layout.RUN_CREATED_KEY`), for older segments the segment's own
        creation (a few seconds after the run's)."""
        import json

        for segment in self.segments:
            try:
                records = self._segment_records(segment, "metadata")
            except Exception:
                continue
            for record in records:
                meta = dict(record.metadata)
                if record.name != layout.RUN_METADATA:
                    continue
                try:
                    config = json.loads(meta.get("config", "{}"))
                    created = int(meta.get("created_unix_ns", "0"))
                except ValueError:
                    continue
                if isinstance(config, dict) and "run_id" in config and "spool" not in config and "ingest" not in config:
                    run_created = config.pop(layout.RUN_CREATED_KEY, None)
                    return (run_created if isinstance(run_created, int) else created), config
        return None, None

    def attachments(self, segment: Path | None = None) -> dict[str, bytes]:
        """Attachments (name -> bytes) of ``segment`` (default: the first)."""
        records = self._segment_records(segment or self.segments[0], "attachment")
        return {a.name: a.data for a in records}

    def _segment_records(self, segment: Path, kind: str) -> list[Any]:
        from mcap.records import Attachment, Metadata

        reader = SegmentReader(segment, strict=False, read_attachments=kind == "attachment")
        want: type = Attachment if kind == "attachment" else Metadata
        out: list[Any] = []
        for record in reader.records():
            if isinstance(record, want):
                out.append(record)
            elif type(record) is RawMessage:
                break  # metadata and attachments come first in loco segments
        return out

    # -------------------------------------------------------------------------------- decoding

    def iter_batches(self, collectors: Iterable[str] | None = None) -> Iterator[tuple[BatchHeader, pa.RecordBatch]]:
        """Decoded transition batches ``(header, batch)`` through :func:`schemas.decode` (validated,
        upgraded to the current version), in file order. A stored payload that fails to decode raises
        :class:`ArchiveError` when strict and is skipped otherwise."""
        for record in self.iter_batch_records(collectors):
            yield record.header, record.batch

    def iter_events(self, collectors: Iterable[str] | None = None) -> Iterator[Event]:
        """Decoded events (:func:`schemas.decode_event`), in file order (bad ones as for batches)."""
        for segment, _, message in self.iter_raw(("ev",), collectors):
            try:
                yield decode_event(message.data)
            except SchemaError as exc:
                if self.strict:
                    raise ArchiveError(f"{segment.name}: stored event does not decode: {exc}") from None

    def iter_quarantine(self) -> Iterator[layout.QuarantinedMessage]:
        """Quarantined payloads with their source key and reason."""
        for segment, _, message in self.iter_raw(("quarantine",)):
            try:
                yield layout.decode_quarantine(message.data, message.log_time)
            except ValueError as exc:
                if self.strict:
                    raise ArchiveError(f"{segment.name}: bad quarantine envelope: {exc}") from None

    def read_columns(
        self, fields: Sequence[str], collectors: Iterable[str] | None = None, *, validate: bool = True
    ) -> dict[str, np.ndarray]:
        """Concatenate columns over every batch of the run (of ``collectors``, default all).

        Args:
            fields: names from :data:`schemas.FIELD_NAMES` and :data:`PSEUDO_COLUMNS`.
            collectors: restrict to these collector ids.
            validate: every batch gets all the checks of :func:`schemas.decode`. ``False`` trusts what
                the recorder validated on the way in (and the chunk CRCs checked on the way out): header
                and column layout are still checked, values (finite floats, ids >= 0, no nulls) are not.
                Payloads of an older version always get ``decode``.

        Returns:
            name -> array with ``N`` = total rows: scalar fields ``(N,)``, vector fields ``(N, width)``,
            in file order. Arrays are freshly allocated, owned and writable, so :func:`to_torch` shares
            their memory.

        Raises:
            ArchiveError: unknown field, widths that differ between batches (e.g. two ``obs_dim``), or
                (strict) lost data or a stored batch that does not decode.

        How: batches are decoded one by one without their per-value checks
        (:func:`schemas.transition.decode_layout`). Every few MCAP chunks (:data:`_GROUP_BYTES`) their
        batches are concatenated column by column, copied into the result and checked in one go per
        column (:func:`schemas.transition.check_column_values`; every column when ``validate``), so the
        chunks' memory is released and reused soon. A group whose values do not pass is decoded again
        batch by batch with :func:`schemas.decode`, which gives exactly the errors (strict) or the
        dropped batches (lenient) of a one-by-one decode, in file order.
        """
        fields = list(fields)
        unknown = [f for f in fields if f not in FIELD_NAMES and f not in PSEUDO_COLUMNS]
        if unknown:
            raise ArchiveError(f"unknown column {unknown[0]!r}; columns are {', '.join(FIELD_NAMES + PSEUDO_COLUMNS)}")
        wanted = None if collectors is None else frozenset(collectors)
        sink = _ColumnSink(fields, _capacity_hint(self.segments))
        for segment in self.segments:
            chunk = _Batches(segment)
            try:
                for _, message in self._segment_raw(segment, _TX_KINDS, wanted, self.strict):
                    if chunk.full_before(message):
                        self._commit(chunk, sink, validate)
                        chunk = _Batches(segment)
                    self._add_batch(chunk, message, validate)
            except ArchiveError:
                if self.strict and validate:
                    self._redecode(chunk, validate)  # a bad batch before this error is reported first
                raise
            self._commit(chunk, sink, validate)
            sink.end_segment()
        return sink.result()

    def _add_batch(self, chunk: _Batches, message: RawMessage, validate: bool) -> None:
        """Decode one stored batch into ``chunk``, value checks deferred to :meth:`_commit`. A payload
        that does not decode raises :class:`ArchiveError` when strict and is skipped otherwise."""
        try:
            header, batch = _decode_deferred(message.data, validate)
        except SchemaError as exc:
            if self.strict:
                raise ArchiveError(f"{chunk.segment.name}: stored batch does not decode: {exc}") from None
            return
        chunk.append(message, header, batch)

    def _commit(self, chunk: _Batches, sink: _ColumnSink, validate: bool) -> None:
        """Check one chunk's batches (``validate``: every column) and copy them into ``sink``; if that
        fails (a bad value, or widths that differ inside the chunk), batch by batch through
        :meth:`_redecode`."""
        if not chunk.batches or sink.add(chunk, check=validate):
            return
        for one in (self._redecode(chunk, validate) if validate else chunk).split():
            added = sink.add(one, check=False)  # decode checked its values
            assert added  # a lone batch always "concatenates"

    def _redecode(self, chunk: _Batches, validate: bool) -> _Batches:
        """The batches of ``chunk`` that pass :func:`schemas.decode` (``validate``) or the trusted
        decode, in order; the first that does not raises :class:`ArchiveError` when strict."""
        decoder = decode if validate else _trusted_decode
        good = _Batches(chunk.segment)
        for message in chunk.messages:
            decoded = self._decode(decoder, chunk.segment, message.data)
            if decoded is not None:
                good.append(message, *decoded)
        return good

    def _decode(self, decoder: Any, segment: Path, data: bytes) -> tuple[BatchHeader, pa.RecordBatch] | None:
        """``decoder(data)``; a :class:`SchemaError` raises :class:`ArchiveError` when strict, else None."""
        try:
            return decoder(data)
        except SchemaError as exc:
            if self.strict:
                raise ArchiveError(f"{segment.name}: stored batch does not decode: {exc}") from None
            return None

    def iter_batch_records(
        self, collectors: Iterable[str] | None = None, *, validate: bool = True
    ) -> Iterator[BatchRecord]:
        """Like :meth:`iter_batches`, with the segment and receive time of each batch.

        ``validate=False`` skips :func:`schemas.decode`'s per-value checks for payloads already in the
        current layout (see :func:`_trusted_decode`); anything else still goes through ``decode``.
        """
        decoder = decode if validate else _trusted_decode
        for segment, _, message in self.iter_raw(("tx",), collectors):
            decoded = self._decode(decoder, segment, message.data)
            if decoded is not None:
                yield BatchRecord(segment, *decoded, message.log_time, message.publish_time)

    def episodes(self, collectors: Iterable[str] | None = None) -> pa.Table:
        """One row per episode ``(collector_id, episode_id)`` seen in the batches, sorted by both.

        Columns: ``collector_id`` (string), ``episode_id`` (int64), ``env_id`` (int32), ``transitions``
        (int64 rows), ``first_step`` / ``last_step`` (int32), ``reward_sum`` (float64), ``terminated`` /
        ``truncated`` (bool: some row of the episode ended it that way), ``complete`` (bool: starts at
        step 0, has no missing step and ends terminated or truncated).
        """
        cols = self.read_columns(
            ["collector_id", "episode_id", "env_id", "step", "reward", "terminated", "truncated"], collectors
        )
        table = pa.table({
            "collector_id": pa.array(cols["collector_id"], pa.string()),
            "episode_id": cols["episode_id"],
            "env_id": cols["env_id"],
            "step": cols["step"],
            "reward": cols["reward"].astype(np.float64),
            "terminated": cols["terminated"],
            "truncated": cols["truncated"],
        })
        grouped = table.group_by(["collector_id", "episode_id"], use_threads=False).aggregate([
            ("env_id", "min"), ("step", "count"), ("step", "min"), ("step", "max"), ("reward", "sum"),
            ("terminated", "any"), ("truncated", "any"),
        ])
        out = pa.table({
            "collector_id": grouped["collector_id"],
            "episode_id": grouped["episode_id"],
            "env_id": grouped["env_id_min"],
            "transitions": pc.cast(grouped["step_count"], pa.int64()),
            "first_step": grouped["step_min"],
            "last_step": grouped["step_max"],
            "reward_sum": grouped["reward_sum"],
            "terminated": grouped["terminated_any"],
            "truncated": grouped["truncated_any"],
        })
        contiguous = pc.and_(
            pc.equal(out["first_step"], 0),
            pc.equal(pc.add(pc.cast(out["last_step"], pa.int64()), 1), out["transitions"]),
        )
        ended = pc.or_(out["terminated"], out["truncated"])
        out = out.append_column("complete", pc.and_(contiguous, ended))
        return out.sort_by([("collector_id", "ascending"), ("episode_id", "ascending")])

    def episode_keys(self, collectors: Iterable[str] | None = None) -> list[tuple[str, int]]:
        """``(collector_id, episode_id)`` of every episode, sorted."""
        table = self.episodes(collectors)
        return list(zip(table["collector_id"].to_pylist(), table["episode_id"].to_pylist()))


_IPC_OPTIONS = pa.ipc.IpcReadOptions(use_threads=False)


def _trusted_decode(data: memoryview) -> tuple[BatchHeader, pa.RecordBatch]:
    """:func:`schemas.decode` without the per-value checks, for payloads the recorder already validated.

    Parses the Arrow IPC stream, the header (:func:`schemas.header_of`, which validates its fields) and
    checks that the columns are exactly :func:`schemas.arrow_schema` of that header (names, order, types,
    widths); anything else (an older version that needs upgrading, a layout mismatch, trailing bytes)
    goes through :func:`schemas.decode`, which upgrades or raises :class:`SchemaError`.
    """
    try:
        reader = pa.ipc.open_stream(pa.py_buffer(data), options=_IPC_OPTIONS)
        batch = reader.read_next_batch()
        header = header_of(batch)
        if batch.schema.equals(arrow_schema(header), check_metadata=False):
            return header, batch
    except Exception:  # anything unusual: let decode say what is wrong
        pass
    return decode(data)


def _column_numpy(column: pa.Array | np.ndarray) -> np.ndarray:
    """A numpy view (numeric) or copy (bool) of one column: ``(n,)`` or ``(n, width)``.

    Fixed-size lists are sliced from their child array directly: ``FixedSizeListArray.flatten()`` goes
    through pyarrow's compute dispatch, ~10x slower for the small batches the recorder writes."""
    if isinstance(column, np.ndarray):
        return column
    n = len(column)
    if isinstance(column, pa.FixedSizeListArray):
        width = column.type.list_size
        flat = column.values
        if column.offset or len(flat) != n * width:
            flat = flat.slice(column.offset * width, n * width)
        return flat.to_numpy(zero_copy_only=False).reshape(n, width)
    return column.to_numpy(zero_copy_only=False)


_TX_KINDS = frozenset(("tx",))
#: :meth:`Run.read_columns` checks and copies out the batches of whole MCAP chunks, at least this many
#: payload bytes at a time (fewer calls per byte; still small enough to stay in cache and to release
#: chunk memory for reuse soon).
_GROUP_BYTES = 8 << 20
_ALL_FIELDS = frozenset(FIELD_NAMES)


@dataclass
class _Batches:
    """Decoded batches of some consecutive MCAP chunks (see :data:`_GROUP_BYTES`) whose values are not
    checked yet, with their stored messages (which keep the chunks' memory alive)."""

    segment: Path
    messages: list[RawMessage] = field(default_factory=list)
    headers: list[BatchHeader] = field(default_factory=list)
    batches: list[pa.RecordBatch] = field(default_factory=list)
    nbytes: int = 0  # payload bytes

    def append(self, message: RawMessage, header: BatchHeader, batch: pa.RecordBatch) -> None:
        """Add one batch (in file order)."""
        self.nbytes += len(message.data)
        self.messages.append(message)
        self.headers.append(header)
        self.batches.append(batch)

    def full_before(self, message: RawMessage) -> bool:
        """True if the group holds :data:`_GROUP_BYTES` and ``message`` starts another MCAP chunk (its
        data is a view of another decompressed buffer), so the group's chunks are complete."""
        if not self.messages or self.nbytes < _GROUP_BYTES:
            return False
        return message.data.obj is not self.messages[-1].data.obj

    def split(self) -> Iterator[_Batches]:
        """One :class:`_Batches` per batch, in order."""
        for message, header, batch in zip(self.messages, self.headers, self.batches, strict=True):
            one = _Batches(self.segment)
            one.append(message, header, batch)
            yield one


def _decode_deferred(data: memoryview, validate: bool) -> tuple[BatchHeader, pa.RecordBatch]:
    """Decode one stored batch, leaving the per-value checks to the caller when ``validate``.

    ``validate``: :func:`schemas.transition.decode_layout` (every check of :func:`schemas.decode` but
    the per-value ones, which the caller must then run on every column), or :func:`schemas.decode`
    for whatever that does not take (upgrades, junk). Otherwise :func:`_trusted_decode`. Raises
    :class:`SchemaError`."""
    if not validate:
        return _trusted_decode(data)
    decoded = decode_layout(data)
    return decoded if decoded is not None else decode(data)


#: Average payload size from which a chunk's batches are copied into the result one by one rather than
#: concatenated by Arrow first: the Python cost per batch (~0.1 ms) is then below a second copy.
_DIRECT_COPY_BYTES = 1 << 19


def _chunk_arrays(
    chunk: _Batches, stored: Collection[str], checked: Collection[str]
) -> dict[str, pa.Array | pa.ChunkedArray] | None:
    """name -> column over all batches of ``chunk`` for the ``stored`` and ``checked`` names, in
    :data:`FIELDS` order: a lone batch's own column (zero-copy); for small batches the columns
    concatenated by Arrow (one C++ copy each); for large ones the ``stored`` columns as chunked arrays
    (zero-copy, copied batch by batch into the result). ``None`` if the batches' column types differ
    (e.g. two ``obs_dim``)."""
    batches = chunk.batches
    if len(batches) == 1:
        return {spec.name: batches[0].column(i) for i, spec in enumerate(FIELDS) if spec.name in checked}
    try:  # one table over the batches (zero-copy); fails if their column types differ
        table = pa.Table.from_batches(batches, schema=batches[0].schema.remove_metadata())
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return None
    direct = sum(len(m.data) for m in chunk.messages) >= _DIRECT_COPY_BYTES * len(batches)
    out: dict[str, pa.Array | pa.ChunkedArray] = {}
    for i, spec in enumerate(FIELDS):
        if spec.name in checked:
            column = table.column(i)
            out[spec.name] = column if direct and spec.name in stored else column.combine_chunks()
    return out


def _copy_into(dest: np.ndarray, column: pa.Array | pa.ChunkedArray) -> None:
    """Copy ``column`` (``len(dest)`` rows, C-contiguous) into ``dest``, piece by piece for a chunked
    array. Misaligned pieces (batch buffers are views into the chunk at any offset) are copied as bytes,
    which numpy does at twice the speed of its unaligned element copy."""
    pieces = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    start = 0
    for piece in pieces:
        values = _column_numpy(piece)
        target = dest[start : start + len(values)]
        if values.flags.aligned or not values.flags.c_contiguous:
            target[...] = values
        else:
            target.reshape(-1).view(np.uint8)[...] = values.reshape(-1).view(np.uint8)
        start += len(values)


def _capacity_hint(segments: Sequence[Path]) -> int:
    """Bytes of batch data the segments may hold (uncompressed chunk bytes of finished segments,
    file size of the others): sizes the result arrays of :meth:`Run.read_columns` up front."""
    total = 0
    for segment in segments:
        size = uncompressed_size(segment)
        if size is None:
            try:
                size = segment.stat().st_size
            except OSError:
                size = 0
        total += size
    return total


def _row_bytes(header: BatchHeader) -> int:
    """Bytes of one row in the Arrow buffers of a batch with ``header``, bool columns left out (they
    are bit-packed): ``rows * _row_bytes <= payload bytes`` for every batch of that layout."""
    total = 0
    for spec in FIELDS:
        if spec.dtype != "bool":
            width = spec.resolve_width(header.obs_dim, header.n_terms)
            total += np.dtype(spec.dtype).itemsize * (1 if width is None else width)
    return max(total, 1)


class _ColumnSink:
    """The result of :meth:`Run.read_columns`, filled chunk by chunk.

    Batch columns are copied into arrays preallocated from the capacity hint (an upper bound on the
    rows for finished segments: pages past the end are never touched) and grown by doubling past it;
    :meth:`result` trims them. Pseudo-columns are built at the end from per-batch values. Vector widths
    are tracked per segment and per run, to raise the same "different widths" errors as a
    concatenation would: at the end of the segment for a mismatch inside one, at the end for a
    mismatch between segments (copying stops as soon as one is certain; reading and checking go on,
    so that earlier errors in file order still come first)."""

    def __init__(self, fields: Sequence[str], capacity_bytes: int) -> None:
        self.fields = tuple(dict.fromkeys(fields))
        self.stored = frozenset(f for f in self.fields if f not in PSEUDO_COLUMNS)
        self.capacity_bytes = capacity_bytes
        self.rows = 0
        self.batches = 0
        self._arrays: dict[str, np.ndarray] = {}
        self._segment_widths: dict[str, set[int]] = {f: set() for f in self.stored}
        self._run_widths: dict[str, set[int]] = {f: set() for f in self.stored}
        self._mismatch = False
        self._ids: list[str] = []
        self._seqs: list[int] = []
        self._log_times: list[int] = []
        self._counts: list[int] = []

    def add(self, chunk: _Batches, *, check: bool) -> bool:
        """Append the batches of ``chunk``; ``check``: with :func:`check_column_values` on every column
        of :data:`FIELDS`, run on the copy in the result where there is one (aligned, still in cache).
        False (and nothing appended) if a check fails or the batches do not concatenate."""
        arrays = _chunk_arrays(chunk, self.stored, _ALL_FIELDS if check else self.stored)
        if arrays is None:
            return False
        widths = {name: a.type.list_size for name, a in arrays.items() if name in self.stored and a.type.num_fields}
        mismatch = self._mismatch or any(
            len(self._segment_widths[name] | self._run_widths[name] | {w}) > 1 for name, w in widths.items()
        )
        n = sum(batch.num_rows for batch in chunk.batches)
        if not self._copy_and_check(arrays, n, chunk.headers[0], copy=not mismatch, check=check):
            return False
        for name, width in widths.items():
            self._segment_widths[name].add(width)
        self._mismatch = mismatch
        self._ids += [h.collector_id for h in chunk.headers]
        self._seqs += [h.seq for h in chunk.headers]
        self._log_times += [m.log_time for m in chunk.messages]
        self._counts += [batch.num_rows for batch in chunk.batches]
        self.rows += n
        self.batches += len(chunk.batches)
        return True

    def _copy_and_check(
        self, arrays: Mapping[str, pa.Array | pa.ChunkedArray], n: int, header: BatchHeader, *, copy: bool,
        check: bool,
    ) -> bool:
        """Copy the stored ``arrays`` (``n`` rows) past the rows so far (``copy``) and check them all
        (``check``); False at the first failed check (the rows so far are untouched)."""
        for spec in FIELDS:
            array = arrays.get(spec.name)
            if array is None:
                continue
            values = None
            if copy and spec.name in self.stored:
                values = self._reserve(spec.name, array, n, header)[self.rows : self.rows + n]
                _copy_into(values, array)
            if check:
                try:
                    check_column_values(spec, array, values)
                except SchemaError:
                    return False
        return True

    def _reserve(self, name: str, column: pa.Array | pa.ChunkedArray, n: int, header: BatchHeader) -> np.ndarray:
        """The array for column ``name`` (shaped and typed like ``column``) with room for ``n`` more rows."""
        array = self._arrays.get(name)
        if array is not None and len(array) >= self.rows + n:
            return array
        if array is None:
            capacity = max(self.rows + n, self.capacity_bytes // _row_bytes(header))
        else:
            capacity = max(self.rows + n, 2 * len(array))
        kind = column.type
        width = (kind.list_size,) if pa.types.is_fixed_size_list(kind) else ()
        dtype = (kind.value_type if width else kind).to_pandas_dtype()
        try:  # virtual memory: only the pages written to count
            grown = np.empty((capacity, *width), dtype)
        except MemoryError:  # a hint far above what is needed (e.g. one collector of many): grow instead
            grown = np.empty((self.rows + n, *width), dtype)
        if array is not None:
            grown[: self.rows] = array[: self.rows]
        self._arrays[name] = grown
        return grown

    def end_segment(self) -> None:
        """A segment is done: raise if a column's widths differed inside it."""
        for name in self.fields:
            widths = self._segment_widths.get(name)
            if widths is None:
                continue
            if len(widths) > 1:
                raise ArchiveError(_widths_error(name, widths))
            self._run_widths[name] |= widths
            widths.clear()

    def result(self) -> dict[str, np.ndarray]:
        """name -> the whole column; raises if a column's widths differed between segments."""
        for name in self.fields:
            if name in self._run_widths and len(self._run_widths[name]) > 1:
                raise ArchiveError(_widths_error(name, self._run_widths[name]))
        if not self.batches:
            return {name: _empty(name) for name in self.fields}
        per_batch = {
            "collector_id": lambda: np.array(self._ids),
            "seq": lambda: np.array(self._seqs, np.int64),
            "log_time_ns": lambda: np.array(self._log_times, np.int64),
        }
        out: dict[str, np.ndarray] = {}
        for name in self.fields:
            if name in per_batch:
                out[name] = np.repeat(per_batch[name](), self._counts)
            else:
                array = self._arrays[name]
                array.resize((self.rows, *array.shape[1:]), refcheck=False)  # in place: no copy, owned
                out[name] = array
        return out


def _widths_error(name: str, widths: set[int]) -> str:
    return f"column {name!r} has different widths across batches: {sorted(widths)}; filter by collector"


def _empty(name: str) -> np.ndarray:
    from schemas import FIELDS_BY_NAME

    if name == "collector_id":
        return np.zeros(0, dtype="<U1")
    if name in ("seq", "log_time_ns"):
        return np.zeros(0, np.int64)
    spec = FIELDS_BY_NAME[name]
    if spec.width is None:
        return np.zeros(0, dtype=spec.dtype)
    return np.zeros((0, spec.width if isinstance(spec.width, int) else 0), dtype=spec.dtype)


# ------------------------------------------------------------------------------------ splits


def split_of(collector_id: str, episode_id: int, val_frac: float, test_frac: float, seed: int = 0) -> int:
    """:data:`TRAIN`, :data:`VAL` or :data:`TEST` for one episode.

    The episode's hash ``u = blake2b(f"{seed}/{collector_id}/{episode_id}") / 2**64`` (uniform in [0, 1))
    decides: ``u < test_frac`` -> test, ``u < test_frac + val_frac`` -> val, else train. An episode's split
    depends only on its key, the fractions and the seed, never on which other episodes exist, so adding
    data never moves an episode between splits; the realised fractions are approximate.
    """
    if not (val_frac >= 0 and test_frac >= 0 and val_frac + test_frac <= 1):
        raise ArchiveError(f"val_frac {val_frac} and test_frac {test_frac} must be >= 0 and sum to <= 1")
    digest = hashlib.blake2b(f"{seed}/{collector_id}/{int(episode_id)}".encode(), digest_size=8).digest()
    u = int.from_bytes(digest, "little") / 2.0**64
    if u < test_frac:
        return TEST
    if u < test_frac + val_frac:
        return VAL
    return TRAIN


@dataclass(frozen=True)
class EpisodeSplit:
    """Disjoint, sorted episode keys ``(collector_id, episode_id)`` per split."""

    train: tuple[tuple[str, int], ...]
    val: tuple[tuple[str, int], ...]
    test: tuple[tuple[str, int], ...]

    def of(self, name: str) -> tuple[tuple[str, int], ...]:
        """The keys of split ``"train"``, ``"val"`` or ``"test"``."""
        return getattr(self, name)


def episode_split(
    episode_keys: Iterable[tuple[str, int]], val_frac: float = 0.1, test_frac: float = 0.1, seed: int = 0
) -> EpisodeSplit:
    """Deterministic episode-level train/val/test split by hashing each key (see :func:`split_of`)."""
    buckets: tuple[set[tuple[str, int]], ...] = (set(), set(), set())
    for collector_id, episode_id in episode_keys:
        key = (str(collector_id), int(episode_id))
        buckets[split_of(key[0], key[1], val_frac, test_frac, seed)].add(key)
    train, val, test = (tuple(sorted(b)) for b in buckets)
    return EpisodeSplit(train, val, test)


def assign_split(
    collector_ids: np.ndarray, episode_ids: np.ndarray, val_frac: float = 0.1, test_frac: float = 0.1, seed: int = 0
) -> np.ndarray:
    """Per-row split labels (int8: :data:`TRAIN` / :data:`VAL` / :data:`TEST`) for rows with these
    collector and episode ids (shapes ``(N,)``); hashes each distinct episode once."""
    collector_ids = np.asarray(collector_ids)
    episode_ids = np.asarray(episode_ids, np.int64)
    if collector_ids.shape != episode_ids.shape or collector_ids.ndim != 1:
        raise ArchiveError("collector_ids and episode_ids must both have shape (N,)")
    out = np.empty(len(episode_ids), np.int8)
    for collector in np.unique(collector_ids):
        rows = np.flatnonzero(collector_ids == collector)
        unique, inverse = np.unique(episode_ids[rows], return_inverse=True)
        labels = np.array([split_of(str(collector), int(e), val_frac, test_frac, seed) for e in unique], np.int8)
        out[rows] = labels[inverse]
    return out


def to_torch(columns: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Numeric / bool columns as torch tensors sharing memory where numpy allows (writable arrays from
    :meth:`Run.read_columns` are shared, read-only ones copied). Raises :class:`ArchiveError` for a
    non-numeric column (e.g. ``collector_id``: drop it or map it to ints first)."""
    import torch

    out: dict[str, torch.Tensor] = {}
    for name, array in columns.items():
        array = np.asarray(array)
        if array.dtype.kind not in "biuf":
            raise ArchiveError(f"column {name!r} has dtype {array.dtype}, which torch cannot hold")
        if not array.flags.writeable:
            array = array.copy()
        out[name] = torch.from_numpy(array)
    return out

