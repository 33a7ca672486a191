"""``loco record``: transition batches and events from Zenoh into MCAP segments, with exact accounting.

Subscriptions (all ``zenoh.ext`` where it matters):

* ``loco/<run>/tx/*``: an advanced subscriber with history (a late or restarted recorder fetches up
  to ``--history`` batches from every collector's cache as soon as it detects the publisher) and
  recovery by periodic queries (a gap in Zenoh's sequence numbers is re-requested from the cache, and
  every ``--recovery-period-s`` the cache is asked for anything after the last batch received); a
  sample-miss listener reports what Zenoh could not recover. Gaps that stay open longer than
  ``--replay-after-s`` are asked for again through the collector's own replay queryable
  (``loco/<run>/replay/<collector>``): measured here, Zenoh's history on a restarted recorder
  sometimes returns nothing for a publisher.
* ``loco/<run>/ev/*``: the same for events (start, episode_end, heartbeat, stop, error), with
  heartbeat-based recovery.
* ``loco/<run>/alive/*``: liveliness; a collector whose token disappears without a stop event is
  marked ``lost`` (with the last ``seq`` seen).

Every payload is validated with :func:`schemas.decode` (events: :func:`schemas.decode_event`) and its
header checked against the key it came on. Bad ones are counted, reported on stderr (rate-limited)
and written unchanged to the quarantine channel; the recorder keeps going. Good ones are written as
they came (no re-encoding) through :class:`pipeline.archive.writer.SegmentWriter` on a thread of its
own (compression, CRC and file writes overlap with receiving and validating), chunks flushed at least
every ``--flush-s``, segments rotated by size and age. Zenoh's callback threads only copy the payload
into a bounded queue; the loop that drains it never calls into Zenoh (replay queries go out from a
helper thread), so back-pressure can never close a cycle through Zenoh's threads.

Accounting per collector (``runs/<run>/manifest.json``, a :class:`schemas.RunManifest` rewritten
atomically every ``--manifest-s`` and on exit): batches ``received`` and ``recovered`` (Zenoh does not
say which samples came from a cache, so a batch counts as recovered when it came through the replay
queryable, fills a gap below the highest ``seq`` already seen, or was created before this recorder
subscribed, i.e. it came from the collector's cache as history), ``duplicates`` dropped, ``missing`` /
``gaps`` in ``0..last_seq``, ``quarantined`` payloads, ``transitions`` (rows), ``lost`` and ``stopped``.

Restart: a recorder started on a run directory that already holds segments reads them first (finished
or not; an unfinished one is read up to its last complete chunk) to rebuild the accounting, then
opens the next segment; history from the collectors' caches (and their replay queryables) fills what
the killed recorder missed, within the caches' depth (``loco collect --cache-depth``, 256 batches).

It stops on SIGINT / SIGTERM, after ``--seconds``, or with ``--until-collectors-stop N`` once N
collectors have sent stop (or have been lost for ``--lost-grace-s``) and no stopped collector has
missing batches (waiting at most ``--stop-grace-s`` for late ones); and after a write error (disk
full: exit code 1, ``"exit": "write_error"``). The last stdout line is a JSON summary.

Confirmation: to a collector that sent stop and whose batches ``0..last_seq`` are all here, the recorder
puts ``loco/<run>/ack/<collector>`` (every 0.5 s while its token is up). A stopped collector keeps its
session, cache and replay queryable up until it gets one (at most ``loco collect --linger-s``), so gaps
that are still open at the stop (a link cut near the end) can be filled; with
``--until-collectors-stop`` the recorder, once done, waits up to ``--ack-wait-s`` for the confirmed
collectors to leave.

Example::

    loco record --run-id demo --out runs --until-collectors-stop 3
"""

from __future__ import annotations

