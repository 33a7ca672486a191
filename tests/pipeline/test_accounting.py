"""The recorder's accounting (``pipeline/record/accounting.py``) against plain references: a Python
set for :class:`SeqSet`, hand-counted marks for ``durable``, and the stored batch for ``peek_batch``.
Written to kill the mutants ``make mutate`` found surviving (docs/mutation.md)."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.archive.synthetic import SyntheticCollector
from pipeline.record.accounting import CollectorState, SeqSet, peek_batch


def _ref_gaps(members: set[int], last: int) -> list[tuple[int, int]]:
    """Inclusive ranges of 0..last missing from ``members``, by walking every integer."""
    out: list[tuple[int, int]] = []
    for s in range(last + 1):
        if s in members:
            continue
        if out and out[-1][1] == s - 1:
            out[-1] = (out[-1][0], s)
        else:
            out.append((s, s))
    return out


def _ref_prefix(members: set[int]) -> int:
    n = -1
    while n + 1 in members:
        n += 1
    return n


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 40), max_size=60), st.integers(-1, 45))
def test_seqset_is_a_set_of_ints(seqs: list[int], last: int) -> None:
    """Any order of adds, repeats included: membership, count, max, prefix, the add's return value and
    the gaps equal a Python set's, and the ranges stay sorted, disjoint and merged."""
    s, ref = SeqSet(), set()
    for seq in seqs:
        assert s.add(seq) == (seq not in ref), seq
        ref.add(seq)
        assert s.count == len(ref)
    assert all((k in s) == (k in ref) for k in range(-2, 43))
    assert s.max == (max(ref) if ref else -1)
    assert s.prefix == _ref_prefix(ref)
    assert s.gaps(last) == _ref_gaps(ref, last)
    pairs = list(zip(s._lo, s._hi))
    assert all(lo <= hi for lo, hi in pairs)
    assert all(a[1] + 1 < b[0] for a, b in itertools.pairwise(pairs)), pairs  # disjoint and not adjacent


def test_seqset_edges() -> None:
    s = SeqSet()
    assert s.max == -1 and s.prefix == -1 and s.count == 0 and 0 not in s and s.gaps(-1) == []
    assert s.gaps(0) == [(0, 0)] and s.gaps(2) == [(0, 2)]
    assert s.add(1) and s.prefix == -1 and s.max == 1 and s.gaps(3) == [(0, 0), (2, 3)]
    assert s.add(0) and s.prefix == 1 and s._lo == [0] and s._hi == [1]  # joined to the right
    assert s.add(3) and s.add(5) and s._lo == [0, 3, 5]
    assert s.add(4) and s._lo == [0, 3] and s._hi == [1, 5]  # joins both neighbours
    assert s.add(2) and s._lo == [0] and s._hi == [5] and s.prefix == 5 and s.count == 6
    assert not s.add(3) and s.count == 6
    assert s.gaps(5) == [] and s.gaps(7) == [(6, 7)] and s.gaps(3) == []
    t = SeqSet()
    for seq in (10, 20):
        t.add(seq)
    assert t.gaps(15) == [(0, 9), (11, 15)]  # ranges past `last` are ignored
    assert t.gaps(10) == [(0, 9)]


def test_durable_follows_the_write_tickets() -> None:
    """``durable(ticket)`` pops exactly the marks up to ``ticket`` and keeps the largest prefix seen."""
    state = CollectorState()
    assert state.durable(10) == -1
    state.marks.extend([(1, 0), (2, 3), (4, 2), (7, 9)])
    assert state.durable(0) == -1 and len(state.marks) == 4
    assert state.durable(1) == 0 and len(state.marks) == 3
    assert state.durable(4) == 3 and list(state.marks) == [(7, 9)]  # 2 after 3: the prefix never shrinks
    assert state.durable(6) == 3
    assert state.durable(7) == 9 and not state.marks
    assert state.durable_prefix == 9


def test_last_seq_and_account() -> None:
    state = CollectorState()
    assert state.last_seq == -1
    for seq in (0, 1, 4):
        state.seen.add(seq)
    assert state.last_seq == 4
    state.announced_seq = 6
    assert state.last_seq == 6
    state.stop_last_seq = 8
    assert state.last_seq == 8
    state.received, state.recovered, state.duplicates, state.quarantined, state.transitions = 3, 1, 2, 5, 70
    state.lost = True
    acc = state.account()
    assert acc.gaps == ((2, 3), (5, 8)) and acc.missing == 6 and acc.last_seq == 8
    assert (acc.received, acc.recovered, acc.duplicates, acc.quarantined, acc.transitions) == (3, 1, 2, 5, 70)
    assert acc.lost and not acc.stopped
    state.stopped = True  # a stop event: not lost, whatever liveliness said
    acc = state.account()
    assert acc.stopped and not acc.lost


def test_peek_batch_reads_seq_rows_and_creation_time() -> None:
    gen = SyntheticCollector("r", "c0", envs=3, steps=5)
    for _ in range(3):
        header, payload = gen.next_payload()
        seq, rows, created = peek_batch(payload)
        assert (seq, rows) == (header.seq, 15)
        assert created == header.created_unix_ns and created > 0
        assert peek_batch(memoryview(payload)) == (seq, rows, created)
