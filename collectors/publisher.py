"""The Zenoh side of a collector: batches, events and liveliness, published off the sim thread.

* Transition batches go to ``loco/<run>/tx/<collector>`` through a ``zenoh.ext`` advanced publisher:
  reliable, ``CongestionControl.BLOCK``, a cache of the last ``cache_depth`` batches (a late or
  restarted recorder fetches them as history), sample-miss detection (Zenoh sequence numbers: the
  recorder notices gaps and re-requests them from the cache, and queries it periodically for a lost
  tail; no heartbeat by default, see :attr:`PublishConfig.tx_heartbeat_s`), and publisher detection
  (a recorder discovers the publisher and queries its cache as soon as it appears). Cache replies use
  ``CongestionControl.DROP``: they are sent from Zenoh's receive task, which must never block.
* Events (start, episode_end, heartbeat, stop, error) go to ``loco/<run>/ev/<collector>`` through
  another advanced publisher with its own cache and a miss heartbeat, so a late recorder also gets
  the stop event.
* A liveliness token ``loco/<run>/alive/<collector>`` lives as long as the session.
* A subscriber on ``loco/<run>/ack/<collector>`` takes the recorder's confirmation that it holds the stop
  event and every batch (:meth:`CollectorBus.wait_acked`: a stopped collector lingers until then).
* A queryable ``loco/<run>/replay/<collector>?first=A;last=B`` re-sends the batches with ``A <= seq <= B``
  still in a ring of the last ``cache_depth`` batches: the recorder's fallback for gaps that Zenoh's
  history and recovery did not fill (seen when a recorder restarts while routes are still settling).

The sim thread calls :meth:`CollectorBus.submit` with filled columns; a background thread assigns
``seq`` (0, 1, 2, ... strictly increasing), builds and encodes the batch and publishes it. The queue
between them is bounded, so a slow network blocks the sim instead of growing memory.
"""

from __future__ import annotations

import collections
import contextlib
import json
import queue
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from zenoh import ext

from pipeline.bus import ack_key, alive_key, ev_key, replay_key, tx_key
from schemas import FIELDS, BatchHeader, Event, SchemaError, build_batch, encode, encode_event

ARROW_ENCODING = "application/vnd.apache.arrow.stream"
MAX_REPLAY = 1024
"""Most batches sent back for one replay query."""
EVENT_ENCODING = "application/json"


@dataclass(frozen=True)
class PublishConfig:
    """How the collector publishes (all counts are messages)."""

    cache_depth: int = 256
    """Batches kept in the publisher's cache for late / restarted recorders."""
    event_cache_depth: int = 1024
    """Events kept in the event publisher's cache."""
    queue_size: int = 8
    """Batches waiting between the sim thread and the publish thread before the sim blocks."""
    event_heartbeat_s: float = 0.5
    """Period of Zenoh's sample-miss heartbeat on the event publisher (a recorder notices a lost stop)."""
    tx_heartbeat_s: float | None = None
    """Heartbeat on the batch publisher; off by default: with multi-MB (fragmented) BLOCK batches it
    stalled whole links until their lease expired (measured: 1 in ~3 bench runs, 0 in 15 without).
    Batches still carry Zenoh sequence numbers; the recorder recovers with periodic queries."""
    flow_control: bool = True
    """Never run more than ``cache_depth`` batches ahead of what a recorder confirmed durable (its
    ``have`` / final acks): before publishing a batch that would push an unconfirmed one out of the
    replay ring, the publish thread waits, the queue fills and the sim pauses. A recorder that stops
    writing (full disk) then stops the run instead of losing it; what is unconfirmed stays in the ring
    (and at exit goes to the spool). ``--no-flow-control``: publish on, spooling what falls out of the
    ring (the behaviour before flow control). Batches published with :meth:`CollectorBus.put_encoded`
    (benchmarks, replays of a file) are not held back."""
    stall_s: float = 30.0
    """A collector paused by flow control this long without the recorder confirming anything more
    stops (reason ``stalled``): the batches it simulated but could not publish get no seq
    (``unpublished_rows`` in its summary), the unconfirmed ring goes to its spool."""


