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

import contextlib
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["Spool"]


class Spool:
    """Opened on first use (a collector that was confirmed leaves no file behind).

    Honest about failures: every batch is flushed into the file as it is added (a chunk of its own;
    spooling is rare: what fell out of the ring unconfirmed, and the ring at exit), so a batch counts
    as spooled only once the OS has it. A write that fails (full disk, I/O error) is remembered, not
    raised: :attr:`failed` lists the seqs not saved, :attr:`error` the first error, and after it
    nothing more is written (the collector reports them; see ``loco collect``'s exit status 4). A spool
    that saved nothing leaves no file (no empty or header-only segment for ``loco ingest`` to refuse).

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
        self.failed: list[int] = []
        """Seqs that could not be saved, in the order they were offered."""
        self.failed_events = 0
        self.error: str | None = None
        """The first write error (one line), or None."""
        self._writer: Any = None
        self._created_dir: Path | None = None
        self._lock = threading.Lock()

    def _open(self) -> Any:  # a SegmentWriter (imported lazily)
        if self._writer is None:
            from pipeline.archive.writer import SegmentWriter, WriterConfig

            if not self.directory.exists():
                self._created_dir = self.directory
            self._writer = SegmentWriter(self.directory, self.run_id, WriterConfig(compression="lz4",
                                                                                  attach_mjcf=False),
                                         run_config={"spool": {"collector_id": self.collector_id}})
        return self._writer

    def _write(self, action: Any) -> bool:
        """Run one write (and its flush) unless an earlier one failed; False (and :attr:`error`) if it fails."""
        from pipeline.archive.errors import ArchiveError

        if self.error is not None:
            return False
        try:
            writer = self._open()
            action(writer)
            writer.flush()
        except (OSError, ArchiveError) as err:
            self.error = " ".join(str(err).split())[:300]
            return False
        return True

    def add_batch(self, seq: int, payload: bytes) -> bool:
        """Keep one encoded batch (once per seq); True if it is in the file, False if it could not be saved."""
        with self._lock:
            if seq in self.seqs:
                return True
            now = time.time_ns()
            if not self._write(lambda w: w.write_batch(self.collector_id, seq, payload, now, now)):
                self.failed.append(seq)
                return False
            self.seqs.add(seq)
            self.batches += 1
            return True

    def add_event(self, payload: bytes) -> bool:
        """Keep one encoded event (start, stop); False if it could not be saved."""
        with self._lock:
            if not self._write(lambda w: w.write_event(self.collector_id, payload, time.time_ns())):
                self.failed_events += 1
                return False
            self.events += 1
            return True

    @property
    def used(self) -> bool:
        return self._writer is not None

    def close(self) -> list[Path]:
        """Finish the segment(s); the files left (empty if nothing was saved: a file that holds no
        saved message is removed, as is the folder this spool created for it)."""
        from pipeline.archive.errors import ArchiveError

        with self._lock:
            if self._writer is None:
                return []
            try:
                self._writer.close()
            except (OSError, ArchiveError) as err:  # the footer did not fit: the flushed chunks still read
                self.error = self.error or " ".join(str(err).split())[:300]
            paths = list(dict.fromkeys(info.path for info in self._writer.finished))
            current = self._writer.current_path
            if current is not None and current not in paths:
                paths.append(current)
            if self.batches or self.events:
                return [p for p in paths if p.exists()]
            for path in paths:
                path.unlink(missing_ok=True)
            if self._created_dir is not None:
                with contextlib.suppress(OSError):
                    self._created_dir.rmdir()
            return []

    def discard(self) -> None:
        """Remove what was spooled (a recorder confirmed everything after all)."""
        for path in self.close():
            path.unlink(missing_ok=True)
        self.batches = self.events = 0
        self.seqs.clear()
        self.failed.clear()