import bisect
import contextlib
import json
import os
import queue
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from pipeline.archive.errors import ArchiveWriteError
from pipeline.bus import BusConfig, ack_key, alive_key, collector_of, ev_key, open_session, replay_key, tx_key
from pipeline.cliutil import entry_point, parse, stop_on_signals
from pipeline.errors import UserError
from pipeline.provenance import git_rev, to_jsonable
from schemas import ID_PATTERN, CollectorAccount, RunManifest, SchemaError, decode, decode_event

_FAR = 1 << 62


@dataclass(frozen=True)
class RecordConfig:
    """Record a run's transition batches and events from Zenoh into MCAP segments."""

    run_id: str = "dev"
    """Run to record (subscribes to ``loco/<run_id>/...``)."""
    out: Path = Path("runs")
    """Parent directory; segments and manifest.json go to ``<out>/<run_id>/``."""
    history: int = 256
    """Batches to fetch from each collector's cache when it is (re)discovered (late join / restart)."""
    compression: Literal["zstd", "lz4", "none"] = "lz4"
    """MCAP chunk compression."""
    chunk_mb: float = 4.0
    """Uncompressed chunk size (MiB)."""
    segment_mb: float = 256.0
    """Rotate to a new segment at this size (MiB)."""
    segment_s: float = 600.0
    """Rotate to a new segment at this age (s)."""
    flush_s: float = 1.0
    """Flush the open chunk at least this often (s): what a killed recorder can lose from disk."""
    manifest_s: float = 1.0
    """Rewrite manifest.json this often (s)."""
    queue_size: int = 64
    """Messages buffered between Zenoh's callbacks and validation before Zenoh is back-pressured."""
    write_queue: int = 8
    """Validated messages buffered before the MCAP writer thread."""
    until_collectors_stop: int | None = None
    """Exit once this many collectors sent stop (or were lost) and nothing they published is missing."""
    recovery_period_s: float = 1.0
    """Zenoh recovery: query each collector's cache this often (s) for batches after the last received."""
    replay_after_s: float = 1.0
    """Ask a collector to re-send (``loco/<run>/replay/<collector>``) batches missing this long (s)."""
    lost_grace_s: float = 10.0
    """With --until-collectors-stop: a lost collector counts as finished only after this long (s)
    without its liveliness token (a collector cut off by a network partition comes back)."""
    stop_grace_s: float = 10.0
    """With --until-collectors-stop: how long to wait for missing batches after the last stop (s)."""
    ack_wait_s: float = 2.0
    """With --until-collectors-stop, once done: keep confirming (``loco/<run>/ack/<collector>``) to the
    stopped collectors until they have left (liveliness token gone), at most this long (s)."""
    seconds: float | None = None
    """Exit after this long (s)."""
    attach_mjcf: bool = True
    """Attach the Go1 MJCF to every segment."""
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)


# ------------------------------------------------------------------------------------ accounting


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
class _Collector:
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
    start: dict[str, Any] | None = None
    heartbeat: dict[str, Any] | None = None
    gap_since: float | None = None
    lost_since: float | None = None
    replay_at: float = 0.0
    replayed: int = 0
    ack_at: float = 0.0
    acks: int = 0

    @property
    def last_seq(self) -> int:
        return max(self.seen.max, self.stop_last_seq)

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


# -------------------------------------------------------------------------------------- recorder


class _Items:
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


class _WriteStage:
    """Runs the :class:`SegmentWriter` calls on a thread of their own, in submission order.

    Compression, CRCs and file writes release the GIL, so writing overlaps with receiving and
    validating the next batches. A write error stops the stage; :attr:`error` holds it and
    :meth:`submit` raises it.
    """

    def __init__(self, writer: Any, size: int) -> None:
        self.writer = writer
        self.queue: queue.Queue[tuple[str, tuple[Any, ...]] | None] = queue.Queue(maxsize=max(1, size))
        self.error: BaseException | None = None
        self.first_batch: float | None = None
        self.last_batch: float | None = None
        self.thread = threading.Thread(target=self._loop, name="mcap-writer", daemon=True)
        self.thread.start()

    def submit(self, method: str, *args: Any) -> None:
        """Queue ``writer.<method>(*args)`` (blocks while the stage is full)."""
        while True:
            if self.error is not None:
                raise self.error
            try:
                self.queue.put((method, args), timeout=0.1)
                return
            except queue.Full:
                continue

    def _loop(self) -> None:
        while True:
            op = self.queue.get()
            if op is None:
                return
            method, args = op
            try:
                getattr(self.writer, method)(*args)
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