@dataclass
class PublishStats:
    """What the publish thread has sent so far (read from other threads; ints are atomic)."""

    batches: int = 0
    transitions: int = 0
    last_seq: int = -1
    dropped_rows: int = 0
    unpublished_rows: int = 0
    """Rows simulated but never published (no seq): held back by flow control when the collector stopped."""
    paused_s: float = 0.0
    """Time the publish thread waited for the recorder's confirmation (flow control)."""
    pauses: int = 0
    encode_s: float = 0.0
    put_s: float = 0.0


def _finite_rows(columns: dict[str, np.ndarray]) -> np.ndarray:
    """Mask of rows whose float columns are all finite, Shape (n,)."""
    n = len(columns["env_id"])
    ok = np.ones(n, dtype=bool)
    for field in FIELDS:
        if field.is_float:
            values = columns[field.name].reshape(n, -1)
            if values.shape[1]:
                ok &= np.isfinite(values).all(axis=1)
    return ok


class CollectorBus:
    """Publishers, liveliness token and the background publish thread of one collector.

    Args:
        session: an open Zenoh session (closed by the caller after :meth:`close`).
        run_id: run id.
        collector_id: this collector's id.
        obs_dim: observation width (header field).
        policy_id: policy name (header field).
        reward_terms: reward term names (header field).
        cfg: cache and queue sizes.
    """

    def __init__(
        self,
        session: zenoh.Session,
        run_id: str,
        collector_id: str,
        obs_dim: int,
        policy_id: str,
        reward_terms: tuple[str, ...],
        cfg: PublishConfig = PublishConfig(),
    ) -> None:
        self.session = session
        self.run_id = run_id
        self.collector_id = collector_id
        self.obs_dim = obs_dim
        self.policy_id = policy_id
        self.reward_terms = tuple(reward_terms)
        self.cfg = cfg
        self.stats = PublishStats()
        self.error: BaseException | None = None
        block = zenoh.CongestionControl.BLOCK
        # Cache replies are sent from Zenoh's receive task: with BLOCK they can wait for the queue that
        # our own BLOCK puts fill, and the link stalls until its lease expires (measured). DROP keeps
        # the receive task free; what a dropped reply loses, recovery or the replay queryable refetches.
        replies = ext.RepliesConfig(congestion_control=zenoh.CongestionControl.DROP)
        self._tx = ext.declare_advanced_publisher(
            session,
            tx_key(run_id, collector_id),
            encoding=ARROW_ENCODING,
            congestion_control=block,
            reliability=zenoh.Reliability.RELIABLE,
            cache=ext.CacheConfig(cfg.cache_depth, replies_config=replies),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=cfg.tx_heartbeat_s, sporadic_heartbeat=None),
            publisher_detection=True,
        )
        self._ev = ext.declare_advanced_publisher(
            session,
            ev_key(run_id, collector_id),
            encoding=EVENT_ENCODING,
            congestion_control=block,
            reliability=zenoh.Reliability.RELIABLE,
            cache=ext.CacheConfig(
                cfg.event_cache_depth, replies_config=replies
            ),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=cfg.event_heartbeat_s, sporadic_heartbeat=None),
            publisher_detection=True,
        )
        self._token = session.liveliness().declare_token(alive_key(run_id, collector_id))
        self._ring: collections.deque[tuple[int, bytes]] = collections.deque(maxlen=max(1, cfg.cache_depth))
        self._ring_lock = threading.Lock()
        self._replay_key = replay_key(run_id, collector_id)
        self._queries: queue.Queue[Any] = queue.Queue()
        self._replayer = threading.Thread(target=self._replay_loop, name=f"replay-{collector_id}", daemon=True)
        self._replayer.start()
        self._queryable = session.declare_queryable(self._replay_key, self._queries.put)
        self.acked_seq: int | None = None
        """Highest ``last_seq`` a recorder confirmed (``loco/<run>/ack/<collector>``); None before any."""
        self.have_seq = -1
        """Highest seq up to which a recorder says it holds every batch (its progress acks while running)."""
        self.on_evict: Any = None
        """Called with ``(seq, payload)`` for a batch pushed out of the replay ring that no recorder has
        confirmed (the collector's spool keeps it)."""
        self._acked = threading.Event()
        self._room = threading.Event()
        self._count_lock = threading.Lock()
        """Set when a confirmation arrives (or the collector gives up): wakes a paused publish thread."""
        self._abandon = threading.Event()
        self.stalled = False
        """Flow control paused the collector for ``stall_s`` without a new confirmation: it gave up."""
        self.paused = False
        """The publish thread is waiting for the recorder's confirmation right now."""
        self.cancel: Any = None
        """Optional ``() -> bool``, asked while the sim waits for queue space: True gives up publishing
        (SIGINT, the collector's deadline); see :meth:`abandon`."""
        self._ack_sub = session.declare_subscriber(ack_key(run_id, collector_id), self._on_ack)
        # batches (column dicts) and encoded events, in submission order: only the publish thread puts
        self._queue: queue.Queue[dict[str, np.ndarray] | bytes | None] = queue.Queue(maxsize=max(1, cfg.queue_size))
        self._flushing = False
        self._thread = threading.Thread(target=self._publish_loop, name=f"publish-{collector_id}", daemon=True)
        self._thread.start()
        self._closed = False
        self.lifecycle: list[bytes] = []
        """Encoded start and stop events, for the spool."""

    # ------------------------------------------------------------------ batches
    def submit(self, columns: dict[str, np.ndarray]) -> bool:
        """Queue one batch of columns for publishing (blocks while the queue is full: flow control
        pauses the sim here). False when publishing was given up (:meth:`abandon`, a stall, or
        :attr:`cancel` said so while waiting): the batch is not published and gets no seq.

        Raises:
            RuntimeError: the publish thread failed earlier (its error is chained).
        """
        ok = not self._abandon.is_set() and self._enqueue(columns)
        if not ok:
            self._count_unpublished(len(columns["env_id"]))
        return ok

    def _count_unpublished(self, rows: int) -> None:
        with self._count_lock:  # the sim thread and the publish thread both drop batches
            self.stats.unpublished_rows += rows

    def _enqueue(self, item: dict[str, np.ndarray] | bytes) -> bool:
        if self.error is not None:
            raise RuntimeError(f"publishing failed: {self.error}") from self.error
        while True:
            try:
                self._queue.put(item, timeout=0.5)
                return True
            except queue.Full:
                if not self._thread.is_alive():
                    raise RuntimeError(f"publishing failed: {self.error}") from self.error
                if self._abandon.is_set() or (self.cancel is not None and self.cancel()):
                    self.abandon()  # the publish thread now drops queued batches: room for an event soon
                    if isinstance(item, dict):
                        return False

    def abandon(self) -> None:
        """Give up publishing further batches: a paused publish thread stops waiting, and every batch
        still queued (and submitted from now on) is dropped unpublished (counted in
        ``stats.unpublished_rows``; no seq is spent on it). Events still go out."""
        self._abandon.set()
        self._room.set()

    def abandon_if_paused(self) -> bool:
        """:meth:`abandon` if flow control holds the publish thread right now (a stop by signal or
        deadline need not wait for a recorder that may never confirm); True if it did."""
        if self.paused:
            self.abandon()
            return True
        return False

    def _wait_room(self, seq: int) -> bool:
        """Flow control: wait until publishing ``seq`` pushes no unconfirmed batch out of the ring
        (``seq - cache_depth <= confirmed_seq``). False when given up (:meth:`abandon`, or no new
        confirmation for ``stall_s``: :attr:`stalled`)."""
        if not self.cfg.flow_control:
            return not self._abandon.is_set()
        depth = max(1, self.cfg.cache_depth)
        if seq - depth <= self.confirmed_seq and not self._abandon.is_set():
            return True
        started = last_progress = time.monotonic()
        confirmed = self.confirmed_seq
        self.paused = True
        self.stats.pauses += 1
        try:
            while seq - depth > self.confirmed_seq:
                if self._abandon.is_set():
                    return False
                now = time.monotonic()
                if self.confirmed_seq != confirmed:
                    confirmed, last_progress = self.confirmed_seq, now
                elif now - last_progress >= self.cfg.stall_s:
                    self.stalled = True
                    self.abandon()
                    return False
                self._room.wait(0.05)
                self._room.clear()
            return not self._abandon.is_set()
        finally:
            self.paused = False
            self.stats.paused_s += time.monotonic() - started

    @property
    def queued(self) -> int:
        """Batches waiting to be published."""
        return self._queue.qsize()

    def _publish_one(self, columns: dict[str, np.ndarray]) -> None:
        seq = self.stats.last_seq + 1
        if not self._wait_room(seq):
            self._count_unpublished(len(columns["env_id"]))
            return
        header = BatchHeader(
            run_id=self.run_id,
            collector_id=self.collector_id,
            seq=seq,
            obs_dim=self.obs_dim,
            policy_id=self.policy_id,
            created_unix_ns=time.time_ns(),
            reward_terms=self.reward_terms,
        )
        t0 = time.perf_counter()
        try:
            batch = build_batch(header, columns)
        except SchemaError:
            ok = _finite_rows(columns)
            if ok.all():
                raise
            # a simulation blow-up (NaN / inf): drop those rows, keep the rest of the batch
            self.stats.dropped_rows += int((~ok).sum())
            print(f"collector {self.collector_id}: dropped {(~ok).sum()} non-finite rows", file=sys.stderr)
            columns = {name: np.ascontiguousarray(value[ok]) for name, value in columns.items()}
            if not len(columns["env_id"]):
                return
            batch = build_batch(header, columns)
        payload = encode(batch)
        t1 = time.perf_counter()
        self._remember(seq, payload)
        self._tx.put(payload)
        self.stats.encode_s += t1 - t0
        self.stats.put_s += time.perf_counter() - t1
        self.stats.transitions += batch.num_rows
        self.stats.batches += 1
        self.stats.last_seq = seq

    def put_encoded(self, seq: int, payload: bytes, rows: int) -> None:
        """Publish an already encoded batch now, from the calling thread (benchmarks, replays).

        ``seq`` must be the next sequence number (``stats.last_seq + 1``); don't mix with :meth:`submit`.
        """
        if seq != self.stats.last_seq + 1:
            raise ValueError(f"seq {seq} is not the next sequence number {self.stats.last_seq + 1}")
        t0 = time.perf_counter()
        self._remember(seq, payload)
        self._tx.put(payload)
        self.stats.put_s += time.perf_counter() - t0
        self.stats.transitions += rows
        self.stats.batches += 1
        self.stats.last_seq = seq

    def _remember(self, seq: int, payload: bytes) -> None:
        evicted = None
        with self._ring_lock:
            if len(self._ring) == self._ring.maxlen:
                evicted = self._ring[0]
            self._ring.append((seq, payload))
        if evicted is not None and evicted[0] > self.confirmed_seq and self.on_evict is not None:
            self.on_evict(*evicted)

    @property
    def confirmed_seq(self) -> int:
        """Highest seq up to which a recorder confirmed every batch (final or progress ack), -1 if none."""
        return max(self.have_seq, -1 if self.acked_seq is None else self.acked_seq)

    def unconfirmed(self) -> list[tuple[int, bytes]]:
        """The ring's ``(seq, payload)`` that no final ack covers (what a spool must keep at exit). The
        progress acks name only flushed batches, but a spool keeps the whole unconfirmed ring anyway:
        it costs at most ``--cache-depth`` batches, which ``loco ingest`` de-duplicates."""
        acked = -1 if self.acked_seq is None else self.acked_seq
        with self._ring_lock:
            return [(seq, payload) for seq, payload in self._ring if seq > acked]

    def replayable(self, first: int, last: int) -> list[tuple[int, bytes]]:
        """Cached ``(seq, payload)`` with ``first <= seq <= last`` (at most :data:`MAX_REPLAY`)."""
        with self._ring_lock:
            if not self._ring:
                return []
            base = self._ring[0][0]  # seqs in the ring are consecutive
            lo, hi = max(first - base, 0), min(last - base, len(self._ring) - 1)
            return [self._ring[i] for i in range(lo, min(hi + 1, lo + MAX_REPLAY))] if lo <= hi else []

    def _replay_loop(self) -> None:
        """Answer replay queries off Zenoh's threads (replies may block under back-pressure)."""
        while True:
            query = self._queries.get()
            if query is None:
                return
            try:
                params = query.parameters
                first, last = int(params.get("first", "0") or 0), int(params.get("last", "-1") or -1)
                for _, payload in self.replayable(first, last):
                    query.reply(self._replay_key, payload, encoding=ARROW_ENCODING)
            except Exception as err:  # a malformed query, or the session going away
                with contextlib.suppress(Exception):
                    query.reply_err(f"replay failed: {err}")
            finally:
                with contextlib.suppress(Exception):
                    query.drop()

    def _publish_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                if isinstance(item, bytes):
                    self._ev.put(item)
                else:
                    self._publish_one(item)
            except BaseException as err:  # surface it in the sim thread, keep draining nothing
                self.error = err
                return

    def flush(self, timeout_s: float = 60.0) -> None:
        """Publish everything queued and stop the publish thread (flow control may hold it up to
        ``stall_s``, then what is queued is dropped unpublished)."""
        if self._thread.is_alive() and not self._flushing:
            self._flushing = True
            while self._thread.is_alive():
                try:
                    self._queue.put(None, timeout=0.5)
                    break
                except queue.Full:
                    continue
        self._thread.join(max(timeout_s, self.cfg.stall_s + 5.0) if self.cfg.flow_control else timeout_s)

    # ------------------------------------------------------------------ events
    def event(self, kind: str, data: dict[str, Any] | None = None) -> None:
        """Publish one event of ``kind`` (see :mod:`schemas.events`).

        While the publish thread runs, the event is queued behind the batches submitted before it and
        put by that thread: only one thread ever waits in a ``BLOCK`` put. Measured (zenoh 1.10.2, netns
        link cut): when the sim thread's event put and the publish thread's batch put both waited on a
        dead link, the session sometimes came back with a transport that carried nothing and the
        collector stayed cut off until its end. After :meth:`flush` (the stop event) it is put directly.
        """
        payload = encode_event(Event(self.run_id, self.collector_id, kind, time.time_ns(), dict(data or {})))
        if kind in ("start", "stop"):
            self.lifecycle.append(payload)
        if self._thread.is_alive() and self.error is None and not self._flushing:
            try:
                self._enqueue(payload)
                return
            except RuntimeError:
                pass  # the publish thread just died: put it from here
        self._ev.put(payload)

    # ------------------------------------------------------------------ recorder confirmation
    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            message = json.loads(sample.payload.to_bytes())
            if isinstance(message, dict) and "have" in message:  # progress: the recorder holds 0..have
                self.have_seq = max(self.have_seq, int(message["have"]))
                self._room.set()
                return
            last_seq = int(message["last_seq"])
        except (ValueError, KeyError, TypeError):
            return  # not an ack: ignore
        if self.acked_seq is None or last_seq > self.acked_seq:
            self.acked_seq = last_seq
        self._acked.set()
        self._room.set()

    def wait_acked(self, timeout_s: float, cancel: threading.Event | None = None) -> bool:
        """After the stop event: wait until a recorder confirmed the stop and every batch up to
        ``stats.last_seq``, at most ``timeout_s`` (or until ``cancel`` is set). True if confirmed.

        Meanwhile the session, the cache and the replay queryable stay up, so the recorder can still
        fill its gaps (a link cut just before the end heals here, not after the collector is gone).
        """
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            acked = self.acked_seq
            if acked is not None and acked >= self.stats.last_seq:
                return True
            left = deadline - time.monotonic()
            if left <= 0 or (cancel is not None and cancel.is_set()):
                return False
            self._acked.wait(min(left, 0.05))  # woken by an ack; re-checked either way
            self._acked.clear()

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        """Undeclare publishers and the liveliness token (flush first; the session stays open)."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        self._queries.put(None)
        for entity in (self._token, self._ack_sub, self._queryable, self._tx, self._ev):
            with contextlib.suppress(Exception):  # already gone with a closed session
                entity.undeclare()
