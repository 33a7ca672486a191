"""The recorder's transport: its Zenoh subscriptions, and the thread that sends replay queries and acks.

Zenoh's callback threads only copy a payload into the recorder's bounded item queue (``put``); they
never wait on anything else. Queries and puts go out from :func:`send_loop` on a thread of its own,
so the recorder's loop never calls into Zenoh (back-pressure can never close a cycle through
Zenoh's threads).
"""

from __future__ import annotations

import contextlib
import hashlib
import queue
import time
from collections.abc import Callable
from datetime import timedelta
from typing import Any

from pipeline.bus import alive_key, ev_key, tx_key
from pipeline.record.config import RecordConfig

Put = Callable[[tuple[Any, ...]], None]


def max_payload_bytes(cfg: RecordConfig) -> int:
    """``--max-payload-mb`` in bytes."""
    return int(cfg.max_payload_mb * 2**20)


def take(kind: str, key: str, payload: Any, limit: int) -> tuple[Any, ...]:
    """The item for one received payload (a ``zenoh.ZBytes``): ``(kind, key, bytes, recv_ns)``, or for
    a payload over ``limit`` bytes ``("oversized", key, size, sha256 hex, recv_ns)``: its bytes are
    hashed and dropped here, never queued, written or copied into the quarantine."""
    size = len(payload)
    if size > limit:
        data = payload.to_bytes()
        digest = hashlib.sha256(data).hexdigest()
        del data
        return ("oversized", key, size, digest, time.time_ns())
    return (kind, key, payload.to_bytes(), time.time_ns())


def declare_subscriptions(session: Any, cfg: RecordConfig, put: Put) -> list[Any]:
    """Declare the run's subscriptions on ``session``; returns the declared entities (undeclare them
    in reverse order). Items handed to ``put``: ``("tx" | "ev", key, payload, recv_ns)`` (or
    ``("oversized", ...)``, see :func:`take`), ``("alive", key, is_put)`` and ``("miss", source, count)``."""
    import zenoh
    from zenoh import ext

    limit = max_payload_bytes(cfg)

    def on_tx(sample: zenoh.Sample) -> None:
        put(take("tx", str(sample.key_expr), sample.payload, limit))

    def on_ev(sample: zenoh.Sample) -> None:
        put(take("ev", str(sample.key_expr), sample.payload, limit))

    def on_alive(sample: zenoh.Sample) -> None:
        put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def on_miss(miss: Any) -> None:
        put(("miss", str(miss.source), int(miss.nb)))

    declared: list[Any] = []
    try:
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
    except BaseException:
        undeclare(declared)
        raise
    return declared


def undeclare(declared: list[Any]) -> None:
    """Undeclare what :func:`declare_subscriptions` declared (newest first), ignoring errors."""
    for entity in reversed(declared):
        with contextlib.suppress(Exception):
            entity.undeclare()


def send_loop(session: Any, requests: queue.Queue[tuple[str, str, Any] | None], put: Put,
              limit: int = 1 << 62) -> None:
    """Send what the recorder queues on ``requests`` until ``None`` arrives.

    ``("put", key, payload)``: a best-effort put (``CongestionControl.DROP``: this thread never
    blocks), e.g. an ack. ``("get", selector, tx_key)``: a replay query whose replies join the item
    queue as ``("replay", tx_key, payload, recv_ns)``. Failures come back as ``("note", text)``.
    """
    import zenoh

    while True:
        request = requests.get()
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
                put(take("replay", key, sample.payload, limit))

        try:
            session.get(selector, on_reply, consolidation=zenoh.ConsolidationMode.NONE, timeout=10.0)
        except Exception as err:
            put(("note", f"replay query {selector} failed: {err}"))
