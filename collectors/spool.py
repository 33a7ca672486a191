"""A collector's spool: the batches no recorder confirmed, kept on local disk as an MCAP segment.

A collector that cannot get its batches acknowledged before it exits (no recorder, the recorder
died, the link is down for longer than its cache covers) writes them here, in the run's layout
(``<run_id>-NNNN.mcap`` under ``--spool-dir``, the same topics and envelopes as a recorded segment,
written by :class:`pipeline.archive.writer.SegmentWriter`), together with its start and stop events.
``loco ingest SPOOL... --run runs/<id>`` merges spools into the run exactly once (by collector and seq).

Batches enter the spool at two points: when one is pushed out of the replay ring before any recorder
confirmed it (during the run), and at exit for every batch still in the ring that no final
confirmation covers.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["Spool"]


class Spool:
    """Opened on first use (a collector that was confirmed leaves no file behind).

    Args:
        directory: where the spool segment goes.
        run_id / collector_id: the run and this collector.
    """

    def __init__(self, directory: Path, run_id: str, collector_id: str) -> None:
        self.directory = Path(directory)
        self.run_id = run_id
        self.collector_id = collector_id
        self.batches = 0
        self.events = 0
        self.seqs: set[int] = set()
        self._writer: Any = None
        self._lock = threading.Lock()

    def _open(self) -> Any:  # a SegmentWriter (imported lazily)
        if self._writer is None:
            from pipeline.archive.writer import SegmentWriter, WriterConfig

            self._writer = SegmentWriter(self.directory, self.run_id, WriterConfig(compression="lz4",
                                                                                  attach_mjcf=False),
                                         run_config={"spool": {"collector_id": self.collector_id}})
        return self._writer

    def add_batch(self, seq: int, payload: bytes) -> None:
        """Keep one encoded batch (once per seq)."""
        with self._lock:
            if seq in self.seqs:
                return
            now = time.time_ns()
            self._open().write_batch(self.collector_id, seq, payload, now, now)
            self.seqs.add(seq)
            self.batches += 1

    def add_event(self, payload: bytes) -> None:
        """Keep one encoded event (start, stop)."""
        with self._lock:
            self._open().write_event(self.collector_id, payload, time.time_ns())
            self.events += 1

    @property
    def used(self) -> bool:
        return self._writer is not None

    def close(self) -> list[Path]:
        """Finish the segment(s); the files written (empty if nothing was spooled)."""
        with self._lock:
            if self._writer is None:
                return []
            self._writer.close()
            return [info.path for info in self._writer.finished]

    def discard(self) -> None:
        """Remove what was spooled (a recorder confirmed everything after all)."""
        for path in self.close():
            path.unlink(missing_ok=True)
        self.batches = self.events = 0
        self.seqs.clear()
