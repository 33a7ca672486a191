"""``loco recover <file.mcap> [-o OUT]``: rewrite an unfinished or truncated segment as a valid MCAP.

The input is scanned record by record (never through its index), exactly as far as it reads: every
complete chunk is kept, a chunk whose content is corrupt but whose framing is intact is skipped, and
the scan stops at the first cut-off record. Schemas, channels, the ``loco.run`` metadata and the
attachments are copied, messages are written in their original order with their original times and
sequence numbers, and the output gets a summary and footer.

Exit code: 0 nothing was lost (the input was complete, or unfinished but ending on a record
boundary), 1 recovered with loss, 2 nothing could be read (not MCAP, or no message survived while
data was lost). The output defaults to ``<input stem>.recovered.mcap`` next to the input.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Annotated

from mcap.records import Attachment, Channel, Header, Metadata, Schema
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from tyro.conf import Positional, arg

from pipeline.archive.errors import ArchiveError
from pipeline.archive.mcapio import RawMessage, ReadReport, SegmentReader
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError

__all__ = ["RecoverConfig", "RecoverResult", "main", "recover"]

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE,
                "none": CompressionType.NONE}


@dataclass(frozen=True)
class RecoverConfig:
    """Rewrite an unfinished or truncated MCAP segment from its complete chunks."""

    path: Positional[Path]
    """The damaged .mcap file (it is only read)."""
    out: Annotated[Path | None, arg(aliases=("-o",))] = None
    """Output file (default: <input stem>.recovered.mcap next to the input)."""
    force: bool = False
    """Overwrite the output if it exists."""
    json: bool = False
    """Print the result as one JSON object."""
    chunk_size: int = 2 * 1024 * 1024
    """Chunk size of the output (uncompressed bytes)."""


@dataclass(frozen=True)
class RecoverResult:
    """What :func:`recover` did.

    Attributes:
        source / output: input and written file.
        report: the read report of the input.
        messages: messages written. schemas / channels / metadata / attachments: records copied.
        dropped_bytes: input bytes not carried over (corrupt chunks, cut tail).
        lost: some data could not be recovered.
    """

    source: Path
    output: Path
    report: ReadReport
    messages: int
    schemas: int
    channels: int
    metadata: int
    attachments: int

    @property
    def dropped_bytes(self) -> int:
        return self.report.dropped_bytes

    @property
    def lost(self) -> bool:
        return self.report.lost

    @property
    def exit_code(self) -> int:
        """0 nothing lost, 1 recovered with loss, 2 nothing readable."""
        if self.report.error and self.report.error.startswith("not an MCAP file"):
            return 2
        if self.lost:
            return 2 if self.messages == 0 else 1
        return 0

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "source": str(self.source), "output": str(self.output) if self.exit_code != 2 else None,
            "messages": self.messages,
            "chunks": self.report.chunks, "bad_chunks": self.report.bad_chunks, "schemas": self.schemas,
            "channels": self.channels, "metadata": self.metadata, "attachments": self.attachments,
            "source_bytes": self.report.file_bytes, "dropped_bytes": self.dropped_bytes,
            "complete_input": self.report.complete, "lost": self.lost, "error": self.report.error,
        }

    def summary_line(self) -> str:
        """One line for a terminal."""
        if self.exit_code == 2:
            return f"{self.source.name}: nothing readable, no output written ({self.report.error})"
        kept = (f"kept {self.messages} messages in {self.report.chunks} chunks, {self.metadata} metadata, "
                f"{self.attachments} attachments")
        if not self.lost:
            state = "complete input" if self.report.complete else "unfinished input, nothing lost"
            return f"{self.source.name} -> {self.output}: {kept} ({state})"
        return f"{self.source.name} -> {self.output}: {kept}; dropped {self.dropped_bytes} bytes ({self.report.error})"


def recover(source: Path | str, output: Path | str | None = None, *, force: bool = False,
            chunk_size: int = 2 * 1024 * 1024) -> RecoverResult:
    """Write the readable part of ``source`` to ``output`` as a finished MCAP (see the module docstring).

    The output is written to a temporary name and renamed when finished; when nothing could be read
    (exit code 2) no output is left at all. Raises :class:`ArchiveError`
    if ``source`` is missing or a directory, or if ``output`` exists (unless ``force``) or is ``source``.
    """
    source = Path(source)
    if not source.is_file():
        raise ArchiveError(f"{source} is not a file")
    output = Path(output) if output is not None else source.with_name(f"{source.stem}.recovered.mcap")
    if output.resolve() == source.resolve():
        raise ArchiveError("the output must not be the input file")
    if output.exists() and not force:
        raise ArchiveError(f"{output} exists (pass --force to overwrite)")
    if output.is_dir():
        raise ArchiveError(f"{output} is a directory; give a file name")
    from pipeline.runlock import LOCK_NAME, RunLock

    folder = output.parent
    in_run = (folder / "manifest.json").exists() or (folder / LOCK_NAME).exists()
    lock = RunLock(folder, "loco recover") if in_run else None
    if lock is not None:  # writing into a run folder: one writer per run (a live recorder refuses us)
        lock.acquire()
    try:
        return _recover(source, output, chunk_size)
    finally:
        if lock is not None:
            lock.release()


def _recover(source: Path, output: Path, chunk_size: int) -> RecoverResult:
    reader = SegmentReader(source, strict=False, sequential=True, read_attachments=True)
    records = reader.records()
    tmp = output.with_name(f".{output.name}.{os.getpid()}.tmp")
    counts = {"schemas": 0, "channels": 0, "metadata": 0, "attachments": 0, "messages": 0}
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    pending: list[object] = []  # records before the first chunk (metadata, attachments): small
    writer: McapWriter | None = None
    header: Header | None = None

    def start(f: IO[bytes]) -> McapWriter:
        found = [name for name, n in reader.chunk_stats.compression.items() if n]
        compression = _COMPRESSION.get(found[0] if found else "zstd", CompressionType.ZSTD)
        out = McapWriter(f, chunk_size=chunk_size, compression=compression)
        out.start(profile=header.profile if header else "", library=header.library if header else "")
        for item in pending:
            _copy(out, item, schema_ids, channel_ids, counts)
        pending.clear()
        return out

    with open(tmp, "wb") as f:
        try:
            for record in records:
                if isinstance(record, Header):
                    header = record
                elif writer is not None:
                    _copy(writer, record, schema_ids, channel_ids, counts)
                elif reader.chunk_stats.chunks or type(record) is RawMessage:
                    writer = start(f)
                    _copy(writer, record, schema_ids, channel_ids, counts)
                else:
                    pending.append(record)
            writer = writer or start(f)
            writer.finish()
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise
    assert reader.report is not None
    result = RecoverResult(source, output, reader.report, counts["messages"], counts["schemas"], counts["channels"],
                           counts["metadata"], counts["attachments"])
    if result.exit_code == 2:  # nothing readable: leave no file that looks like a recovered segment
        tmp.unlink(missing_ok=True)
    else:
        os.replace(tmp, output)
    return result


def _copy(writer: McapWriter, record: object, schema_ids: dict[int, int], channel_ids: dict[int, int],
          counts: dict[str, int]) -> None:
    if type(record) is RawMessage:
        channel = channel_ids.get(record.channel_id)
        if channel is None:
            return
        writer.add_message(channel, record.log_time, record.data, record.publish_time, record.sequence)
        counts["messages"] += 1
    elif isinstance(record, Schema):
        schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        counts["schemas"] += 1
    elif isinstance(record, Channel):
        schema = schema_ids.get(record.schema_id, 0) if record.schema_id else 0
        channel_ids[record.id] = writer.register_channel(record.topic, record.message_encoding, schema,
                                                         dict(record.metadata))
        counts["channels"] += 1
    elif isinstance(record, Metadata):
        writer.add_metadata(record.name, dict(record.metadata))
        counts["metadata"] += 1
    elif isinstance(record, Attachment):
        writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
        counts["attachments"] += 1


@entry_point("loco recover")
def main(argv: list[str]) -> int:
    """``loco recover``: exit 0 nothing lost, 1 recovered with loss, 2 nothing readable / bad input."""
    cfg = parse(RecoverConfig, argv, "loco recover")
    if cfg.chunk_size < 1:
        raise UserError("--chunk-size must be >= 1")
    result = recover(cfg.path, cfg.out, force=cfg.force, chunk_size=cfg.chunk_size)
    code = result.exit_code
    print(json.dumps(result.to_dict(), sort_keys=True) if cfg.json else result.summary_line())
    if code == 2:
        print(f"loco recover: error: nothing could be read from {cfg.path}: {result.report.error}", file=sys.stderr)
    elif code == 1:
        print(f"loco recover: warning: data lost: {result.report.error}", file=sys.stderr)
    return code
