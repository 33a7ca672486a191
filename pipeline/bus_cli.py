"""``loco router``: a Zenoh router in a Python session (``zenohd`` is not needed).

Peers on this host connect to it by default (``tcp/127.0.0.1:7447``) and gossip through it, so
collectors and recorders find each other; for several hosts, run it with ``--listen`` on a reachable
address (ideally with TLS and access control from ``--zenoh-config``) and point every process at it
with ``--connect``. Runs until SIGINT / SIGTERM; prints one JSON line when it is up and one when done.

Example::

    loco router --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Annotated

import tyro

from pipeline.bus import ROUTER_DEFAULTS, BusConfig, open_session
from pipeline.cliutil import entry_point, parse, stop_on_signals


@dataclass(frozen=True)
class RouterConfig:
    """Run a Zenoh router until SIGINT / SIGTERM."""

    seconds: float | None = None
    """Exit after this long (s); default: run until a signal."""
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)


def run_router(cfg: RouterConfig, stop: threading.Event) -> dict[str, object]:
    """Open the router session and hold it until ``stop`` is set (or ``cfg.seconds`` pass)."""
    session = open_session(cfg.bus, ROUTER_DEFAULTS)
    try:
        listen = json.loads(session_config_json(cfg))
        print(json.dumps({"router": str(session.zid()), "listen": listen}), flush=True)
        deadline = None if cfg.seconds is None else time.monotonic() + cfg.seconds
        while not stop.wait(0.2):  # short waits: signal handlers run between them
            if deadline is not None and time.monotonic() >= deadline:
                break
        peers = [str(z) for z in session.info.peers_zid()] + [str(z) for z in session.info.routers_zid()]
    finally:
        session.close()
    return {"router": "stopped", "connected_at_exit": len(peers)}


def session_config_json(cfg: RouterConfig) -> str:
    """The listen endpoints the router was configured with, as JSON text."""
    from pipeline.bus import build_config

    return str(build_config(cfg.bus, ROUTER_DEFAULTS).get_json("listen/endpoints"))


@entry_point("loco router")
def router_main(argv: list[str]) -> int:
    """``loco router``: run until SIGINT / SIGTERM."""
    cfg = parse(RouterConfig, argv, "loco router", description=__doc__.split("\n\n")[0])
    stop = stop_on_signals()
    print(json.dumps(run_router(cfg, stop)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(router_main(sys.argv[1:]))
