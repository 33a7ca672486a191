"""Shared helpers for the reliability tests: load a documented Zenoh config, open in-process sessions,
and check within a timeout whether a put reaches a subscriber."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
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


REFUSED = "Unable to connect to any of"
"""The start of the one :class:`zenoh.ZError` that means "no link came up" (refused or unreachable)."""


def try_open(conf: zenoh.Config) -> zenoh.Session | None:
    """The session, or None when Zenoh cannot bring up a link to its ``connect`` endpoints.

    Only that failure counts (a :class:`zenoh.ZError` starting with :data:`REFUSED`); any other error,
    a bad config key or value included, propagates. "Cannot connect" alone does not prove a router
    refused anything (an unreachable endpoint reads the same): pair each refusal with a control, see
    :func:`refused_by`."""
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        if not str(exc).startswith(REFUSED):
            raise
        return None


def refused_by(make_conf: Callable[[str], zenoh.Config], guarded: str, control: str) -> zenoh.Session | None:
    """Open ``make_conf(guarded)`` after proving the very same config connects to ``control``, a
    router that admits it; raises AssertionError when the control does not connect (a stranger whose
    own config is broken proves nothing). Returns the guarded session, or None when it was refused."""
    admitted = try_open(make_conf(control))
    assert admitted is not None, f"control: the stranger's config does not connect to {control} either"
    admitted.close()
    return try_open(make_conf(guarded))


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
            except zenoh.ZError:
                return False
            if got.wait(max(0.0, deadline - time.monotonic()) / tries + 0.05):
                return True
        return got.wait(max(0.0, deadline - time.monotonic()))
    finally:
        subscriber.undeclare()
