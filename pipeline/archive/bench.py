"""Archive halves of ``loco bench pipeline``: write and read rates with same-run baselines.

* :func:`raw_mcap_write_rate`: the same payload bytes straight into a bare ``mcap.Writer`` (one
  channel, same compression and chunk size): the ceiling for the recorder's disk side.
* :func:`archive_write_rate`: the same bytes through :class:`SegmentWriter` (channels per collector,
  rotation, flush timer), to compare with the raw rate.
* :func:`read_rates`: archive -> tensors versus raw read of the same files (definitions in its
  docstring). Target: ``archive_mb_per_s >= 0.5 * raw_mb_per_s``.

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
    """Read rates in MB/s (1 MB = 1e6 bytes of segment files on disk, the same numerator for both)."""

    archive_mb_per_s: float
    raw_mb_per_s: float

    @property
    def ratio(self) -> float:
        """``archive / raw``; the target is >= 0.5."""
        return self.archive_mb_per_s / self.raw_mb_per_s


def read_rates(run_dir: Path | str, *, repeats: int = 3, validate: bool = True) -> ReadRates:
    """Archive -> tensors and raw read rates over the same segment files (best of ``repeats``).

    * **archive -> tensors**: ``open_run(run_dir).read_columns(all fields)`` then :func:`to_torch`:
      read, decompress and CRC-check every chunk, parse records, decode and validate every batch (all
      the checks of :func:`schemas.decode`: framing, header and layout batch by batch, values column
      by column over a few chunks at a time), concatenate each column, wrap as tensors.
      ``validate=False`` measures the trusted path of :meth:`~pipeline.archive.reader.Run.read_columns`
      (layout checks only).
    * **raw**: read the same files and decompress every chunk (:func:`iter_chunk_payloads`), with no
      message parsing and no decoding: what any reader of these files must at least pay.

    Both are ``total segment file bytes / 1e6 / wall seconds`` (best of ``repeats``, the two measured
    alternately so they see the same machine load), with the files already in the page cache (a
    warm-up pass of the raw read runs first); their ratio is a pure time ratio.
    """
    run = open_run(run_dir)
    size = sum(p.stat().st_size for p in run.segments)

    def raw() -> None:
        for segment in run.segments:
            for _ in iter_chunk_payloads(segment):
                pass

    def archive() -> None:
        columns = open_run(run_dir).read_columns(list(FIELD_NAMES), validate=validate)
        to_torch(columns)

    raw()  # warm the page cache
    raw_times, archive_times = [], []
    for _ in range(max(repeats, 1)):  # interleaved, so both see the same machine load
        raw_times.append(_timed(raw))
        archive_times.append(_timed(archive))
    return ReadRates(size / 1e6 / min(archive_times), size / 1e6 / min(raw_times))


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
                              "raw_read_mb_per_s": round(rates.raw_mb_per_s, 1), "ratio": round(rates.ratio, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
