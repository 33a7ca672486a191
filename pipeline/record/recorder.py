"""The recorder: validation of every payload, the loop, the manifest and the stop condition.

See :mod:`pipeline.record` for what it promises; :mod:`.transport` holds its Zenoh side,
:mod:`.accounting` its per-collector counts, :mod:`.stage` the writer thread.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from pipeline.archive.errors import ArchiveWriteError
from pipeline.archive.layout import RUN_CREATED_KEY
from pipeline.bus import ack_key, collector_of, open_session, replay_key, tx_key
from pipeline.cliutil import entry_point, parse, stop_on_signals
from pipeline.errors import UserError
from pipeline.provenance import git_rev, to_jsonable
from pipeline.record import transport
from pipeline.record.accounting import CollectorState, peek_batch
from pipeline.record.config import RecordConfig
from pipeline.record.stage import Items, WriteStage
from pipeline.runlock import RunLock
from schemas import ID_PATTERN, RunLayout, RunManifest, SchemaError, decode, decode_event

_FAR = 1 << 62


class Recorder:
    """The recorder's state and loop (see :mod:`pipeline.record`). ``run()`` returns the summary."""

    def __init__(self, cfg: RecordConfig, stop: threading.Event | None = None, prog: str = "loco record") -> None:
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
        if cfg.seq_window < 1 or cfg.max_payload_mb <= 0:
            raise UserError("--seq-window must be >= 1 and --max-payload-mb > 0")
        self.cfg = cfg
        self.prog = prog
        """The command whose name prefixes the stderr lines (``loco ingest`` / ``reindex`` reuse :meth:`restore`)."""
        self.stop = stop or threading.Event()
        self.run_dir = Path(cfg.out) / cfg.run_id
        self.collectors: dict[str, CollectorState] = {}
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
        self._items = Items(cfg.queue_size)
        self._replays: queue.Queue[tuple[str, str, Any] | None] = queue.Queue()  # ("get"|"put", key, arg)
        self.subscribed_ns = _FAR
        self.exit_reason = "signal"
        self.manifest_error: OSError | None = None
        self.layout: RunLayout | None = None
        """The run's layout, pinned by the first start event (restored from disk on a restart)."""
        self.layout_source = ""
        self.pin: tuple[int, tuple[str, ...], str] | None = None
        """``(obs_dim, reward_terms, what pinned them)``: from the layout, or the first batch before it."""

    # ------------------------------------------------------------------ helpers
    def _collector(self, collector_id: str) -> CollectorState:
        state = self.collectors.get(collector_id)
        if state is None:
            state = self.collectors[collector_id] = CollectorState()
        return state

    def _error(self, line: str) -> None:
        """Report on stderr (at most ~5 lines/s, then a count of the suppressed) and keep the first 100."""
        if len(self.errors) < 100:
            self.errors.append(line[:300])
        now = time.monotonic()
        if now - self._last_report >= 0.2:
            if self._suppressed:
                print(f"{self.prog}: ({self._suppressed} similar messages suppressed)", file=sys.stderr)
                self._suppressed = 0
            print(f"{self.prog}: {line[:300]}", file=sys.stderr, flush=True)
            self._last_report = now
        else:
            self._suppressed += 1

    # ------------------------------------------------------------------ restart
    def restore(self, run: Any = None) -> None:
        """Rebuild the accounting from segments already in the run directory (a restarted recorder,
        ``loco ingest``, ``loco reindex``; ``run``: the already opened run). The manifest is derived: an
        unreadable one is rebuilt from the segments (one stderr line), never a reason to refuse."""
        from pipeline.archive import layout
        from pipeline.archive.reader import open_run

        manifest_path = self.run_dir / "manifest.json"
        old: RunManifest | None = None
        if manifest_path.is_file():
            try:
                old = RunManifest.from_json(manifest_path.read_text())
                self.created_unix_ns = old.created_unix_ns
            except (SchemaError, OSError, UnicodeDecodeError) as err:
                self._error(f"{manifest_path} is unreadable ({' '.join(str(err).split())[:120]}): "
                            "rebuilding it from the segments")
        if run is None:
            if not any(self.run_dir.glob(f"{self.cfg.run_id}-*.mcap")):
                return
            run = open_run(self.run_dir, strict=False, warn=False)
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
                elif old is None:  # on disk twice (written before runs had one writer): say so
                    state.duplicates += 1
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
        if old is None:  # no (readable) manifest: the run began when its first recorder said
            created, _ = run.recorder_metadata()
            if created:
                self.created_unix_ns = created
        for state in self.collectors.values():  # gone until a liveliness token says otherwise
            state.durable_prefix = state.seen.prefix  # read back from disk
            if not state.stopped:
                state.presumed_lost = state.lost = True
                state.lost_since = time.monotonic()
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
        problem = self._batch_problem(collector_id, state, header)
        if problem is not None:
            self._quarantine(key, payload, problem, recv_ns, collector_id)
            return
        seq = header.seq
        if seq in state.seen:
            state.duplicates += 1
            return
        recovered = replayed or seq < state.seen.max or header.created_unix_ns < self.subscribed_ns
        ticket = self.stage.submit("write_batch", collector_id, seq, payload, recv_ns, header.created_unix_ns)
        before = state.seen.prefix
        state.seen.add(seq)
        if state.seen.prefix != before:  # what a progress ack may confirm once this write is durable
            state.marks.append((ticket, state.seen.prefix))
        state.transitions += batch.num_rows
        if recovered:
            state.recovered += 1
        else:
            state.received += 1
        self.bytes_written += len(payload)
        self.batches_written += 1

    def _batch_problem(self, collector_id: str, state: CollectorState, header: Any) -> str | None:
        """Why a schema-valid batch does not belong in this run (layout, implausible seq), or None."""
        if state.foreign is not None:
            return f"layout mismatch: collector {collector_id}'s start event has {state.foreign}"
        if self.pin is None:
            self.pin = (header.obs_dim, tuple(header.reward_terms), f"the first batch ({collector_id}/{header.seq})")
        obs_dim, terms, source = self.pin
        if header.obs_dim != obs_dim:
            return f"layout mismatch: obs_dim {header.obs_dim}, the run's is {obs_dim} (pinned by {source})"
        if tuple(header.reward_terms) != terms:
            return (f"layout mismatch: reward_terms {list(header.reward_terms)}, the run's are {list(terms)} "
                    f"(pinned by {source})")
        top = state.last_seq
        if header.seq > top + self.cfg.seq_window:
            return (f"implausible seq {header.seq}: more than --seq-window {self.cfg.seq_window} beyond the highest "
                    f"seq seen or announced from {collector_id} ({top})")
        return None

    def _start_problem(self, event: Any) -> str | None:
        """How a start event disagrees with the run layout (None: it fits, or it pins the layout)."""
        layout = event.start.layout
        if self.layout is not None:
            return layout.mismatch(self.layout)
        if self.pin is not None:  # batches came first: the start event must fit what they pinned
            obs_dim, terms, _ = self.pin
            if layout.obs_dim != obs_dim:
                return f"obs_dim {layout.obs_dim}, the run's is {obs_dim}"
            if layout.reward_terms != terms:
                return f"reward_terms {list(layout.reward_terms)}, the run's are {list(terms)}"
        return None

    def _on_oversized(self, key: str, size: int, digest: str, recv_ns: int) -> None:
        """A payload over --max-payload-mb: quarantined by reference (size, key, hash), not stored."""
        collector_id = collector_of(key)
        known = ID_PATTERN.fullmatch(collector_id) is not None
        reason = (f"oversized payload: {size} bytes > --max-payload-mb {self.cfg.max_payload_mb:g} from {key}, "
                  f"sha256 {digest}; not stored")
        self._quarantine(key, b"", reason, recv_ns, collector_id if known else None)

    def _quarantine(self, key: str, payload: bytes, reason: str, recv_ns: int, collector_id: str | None) -> None:
        self.stage.submit("write_quarantine", key, payload, reason, recv_ns)
        if collector_id is not None:
            self._collector(collector_id).quarantined += 1
        else:
            self.unattributed_quarantine += 1
        self._error(f"quarantined {len(payload)} bytes from {key}: {reason}"[:300])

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
        if event.kind == "start":
            problem = self._start_problem(event)
            if problem is not None:
                self._collector(collector_id).foreign = problem
                source = self.layout_source if self.layout is not None else (self.pin or ("", "", "?"))[2]
                self._quarantine(key, payload, f"layout mismatch: start event has {problem} (pinned by {source})",
                                 recv_ns, collector_id)
                return
        self.event_digests.add(digest)
        self.stage.submit("write_event", collector_id, payload, recv_ns)
        self._apply_event(collector_id, event)

    def _apply_event(self, collector_id: str, event: Any) -> None:
        state = self._collector(collector_id)
        if event.kind == "start":
            state.start = dict(event.data)
            if self.layout is None:
                problem = self._start_problem(event)
                if problem is not None:  # restored from disk (a live one was checked in _on_ev)
                    state.foreign = problem
                    return
                self.layout = event.start.layout
                self.layout_source = f"{collector_id}'s start event"
                self.pin = (self.layout.obs_dim, self.layout.reward_terms, self.layout_source)
            elif event.start.layout.mismatch(self.layout) is not None:
                state.foreign = event.start.layout.mismatch(self.layout)
                return
            for name in ("ctrl_dt", "sim_dt", "obs_dim", "obs_extras"):
                if name not in self.run_info:
                    self.run_info[name] = event.data[name]
        elif event.kind == "stop":
            state.stopped = True
            state.lost = False
            state.stop_last_seq = max(state.stop_last_seq, int(event.data["last_seq"]))
            state.stop_transitions = int(event.data["transitions"])
            state.presumed_lost = False
        elif event.kind == "heartbeat":
            state.heartbeat = dict(event.data)
            announced = event.data.get("last_seq")
            if isinstance(announced, int) and not isinstance(announced, bool) and announced >= -1:
                # a heartbeat is put behind the batches it counts; a forged one cannot claim more than
                # the seq window beyond what is here
                state.announced_seq = max(state.announced_seq, min(announced, state.seen.max + self.cfg.seq_window))
        elif event.kind == "error":
            self._error(f"collector {collector_id} reported: {event.data.get('message', event.data)}")

    def _on_alive(self, key: str, alive: bool) -> None:
        collector_id = collector_of(key)
        if not ID_PATTERN.fullmatch(collector_id):
            return
        state = self._collector(collector_id)
        state.alive = alive
        if alive and state.presumed_lost:  # known from disk, and here after all
            state.presumed_lost = state.lost = False
            state.lost_since = None
            return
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
        elif kind == "oversized":
            self._on_oversized(item[1], item[2], item[3], item[4])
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

    def _complete(self, state: CollectorState) -> bool:
        """The collector sent stop and every batch up to its last seq is here."""
        return state.stopped and not state.seen.gaps(state.last_seq)

    def _send_acks(self, now: float, force: bool = False) -> None:
        """Confirm to each complete stopped collector that it may go (``loco/<run>/ack/<collector>``),
        and tell each running one up to which seq it holds every batch (``{"have": n}``: batches up to
        there that fall out of the collector's replay ring need not go to its spool). ``have`` counts
        only batches the writer has handed to the OS (:attr:`WriteStage.durable`), so a recorder
        SIGKILLed after a progress ack still has every batch it confirmed on disk.

        The final confirmation waits for the collector's last batch to be durable too: a collector
        that is complete but whose tail is still in the open chunk makes this call submit a flush, and
        the next call (0.25 s later) confirms it.

        Repeated every 0.5 s (it is a best-effort put): the collector lingers, its cache and replay
        queryable still up, until one arrives or its ``--linger-s`` runs out.
        """
        flush_asked = False
        for collector_id, state in self.collectors.items():
            if not state.alive or (now < state.ack_at and not force):
                continue
            if self._complete(state):
                if state.durable(self.stage.durable) < state.last_seq:
                    if not flush_asked:  # its tail is in the open chunk: flush now, confirm on the next tick
                        self.stage.submit("flush")
                        flush_asked = True
                    continue
                state.ack_at = now + 0.5
                state.acks += 1
                payload = json.dumps({"last_seq": state.last_seq}).encode()
            elif not state.stopped and state.durable(self.stage.durable) >= 0:  # what its spool need not keep
                state.ack_at = now + 0.5
                payload = json.dumps({"have": state.durable_prefix}).encode()
            else:
                continue
            self._replays.put(("put", ack_key(self.cfg.run_id, collector_id), payload))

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
        for cid, state in sorted(self.collectors.items()):
            if state.lost and not state.stopped and (state.seen.count or state.announced_seq >= 0):
                errors.append(f"collector {cid} left without a stop event reaching this recorder: what it published "
                              f"after seq {state.last_seq} is unknown here (merge its spool with `loco ingest`)")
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
                "layout": None if self.layout is None else {**self.layout.to_dict(), "pinned_by": self.layout_source},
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
        """Record until the stop condition; returns the summary. Holds the run folder's lock
        (:class:`pipeline.runlock.RunLock`) throughout: a second writer is refused before anything is written."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        lock = RunLock(self.run_dir, "loco record").acquire()  # one writer per run folder, before any write
        try:
            return self._run_locked()
        finally:
            lock.release()

    def _run_locked(self) -> dict[str, Any]:
        from pipeline.archive.writer import SegmentWriter, WriterConfig

        cfg = self.cfg
        self.restore()
        writer = SegmentWriter(
            self.run_dir, cfg.run_id,
            WriterConfig(
                compression=cfg.compression, chunk_size=int(cfg.chunk_mb * 2**20),
                rotate_bytes=int(cfg.segment_mb * 2**20), rotate_s=cfg.segment_s, flush_interval_s=cfg.flush_s,
                attach_mjcf=cfg.attach_mjcf,
            ),
            # the recorder's config (the manifest's config.recorder) and when the run began: what
            # `loco reindex` rebuilds a lost manifest's header from
            run_config={**to_jsonable(asdict(cfg)), RUN_CREATED_KEY: self.created_unix_ns},
        )
        self.stage = WriteStage(writer, cfg.write_queue)
        items = self._items
        session = open_session(cfg.bus)
        declared: list[Any] = []
        started = time.perf_counter()
        deadline = None if cfg.seconds is None else time.monotonic() + cfg.seconds
        grace: list[float | None] = [None]
        leave_by: float | None = None  # once --until-collectors-stop is met: until the acked have left
        try:
            self.subscribed_ns = time.time_ns()
            declared = transport.declare_subscriptions(session, cfg, items.put)
            limit = transport.max_payload_bytes(cfg)
            replayer = threading.Thread(target=transport.send_loop, args=(session, self._replays, items.put, limit),
                                        name="replay", daemon=True)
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
            transport.undeclare(declared)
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
    import pipeline.record

    description = (pipeline.record.__doc__ or "").split("\n\n")[0]
    cfg = parse(RecordConfig, argv, "loco record", description=description)
    summary = Recorder(cfg, stop_on_signals()).run()
    print(json.dumps(summary), flush=True)
    return 1 if summary["exit"] == "write_error" else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
