"""Archive halves of ``loco bench pipeline``: write and read rates with same-run baselines.

* :func:`raw_mcap_write_rate`: the same payload bytes straight into a bare ``mcap.Writer`` (one
  channel, same compression and chunk size): the ceiling for the recorder's disk side.
* :func:`archive_write_rate`: the same bytes through :class:`SegmentWriter` (channels per collector,
  rotation, flush timer), to compare with the raw rate.
* :func:`read_rates`: archive -> tensors versus the ``mcap`` library's reader over the same files, and
  versus a bare chunk read + decompress (definitions in its docstring). Target:
  ``archive_mb_per_s >= 0.5 * raw_mb_per_s``.

``python -m pipeline.archive.bench`` runs all three on synthetic data and prints JSON lines.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import pyarrow as pa
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from pipeline.archive import layout
from pipeline.archive.mcapio import iter_chunk_payloads
from pipeline.archive.reader import open_run, to_torch
from pipeline.archive.synthetic import synthetic_payloads
from pipeline.archive.writer import _COMPRESSION, SegmentWriter, WriterConfig
from schemas import FIELD_NAMES, BatchHeader

__all__ = ["ReadRates", "archive_write_rate", "raw_mcap_write_rate", "read_rates"]


def _rows(payload: bytes) -> int:
    return pa.ipc.open_stream(pa.py_buffer(payload)).read_next_batch().num_rows


def raw_mcap_write_rate(
    payloads: Sequence[bytes], *, config: WriterConfig | None = None, directory: Path | None = None
) -> float:
    """Transitions per second written by a bare ``mcap.Writer`` (``start`` to ``finish`` plus file
    close, page cache, no fsync) for ``payloads`` (encoded transition batches; rows are counted
    beforehand, outside the timing)."""
    config = config or WriterConfig(attach_mjcf=False)
    rows = sum(_rows(p) for p in payloads)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        path = Path(tmp) / "raw.mcap"
        start = time.perf_counter()
        with open(path, "wb") as f:
            writer = McapWriter(f, chunk_size=config.chunk_size, compression=_COMPRESSION[config.compression])
            writer.start(profile="loco", library="bench")
            schema = writer.register_schema("loco.TransitionBatch", layout.TX_SCHEMA_ENCODING, b"{}")
            channel = writer.register_channel("loco/bench/tx/c0", layout.TX_ENCODING, schema)
            for i, payload in enumerate(payloads):
                now = time.time_ns()
                writer.add_message(channel, now, payload, now, i)
            writer.finish()
        elapsed = time.perf_counter() - start
    return rows / elapsed


def archive_write_rate(
    payloads: Sequence[tuple[BatchHeader, bytes]], *, config: WriterConfig | None = None,
    directory: Path | None = None,
) -> float:
    """Transitions per second through :class:`SegmentWriter` (``write_batch`` for each, then
    ``close``) for ``(header, payload)`` pairs."""
    config = config or WriterConfig(attach_mjcf=False)
    rows = sum(_rows(p) for _, p in payloads)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        start = time.perf_counter()
        writer = SegmentWriter(Path(tmp), "bench", config)
        for header, payload in payloads:
            writer.write_batch(header.collector_id, header.seq, payload, time.time_ns(), header.created_unix_ns)
        writer.close()
        elapsed = time.perf_counter() - start
    return rows / elapsed


class ReadRates(NamedTuple):
    """Read rates in MB/s (1 MB = 1e6 bytes of segment files on disk, the same numerator for all)."""

    archive_mb_per_s: float
    raw_mb_per_s: float
    floor_mb_per_s: float

    @property
    def ratio(self) -> float:
        """``archive / raw`` (raw: the ``mcap`` library's reader); the target is >= 0.5."""
        return self.archive_mb_per_s / self.raw_mb_per_s

    @property
    def floor_ratio(self) -> float:
        """``archive / floor`` (floor: bare chunk read + decompress, no record parsing)."""
        return self.archive_mb_per_s / self.floor_mb_per_s


def read_rates(run_dir: Path | str, *, repeats: int = 3, validate: bool = True) -> ReadRates:
    """Archive -> tensors against two raw reads of the same segment files (best of ``repeats``).

    * **archive -> tensors**: ``open_run(run_dir).read_columns(all fields)`` then :func:`to_torch`:
      read, decompress and CRC-check every chunk, parse records, decode and validate every batch (all
      the checks of :func:`schemas.decode`: framing, header and layout batch by batch, values column
      by column over a few chunks at a time), concatenate each column, wrap as tensors.
      ``validate=False`` measures the trusted path of :meth:`~pipeline.archive.reader.Run.read_columns`
      (layout checks only).
    * **raw** (the ``read_ratio`` baseline): the ``mcap`` library's own reader over the same files,
      in file order (``make_reader(f).iter_messages(log_time_order=False)``, its defaults otherwise):
      every message's bytes, nothing decoded. It is the read-side twin of the write baseline (a bare
      ``mcap.Writer``): what our layer (validation, schema decoding, columns, tensors) costs over
      plain MCAP.
    * **floor**: read the same files and decompress every chunk (:func:`iter_chunk_payloads`, with the
      archive reader's own file reads and codecs), with no record parsing and no decoding: what any
      reader of these files must at least pay. Reported beside the ratio, not a target: producing
      the result arrays alone (fresh memory, written once) costs about as much as this whole floor.

    All are ``total segment file bytes / 1e6 / wall seconds`` (best of ``repeats``, the three measured
    in turn so they see the same machine load), with the files already in the page cache (a warm-up
    pass runs first); the ratios are pure time ratios.
    """
    run = open_run(run_dir)
    size = sum(p.stat().st_size for p in run.segments)

    def floor() -> None:
        for segment in run.segments:
            for _ in iter_chunk_payloads(segment):
                pass

    def raw() -> None:
        for segment in run.segments:
            with open(segment, "rb") as f:
                for _schema, _channel, message in make_reader(f).iter_messages(log_time_order=False):
                    message.data  # noqa: B018 - the bytes are the product

    def archive() -> None:
        columns = open_run(run_dir).read_columns(list(FIELD_NAMES), validate=validate)
        to_torch(columns)

    floor()  # warm the page cache
    times: dict[str, list[float]] = {"archive": [], "raw": [], "floor": []}
    for _ in range(max(repeats, 1)):  # interleaved, so all see the same machine load
        times["floor"].append(_timed(floor))
        times["raw"].append(_timed(raw))
        times["archive"].append(_timed(archive))
    return ReadRates(*(size / 1e6 / min(times[k]) for k in ("archive", "raw", "floor")))


def _timed(fn: object) -> float:
    start = time.perf_counter()
    fn()  # type: ignore[operator]
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.archive.bench [batches [envs steps]]``: write and read rates on a synthetic run
    (two collectors), as JSON lines."""
    argv = sys.argv[1:] if argv is None else argv
    batches = int(argv[0]) if argv else 200
    envs, steps = (int(argv[1]), int(argv[2])) if len(argv) >= 3 else (4, 64)  # the collector defaults
    payloads = synthetic_payloads(batches, run_id="bench", collector_ids=("c0", "c1"), envs=envs, steps=steps)
    config = WriterConfig(attach_mjcf=False)
    raw_w = raw_mcap_write_rate([p for _, p in payloads], config=config)
    arch_w = archive_write_rate(payloads, config=config)
    print(json.dumps({"bench": "archive_write", "transitions_per_s": round(arch_w),
                      "raw_mcap_transitions_per_s": round(raw_w), "ratio": round(arch_w / raw_w, 3)}))
    with tempfile.TemporaryDirectory() as tmp:
        with SegmentWriter(Path(tmp), "bench", config) as writer:
            for header, payload in payloads:
                writer.write_batch(header.collector_id, header.seq, payload, time.time_ns(), header.created_unix_ns)
        for validate in (True, False):
            rates = read_rates(tmp, validate=validate)
            print(json.dumps({"bench": "archive_read", "validate": validate,
                              "read_mb_per_s": round(rates.archive_mb_per_s, 1),
                              "raw_read_mb_per_s": round(rates.raw_mb_per_s, 1), "ratio": round(rates.ratio, 3),
                              "floor_read_mb_per_s": round(rates.floor_mb_per_s, 1),
                              "floor_ratio": round(rates.floor_ratio, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
