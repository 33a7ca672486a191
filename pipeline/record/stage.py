"""The recorder's two bounded hand-overs: Zenoh's callback threads to the loop (:class:`Items`) and
the loop to the MCAP writer thread (:class:`WriteStage`, the cache consumer of rosbag2's cut)."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any


class Items:
    """Bounded hand-over from Zenoh's callback threads to the recorder's loop."""

    def __init__(self, size: int) -> None:
        self.queue: queue.Queue[tuple[Any, ...]] = queue.Queue(maxsize=max(1, size))
        self.closing = threading.Event()

    def put(self, item: tuple[Any, ...]) -> None:
        while not self.closing.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue


class WriteStage:
    """Runs the :class:`SegmentWriter` calls on a thread of their own, in submission order.

    Compression, CRCs and file writes release the GIL, so writing overlaps with receiving and
    validating the next batches. A write error stops the stage; :attr:`error` holds it and
    :meth:`submit` raises it.

    Every call gets a ticket (:meth:`submit` returns it, counting from 1). :attr:`durable` is the
    highest ticket whose call, and every call before it, has reached the OS: set after a call that
    leaves the writer with nothing buffered (``writer.unflushed_bytes == 0``: the chunk was flushed,
    the segment rotated or closed). Progress acks are gated on it, so a recorder killed after an
    ack has the acknowledged batches in its files.
    """

    def __init__(self, writer: Any, size: int) -> None:
        self.writer = writer
        self.queue: queue.Queue[tuple[int, str, tuple[Any, ...]] | None] = queue.Queue(maxsize=max(1, size))
        self.submitted = 0
        """Tickets handed out (the last :meth:`submit`'s); only the submitting thread writes it."""
        self.durable = 0
        """Highest ticket known to be on the OS's side; only the writer thread writes it."""
        self.done = 0
        """Last ticket the writer thread ran (in order, so every earlier one ran too)."""
        self.error: BaseException | None = None
        self.first_batch: float | None = None
        self.last_batch: float | None = None
        self.thread = threading.Thread(target=self._loop, name="mcap-writer", daemon=True)
        self.thread.start()

    def submit(self, method: str, *args: Any) -> int:
        """Queue ``writer.<method>(*args)`` (blocks while the stage is full); returns its ticket."""
        while True:
            if self.error is not None:
                raise self.error
            try:
                self.queue.put((self.submitted + 1, method, args), timeout=0.1)
                self.submitted += 1
                return self.submitted
            except queue.Full:
                continue

    def _loop(self) -> None:
        while True:
            op = self.queue.get()
            if op is None:
                return
            ticket, method, args = op
            try:
                getattr(self.writer, method)(*args)
                if self.writer.unflushed_bytes == 0:
                    self.durable = ticket
                self.done = ticket
                if method == "write_batch":
                    self.last_batch = time.perf_counter()
                    if self.first_batch is None:
                        self.first_batch = self.last_batch
            except BaseException as err:  # ArchiveWriteError (disk full, I/O error), anything else
                self.error = err
                while True:  # unblock submitters; nothing more gets written
                    try:
                        self.queue.get_nowait()
                    except queue.Empty:
                        break
                return

    def close(self) -> None:
        """Write everything queued, then finish the open segment."""
        if self.thread.is_alive():
            self.queue.put(None)
            self.thread.join()
        if self.error is None:
            self.writer.close()
