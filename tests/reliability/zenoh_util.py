"""Shared helpers for the reliability tests: load a documented Zenoh config, open in-process sessions,
and check within a timeout whether a put reaches a subscriber."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs" / "zenoh"


def doc_config(name: str, **overrides: Any) -> zenoh.Config:
    """``docs/zenoh/<name>`` with ``key/path=value`` overrides (values JSON-encoded)."""
    conf = zenoh.Config.from_file(str(DOCS / name))
    for key, value in overrides.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return conf


def plain_config(mode: str = "peer", connect: list[str] | None = None, listen: list[str] | None = None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    return conf


def try_open(conf: zenoh.Config) -> zenoh.Session | None:
    """The session, or None when Zenoh refuses to open it (e.g. it cannot connect)."""
    try:
        return zenoh.open(conf)
    except Exception:
        return None


def delivered(pub: zenoh.Session, sub: zenoh.Session, key: str, timeout: float = 3.0, tries: int = 10) -> bool:
    """True when one of ``tries`` puts on ``key`` from ``pub`` reaches a subscriber on ``sub`` in time."""
    got = threading.Event()
    subscriber = sub.declare_subscriber(key, lambda _sample: got.set())
    try:
        time.sleep(0.3)  # let the declaration propagate through the router
        deadline = time.monotonic() + timeout
        for _ in range(tries):
            try:
                pub.put(key, b"x")
            except Exception:
                return False
            if got.wait(max(0.0, deadline - time.monotonic()) / tries + 0.05):
                return True
        return got.wait(max(0.0, deadline - time.monotonic()))
    finally:
        subscriber.undeclare()
