"""The recorder's accounting: which seqs of each collector are on disk, and the counts around them."""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from schemas import CollectorAccount


class SeqSet:
    """A set of non-negative ints stored as sorted disjoint inclusive ranges (cheap for sequences)."""

    def __init__(self) -> None:
        self._lo: list[int] = []
        self._hi: list[int] = []
        self.count = 0

    def __contains__(self, seq: int) -> bool:
        i = bisect.bisect_right(self._lo, seq) - 1
        return i >= 0 and seq <= self._hi[i]

    @property
    def max(self) -> int:
        """Largest member, -1 when empty."""
        return self._hi[-1] if self._hi else -1

    @property
    def prefix(self) -> int:
        """Largest n with every seq 0..n in the set, -1 when 0 is missing."""
        return self._hi[0] if self._lo and self._lo[0] == 0 else -1

    def add(self, seq: int) -> bool:
        """Add ``seq``; False if it was already there."""
        lo, hi = self._lo, self._hi
        if hi and seq == hi[-1] + 1:  # the common case: the next batch in order
            hi[-1] = seq
            self.count += 1
            return True
        i = bisect.bisect_right(lo, seq) - 1
        if i >= 0 and seq <= hi[i]:
            return False
        joins_left = i >= 0 and hi[i] == seq - 1
        joins_right = i + 1 < len(lo) and lo[i + 1] == seq + 1
        if joins_left and joins_right:
            hi[i] = hi[i + 1]
            del lo[i + 1], hi[i + 1]
        elif joins_left:
            hi[i] = seq
        elif joins_right:
            lo[i + 1] = seq
        else:
            lo.insert(i + 1, seq)
            hi.insert(i + 1, seq)
        self.count += 1
        return True

    def gaps(self, last: int) -> list[tuple[int, int]]:
        """Inclusive ranges of ``0..last`` not in the set."""
        out: list[tuple[int, int]] = []
        nxt = 0
        for lo, hi in zip(self._lo, self._hi):
            if lo > last:
                break
            if lo > nxt:
                out.append((nxt, lo - 1))
            nxt = max(nxt, hi + 1)
        if nxt <= last:
            out.append((nxt, last))
        return out


@dataclass
class CollectorState:
    """Mutable per-collector state behind a :class:`CollectorAccount`."""

    seen: SeqSet = field(default_factory=SeqSet)
    received: int = 0
    recovered: int = 0
    duplicates: int = 0
    quarantined: int = 0
    transitions: int = 0
    stop_last_seq: int = -1
    stop_transitions: int | None = None
    stopped: bool = False
    lost: bool = False
    alive: bool = False
    presumed_lost: bool = False
    """Known from disk at a restart, no liveliness token seen yet: counts as lost until one appears."""
    announced_seq: int = -1
    """Highest ``last_seq`` its heartbeat / stop events said it had published."""
    foreign: str | None = None
    """Why its start event disagreed with the run layout (then all its batches are quarantined)."""
    start: dict[str, Any] | None = None
    heartbeat: dict[str, Any] | None = None
    gap_since: float | None = None
    lost_since: float | None = None
    replay_at: float = 0.0
    replayed: int = 0
    ack_at: float = 0.0
    acks: int = 0
    marks: deque[tuple[int, int]] = field(default_factory=deque)
    """(write-stage ticket, ``seen.prefix`` after that batch), oldest first, for batches not yet durable."""
    durable_prefix: int = -1
    """Highest seq up to which every batch is on the OS's side (restored from disk, or flushed)."""

    def durable(self, ticket: int) -> int:
        """``durable_prefix`` once every write up to ``ticket`` is durable (pops the marks it covers)."""
        while self.marks and self.marks[0][0] <= ticket:
            self.durable_prefix = max(self.durable_prefix, self.marks.popleft()[1])
        return self.durable_prefix

    @property
    def last_seq(self) -> int:
        """Highest seq known to be published: seen, or announced by its heartbeat or stop event."""
        return max(self.seen.max, self.stop_last_seq, self.announced_seq)

    def account(self) -> CollectorAccount:
        gaps = self.seen.gaps(self.last_seq)
        return CollectorAccount(
            received=self.received, recovered=self.recovered, duplicates=self.duplicates,
            missing=sum(b - a + 1 for a, b in gaps), gaps=tuple(gaps), quarantined=self.quarantined,
            transitions=self.transitions, last_seq=self.last_seq, lost=self.lost and not self.stopped,
            stopped=self.stopped,
        )


def peek_batch(data: bytes | memoryview) -> tuple[int, int, int]:
    """``(seq, rows, created_unix_ns)`` of a stored, already validated transition batch (no checks)."""
    import pyarrow as pa

    reader = pa.ipc.open_stream(pa.BufferReader(pa.py_buffer(data)))
    meta = reader.schema.metadata or {}
    rows = reader.read_next_batch().num_rows
    return int(meta[b"loco.seq"]), rows, int(meta.get(b"loco.created_unix_ns", b"0"))