class Recorder:
    """The recorder's state and loop (see the module docstring). ``run()`` returns the summary."""

    def __init__(self, cfg: RecordConfig, stop: threading.Event | None = None) -> None:
        if not ID_PATTERN.fullmatch(cfg.run_id):
            raise UserError(f"--run-id {cfg.run_id!r} must match {ID_PATTERN.pattern}")
        if cfg.history < 0 or cfg.queue_size < 1 or cfg.flush_s <= 0 or cfg.manifest_s <= 0:
            raise UserError("--history must be >= 0, --queue-size >= 1, --flush-s and --manifest-s > 0")
        if (cfg.recovery_period_s <= 0 or cfg.replay_after_s <= 0 or cfg.write_queue < 1 or cfg.lost_grace_s < 0
                or cfg.ack_wait_s < 0):
            raise UserError("--recovery-period-s, --replay-after-s must be > 0, --write-queue >= 1, "
                            "--lost-grace-s and --ack-wait-s >= 0")
        if cfg.until_collectors_stop is not None and cfg.until_collectors_stop < 1:
            raise UserError("--until-collectors-stop must be >= 1")
        self.cfg = cfg
        self.stop = stop or threading.Event()
        self.run_dir = Path(cfg.out) / cfg.run_id
        self.collectors: dict[str, _Collector] = {}
        self.unattributed_quarantine = 0
        self.zenoh_missed = 0
        self.errors: list[str] = []
        self.event_digests: set[int] = set()
        self.created_unix_ns = time.time_ns()
        self.restored_batches = 0
        self.run_info: dict[str, Any] = {}
        self.bytes_written = 0
        self.batches_written = 0
        self._last_report = 0.0
        self._suppressed = 0
        self._items = _Items(cfg.queue_size)
        self._replays: queue.Queue[tuple[str, str, Any] | None] = queue.Queue()  # ("get"|"put", key, arg)
        self.subscribed_ns = _FAR
        self.exit_reason = "signal"
        self.manifest_error: OSError | None = None

    # ------------------------------------------------------------------ helpers
    def _collector(self, collector_id: str) -> _Collector:
        state = self.collectors.get(collector_id)
        if state is None:
            state = self.collectors[collector_id] = _Collector()
        return state

    def _error(self, line: str) -> None:
        """Report on stderr (at most ~5 lines/s, then a count of the suppressed) and keep the first 100."""
        if len(self.errors) < 100:
            self.errors.append(line[:300])
        now = time.monotonic()
        if now - self._last_report >= 0.2:
            if self._suppressed:
                print(f"loco record: ({self._suppressed} similar messages suppressed)", file=sys.stderr)
                self._suppressed = 0
            print(f"loco record: {line[:300]}", file=sys.stderr, flush=True)
            self._last_report = now
        else:
            self._suppressed += 1

    # ------------------------------------------------------------------ restart
    def restore(self) -> None:
        """Rebuild the accounting from segments already in the run directory (a restarted recorder)."""
        from pipeline.archive import layout
        from pipeline.archive.reader import open_run

        manifest_path = self.run_dir / "manifest.json"
        old: RunManifest | None = None
        if manifest_path.is_file():
            try:
                old = RunManifest.from_json(manifest_path.read_text())
                self.created_unix_ns = old.created_unix_ns
            except (SchemaError, OSError, UnicodeDecodeError) as err:
                self._error(f"ignoring unreadable {manifest_path}: {err}")
        if not any(self.run_dir.glob(f"{self.cfg.run_id}-*.mcap")):
            return
        run = open_run(self.run_dir, strict=False)
        for _, info, message in run.iter_raw():
            if info.kind == "tx" and info.collector_id:
                try:
                    seq, rows, _ = peek_batch(message.data)
                except Exception:
                    continue
                state = self._collector(info.collector_id)
                if state.seen.add(seq):
                    state.received += 1
                    state.transitions += rows
                    self.restored_batches += 1
            elif info.kind == "ev" and info.collector_id:
                data = bytes(message.data)
                self.event_digests.add(hash(data))
                try:
                    self._apply_event(info.collector_id, decode_event(data))
                except SchemaError:
                    continue
            elif info.kind == "quarantine":
                try:
                    q = layout.decode_quarantine(message.data)
                except ValueError:
                    continue
                cid = q.collector_id
                if cid and ID_PATTERN.fullmatch(cid):
                    self._collector(cid).quarantined += 1
                else:
                    self.unattributed_quarantine += 1
        for report in run.reports.values():
            if report.error:
                self._error(f"restored from damaged segment: {report.summary_line()}")
        if old is not None:  # keep the received / recovered split of the earlier recorder where it fits
            for cid, acct in old.collectors.items():
                state = self.collectors.get(cid)
                if state is not None:
                    moved = min(acct.recovered, state.received)
                    state.recovered += moved
                    state.received -= moved
                    state.duplicates += acct.duplicates

    # ------------------------------------------------------------------ handlers
    def _on_tx(self, key: str, payload: bytes, recv_ns: int, replayed: bool = False) -> None:
        collector_id = collector_of(key)
        known = ID_PATTERN.fullmatch(collector_id) is not None
        try:
            header, batch = decode(payload)
            if header.run_id != self.cfg.run_id or header.collector_id != collector_id:
                raise SchemaError(
                    f"header says run {header.run_id!r} collector {header.collector_id!r}, key is {key}"
                )
        except SchemaError as err:
            self._quarantine(key, payload, str(err), recv_ns, collector_id if known else None)
            return
        state = self._collector(collector_id)
        seq = header.seq
        if seq in state.seen:
            state.duplicates += 1
            return
        recovered = replayed or seq < state.seen.max or header.created_unix_ns < self.subscribed_ns
        self.stage.submit("write_batch", collector_id, seq, payload, recv_ns, header.created_unix_ns)
        state.seen.add(seq)
        state.transitions += batch.num_rows
        if recovered:
            state.recovered += 1
        else:
            state.received += 1
        self.bytes_written += len(payload)
        self.batches_written += 1

    def _quarantine(self, key: str, payload: bytes, reason: str, recv_ns: int, collector_id: str | None) -> None:
        self.stage.submit("write_quarantine", key, payload, reason, recv_ns)
        if collector_id is not None:
            self._collector(collector_id).quarantined += 1
        else:
            self.unattributed_quarantine += 1
        self._error(f"quarantined {len(payload)} bytes from {key}: {reason}")

    def _on_ev(self, key: str, payload: bytes, recv_ns: int) -> None:
        collector_id = collector_of(key)
        known = ID_PATTERN.fullmatch(collector_id) is not None
        try:
            event = decode_event(payload)
            if event.run_id != self.cfg.run_id or event.collector_id != collector_id:
                raise SchemaError(f"event says run {event.run_id!r} collector {event.collector_id!r}, key is {key}")
        except SchemaError as err:
            self._quarantine(key, payload, str(err), recv_ns, collector_id if known else None)
            return
        digest = hash(payload)
        if digest in self.event_digests:  # the same event again (history after a restart)
            return
        self.event_digests.add(digest)
        self.stage.submit("write_event", collector_id, payload, recv_ns)
        self._apply_event(collector_id, event)

    def _apply_event(self, collector_id: str, event: Any) -> None:
        state = self._collector(collector_id)
        if event.kind == "start":
            state.start = dict(event.data)
            for name in ("ctrl_dt", "sim_dt", "obs_dim", "obs_extras"):
                if name in event.data and name not in self.run_info:
                    self.run_info[name] = event.data[name]
        elif event.kind == "stop":
            state.stopped = True
            state.lost = False
            state.stop_last_seq = max(state.stop_last_seq, int(event.data["last_seq"]))
            state.stop_transitions = int(event.data["transitions"])
        elif event.kind == "heartbeat":
            state.heartbeat = dict(event.data)
        elif event.kind == "error":
            self._error(f"collector {collector_id} reported: {event.data.get('message', event.data)}")

    def _on_alive(self, key: str, alive: bool) -> None:
        collector_id = collector_of(key)
        if not ID_PATTERN.fullmatch(collector_id):
            return
        state = self._collector(collector_id)
        state.alive = alive
        if alive:
            if state.lost:
                self._error(f"collector {collector_id} is back (liveliness token again)")
            state.lost = False
            state.lost_since = None
        elif not state.stopped:
            state.lost = True
            state.lost_since = time.monotonic()
            self._error(f"collector {collector_id} lost (liveliness gone, no stop event), last seq {state.last_seq}")

    def _on_miss(self, source: str, count: int) -> None:
        self.zenoh_missed += count
        self._error(f"zenoh reports {count} sample(s) from {source} missed and not recoverable")

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "tx":
            self._on_tx(item[1], item[2], item[3])
        elif kind == "replay":
            self._on_tx(item[1], item[2], item[3], replayed=True)
        elif kind == "ev":
            self._on_ev(item[1], item[2], item[3])
        elif kind == "alive":
            self._on_alive(item[1], item[2])
        elif kind == "miss":
            self._on_miss(item[1], item[2])
        elif kind == "note":
            self._error(item[1])

    # ------------------------------------------------------------------ gap filling
    def _request_replays(self, now: float) -> None:
        """Ask collectors to re-send batches missing for longer than ``--replay-after-s``.

        Zenoh's history and recovery fill nearly every gap by themselves; this covers the rest (e.g. a
        history query that raced the routes of a restarted recorder). One query per collector at a
        time, for its first gap (at most 1024 batches), repeated every ``--replay-after-s`` while the
        gap stays open and the collector is not lost. The queries go out from another thread: this
        loop never calls into Zenoh, since Zenoh's threads may be waiting on it (back-pressure).
        """
        for collector_id, state in self.collectors.items():
            gaps = state.seen.gaps(state.last_seq) if state.seen.count or state.stopped else []
            if not gaps or state.lost:
                state.gap_since = None
                continue
            if state.gap_since is None:
                state.gap_since = now
            if now - state.gap_since < self.cfg.replay_after_s or now < state.replay_at:
                continue
            state.replay_at = now + self.cfg.replay_after_s
            first, last = gaps[0][0], min(gaps[0][1], gaps[0][0] + 1023)
            selector = f"{replay_key(self.cfg.run_id, collector_id)}?first={first};last={last}"
            self._replays.put(("get", selector, tx_key(self.cfg.run_id, collector_id)))
            state.replayed += 1

    def _complete(self, state: _Collector) -> bool:
        """The collector sent stop and every batch up to its last seq is here."""
        return state.stopped and not state.seen.gaps(state.last_seq)

    def _send_acks(self, now: float, force: bool = False) -> None:
        """Confirm to each complete stopped collector that it may go (``loco/<run>/ack/<collector>``).

        Repeated every 0.5 s (it is a best-effort put): the collector lingers, its cache and replay
        queryable still up, until one arrives or its ``--linger-s`` runs out.
        """
        for collector_id, state in self.collectors.items():
            if not self._complete(state) or not state.alive or (now < state.ack_at and not force):
                continue
            state.ack_at = now + 0.5
            state.acks += 1
            payload = json.dumps({"last_seq": state.last_seq}).encode()
            self._replays.put(("put", ack_key(self.cfg.run_id, collector_id), payload))

    def _replay_loop(self, session: Any) -> None:
        """Send the replay queries queued by :meth:`_request_replays` (replies join the item queue) and
        the acks queued by :meth:`_send_acks` (``CongestionControl.DROP``: this thread never blocks)."""
        import zenoh

        put = self._items.put
        while True:
            request = self._replays.get()
            if request is None:
                return
            verb, selector, arg = request
            if verb == "put":
                try:
                    session.put(selector, arg, congestion_control=zenoh.CongestionControl.DROP)
                except Exception as err:
                    put(("note", f"ack on {selector} failed: {err}"))
                continue
            key = arg

            def on_reply(reply: Any, key: str = key) -> None:
                sample = reply.ok
                if sample is not None:
                    put(("replay", key, sample.payload.to_bytes(), time.time_ns()))

            try:
                session.get(selector, on_reply, consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0)
            except Exception as err:
                put(("note", f"replay query {selector} failed: {err}"))

    # ------------------------------------------------------------------ manifest
    def segments(self) -> tuple[str, ...]:
        from pipeline.archive import layout

        found = []
        for path in self.run_dir.glob(f"{self.cfg.run_id}-*.mcap"):
            parsed = layout.parse_segment_name(path.name)
            if parsed and parsed[0] == self.cfg.run_id:
                found.append((parsed[1], path.name))
        return tuple(name for _, name in sorted(found))

    def manifest(self, finished: bool) -> RunManifest:
        info = self.run_info
        errors = list(self.errors)
        if self.unattributed_quarantine:
            errors.append(f"{self.unattributed_quarantine} quarantined payload(s) on keys that name no valid collector")
        if self.zenoh_missed:
            errors.append(f"zenoh reported {self.zenoh_missed} unrecoverable sample miss(es)")
        return RunManifest(
            run_id=self.cfg.run_id,
            created_unix_ns=self.created_unix_ns,
            git_rev=git_rev(),
            ctrl_dt=float(info.get("ctrl_dt", 0.02)),
            sim_dt=float(info.get("sim_dt", 0.005)),
            obs_dim=int(info.get("obs_dim", 42)),
            obs_extras=tuple(info.get("obs_extras", ())),
            config={
                "recorder": to_jsonable(asdict(self.cfg)),
                "collectors": {cid: s.start for cid, s in sorted(self.collectors.items()) if s.start is not None},
            },
            collectors={cid: s.account() for cid, s in sorted(self.collectors.items())},
            segments=self.segments(),
            finished=finished,
            errors=tuple(errors),
        )

    def write_manifest(self, finished: bool = False) -> RunManifest:
        """Write ``manifest.json`` atomically (tmp file + rename); returns it (written or not).

        An ``OSError`` (disk full, ...) is reported and remembered in :attr:`manifest_error`, not raised:
        the recorder then stops like after any write error.
        """
        manifest = self.manifest(finished)
        path = self.run_dir / "manifest.json"
        tmp = path.with_name(f".manifest.json.{os.getpid()}.tmp")
        try:
            tmp.write_text(manifest.to_json())
            os.replace(tmp, path)
        except OSError as err:
            with contextlib.suppress(OSError):
                tmp.unlink()
            if self.manifest_error is None:
                self._error(f"cannot write {path}: {err}")
            self.manifest_error = err
        return manifest

    # ------------------------------------------------------------------ stop condition
    def _done_waiting(self, since: list[float | None]) -> bool:
        """True once --until-collectors-stop is satisfied (or its grace time ran out)."""
        n = self.cfg.until_collectors_stop
        if n is None:
            return False
        now = time.monotonic()
        lost_for = self.cfg.lost_grace_s
        finished = [s for s in self.collectors.values() if s.stopped or (
            s.lost and s.lost_since is not None and now - s.lost_since >= lost_for)]
        if len(finished) < n:
            since[0] = None
            return False
        complete = all(self._complete(s) for s in self.collectors.values() if s.stopped)
        if complete:
            self.exit_reason = "collectors_stopped"
            return True
        if since[0] is None:
            since[0] = time.monotonic()
        if time.monotonic() - since[0] >= self.cfg.stop_grace_s:
            self.exit_reason = "collectors_stopped_incomplete"
            self._error(f"gave up waiting for missing batches after {self.cfg.stop_grace_s} s")
            return True
        return False

    # ------------------------------------------------------------------ main loop
    def run(self) -> dict[str, Any]:
        import zenoh
        from zenoh import ext

        from pipeline.archive.writer import SegmentWriter, WriterConfig

        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.restore()
        writer = SegmentWriter(
            self.run_dir, cfg.run_id,
            WriterConfig(
                compression=cfg.compression, chunk_size=int(cfg.chunk_mb * 2**20),
                rotate_bytes=int(cfg.segment_mb * 2**20), rotate_s=cfg.segment_s, flush_interval_s=cfg.flush_s,
                attach_mjcf=cfg.attach_mjcf,
            ),
            run_config=to_jsonable(asdict(cfg)),
        )
        self.stage = _WriteStage(writer, cfg.write_queue)
        items = self._items
        put = items.put

        def on_tx(sample: zenoh.Sample) -> None:
            put(("tx", str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

        def on_ev(sample: zenoh.Sample) -> None:
            put(("ev", str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

        def on_alive(sample: zenoh.Sample) -> None:
            put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        def on_miss(miss: Any) -> None:
            put(("miss", str(miss.source), int(miss.nb)))

        session = open_session(cfg.bus)
        declared: list[Any] = []
        started = time.perf_counter()
        deadline = None if cfg.seconds is None else time.monotonic() + cfg.seconds
        grace: list[float | None] = [None]
        leave_by: float | None = None  # once --until-collectors-stop is met: until the acked have left
        try:
            self.subscribed_ns = time.time_ns()
            history = ext.HistoryConfig(detect_late_publishers=True, max_samples=max(cfg.history, 1))
            recovery = ext.RecoveryConfig(heartbeat=None, periodic_queries=timedelta(seconds=cfg.recovery_period_s))
            tx_sub = ext.declare_advanced_subscriber(
                session, tx_key(cfg.run_id), on_tx, history=history, recovery=recovery, subscriber_detection=True
            )
            declared.append(tx_sub)
            declared.append(tx_sub.sample_miss_listener(on_miss))
            ev_sub = ext.declare_advanced_subscriber(
                session, ev_key(cfg.run_id), on_ev,
                history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1024),
                recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None), subscriber_detection=True,
            )
            declared.append(ev_sub)
            declared.append(ev_sub.sample_miss_listener(on_miss))
            declared.append(session.liveliness().declare_subscriber(alive_key(cfg.run_id), on_alive, history=True))
            replayer = threading.Thread(target=self._replay_loop, args=(session,), name="replay", daemon=True)
            replayer.start()
            print(json.dumps({"recorder": "up", "run_id": cfg.run_id, "dir": str(self.run_dir),
                              "restored_batches": self.restored_batches}), flush=True)
            next_manifest = next_flush = next_replay = 0.0
            while True:
                try:
                    item = items.queue.get(timeout=0.05)
                except queue.Empty:
                    item = None
                now = time.monotonic()
                try:
                    if item is not None:
                        self._handle(item)
                        for _ in range(256):  # drain what is there before the periodic work
                            try:
                                self._handle(items.queue.get_nowait())
                            except queue.Empty:
                                break
                    now = time.monotonic()
                    if now >= next_flush:
                        next_flush = now + min(0.1, cfg.flush_s / 4)
                        self.stage.submit("maybe_flush")
                except Exception as err:  # submit() re-raises the writer thread's error
                    if self.stage.error is None and not isinstance(err, OSError | ArchiveWriteError):
                        raise
                    if self.stage.error is None:  # a write error seen here before the writer thread said so
                        self.stage.error = err
                if self.stage.error is not None:
                    self.exit_reason = "write_error"
                    self._error(f"writing stopped: {self.stage.error}")
                    break
                if now >= next_manifest:
                    self.write_manifest()
                    next_manifest = now + cfg.manifest_s
                    if self.manifest_error is not None:
                        self.exit_reason = "write_error"
                        break
                if self.stop.is_set():
                    self.exit_reason = "signal"
                    break
                if deadline is not None and now >= deadline:
                    self.exit_reason = "seconds"
                    break
                if now >= next_replay:
                    self._request_replays(now)
                    self._send_acks(now)
                    next_replay = now + 0.25
                if leave_by is None and self._done_waiting(grace):
                    if self.exit_reason != "collectors_stopped" or cfg.ack_wait_s <= 0:
                        break
                    leave_by = now + cfg.ack_wait_s
                    self._send_acks(now, force=True)
                if leave_by is not None and (now >= leave_by or not any(
                        s.alive for s in self.collectors.values() if self._complete(s))):
                    break
        finally:
            items.closing.set()
            self._replays.put(None)
            for entity in reversed(declared):
                with contextlib.suppress(Exception):
                    entity.undeclare()
            session.close()
            while self.stage.error is None:  # what was already handed over is written too
                try:
                    self._handle(items.queue.get_nowait())
                except queue.Empty:
                    break
                except Exception as err:
                    if self.stage.error is None and not isinstance(err, OSError | ArchiveWriteError):
                        raise
                    if self.stage.error is None:
                        self.stage.error = err
                    break
            try:
                self.stage.close()
            except Exception as err:  # finishing the open segment failed (disk full, ...)
                self.stage.error = err
                self._error(f"finishing the segment failed: {err}")
            if self.stage.error is not None:
                self.exit_reason = "write_error"
            manifest = self.write_manifest(finished=self.stage.error is None and self.manifest_error is None)
            if self.manifest_error is not None:
                self.exit_reason = "write_error"
        return self.summary(manifest, time.perf_counter() - started)

    def summary(self, manifest: RunManifest, seconds: float) -> dict[str, Any]:
        accounts = manifest.collectors.values()
        first, last = self.stage.first_batch, self.stage.last_batch
        span = last - first if first is not None and last is not None else 0.0
        transitions = sum(a.transitions for a in accounts)
        return {
            "run_id": self.cfg.run_id,
            "dir": str(self.run_dir),
            "exit": self.exit_reason,
            "segments": len(manifest.segments),
            "collectors": len(manifest.collectors),
            "batches": sum(a.received + a.recovered for a in accounts),
            "transitions": transitions,
            "received": sum(a.received for a in accounts),
            "recovered": sum(a.recovered for a in accounts),
            "duplicates": sum(a.duplicates for a in accounts),
            "missing": sum(a.missing for a in accounts),
            "quarantined": sum(a.quarantined for a in accounts) + self.unattributed_quarantine,
            "lost": sorted(cid for cid, a in manifest.collectors.items() if a.lost),
            "stopped": sorted(cid for cid, a in manifest.collectors.items() if a.stopped),
            "restored_batches": self.restored_batches,
            "zenoh_missed": self.zenoh_missed,
            "replay_queries": sum(s.replayed for s in self.collectors.values()),
            "acks": sum(s.acks for s in self.collectors.values()),
            "seconds": round(seconds, 3),
            "write_span_s": round(span, 3),
            "batches_written": self.batches_written,
            "bytes_written": self.bytes_written,
            "per_collector": {cid: a.to_dict() for cid, a in manifest.collectors.items()},
        }


@entry_point("loco record")
def main(argv: list[str]) -> int:
    """``loco record``: prints a JSON line when subscribed and a JSON summary when done."""
    cfg = parse(RecordConfig, argv, "loco record", description=__doc__.split("\n\n")[0])
    summary = Recorder(cfg, stop_on_signals()).run()
    print(json.dumps(summary), flush=True)
    return 1 if summary["exit"] == "write_error" else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
