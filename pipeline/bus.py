"""The Zenoh bus: the one place that builds session configs and key expressions.

Every process (router, collector, recorder, learners' checkpoint service) opens its session through
:func:`open_session` with a :class:`BusConfig`, and every CLI embeds that config with
``Annotated[BusConfig, tyro.conf.OmitArgPrefixes]`` so they all accept the same flags::

    --mode peer|client|router   --connect EP [EP ...]   --listen EP [EP ...]   --zenoh-config FILE
    --region NAME   --south-regions NAME [NAME ...]

Defaults keep everything on loopback: peers listen on ``tcp/127.0.0.1:0`` (an ephemeral port, so
gossip can hand out direct links between processes on this host) and connect to the router at
``tcp/127.0.0.1:7447``; multicast scouting is off. ``--zenoh-config`` loads a Zenoh JSON5 file first
(TLS / mTLS, user-password, access control, buffer sizes: all config-only in Zenoh); flags given on
the command line override it; a flag left unset keeps the file's value, and where neither says
anything the loopback default applies (never Zenoh's own default, which binds every interface).
Other defaults applied unless the file sets them: multicast scouting off, timestamping on (advanced
publisher caches), peers keep retrying their connect endpoints, a blocked ``BLOCK`` publisher waits
up to 10 s (Zenoh: 5 s) before its link is closed, so a recorder's short stall (disk, load) slows
collectors down instead of cutting them off (longer is not better: after a network cut, puts stay
blocked that long on the dead link and keep it open past its lease, so a config file with a shorter
lease gets twice the lease, see :func:`block_wait_before_close_us`), and Zenoh's shared-memory
transport is off: with it, publishers of multi-MB batches stalled until their link was closed whenever
the recorder fell behind (reproduced with two advanced publishers and a slow subscriber; without it,
none of 3 runs stalled and loopback TCP still carries ~0.5 GB/s).

Several hosts in peer mode need regions (Zenoh >= 1.9 removed the router's "peers failover
brokering"): a router puts every peer that connects to it into one south region and never forwards
between two peers of one region, because it takes them to reach each other directly. Peers on hosts
that reach each other only through the router (or that listen on loopback, as ours do by default)
therefore got nothing at all (RELIABILITY.md F1). ``--region NAME`` gives a process its Zenoh
``region_name`` (the same name for the processes of one host), and the router's ``--south-regions
NAME ...`` gives it one south region per name (``gateway/south``), between which it forwards; peers
and clients with no listed region share one more, catch-all region. Clients need none of this.

Key expressions (DESIGN.md): ``loco/<run>/tx/<collector>`` transition batches,
``loco/<run>/ev/<collector>`` events, ``loco/<run>/alive/<collector>`` liveliness tokens,
``loco/ckpt/<variant>/<version>`` and ``loco/ckpt/<variant>/latest`` checkpoints; and
``loco/<run>/replay/<collector>``, each collector's queryable for re-sending cached batches;
``loco/<run>/ack/<collector>``, the recorder's "I have everything up to your stop" to a stopped collector.
"""

from __future__ import annotations

import json
import os
import re
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pipeline.errors import UserError

if TYPE_CHECKING:
    import zenoh

Mode = Literal["peer", "client", "router"]

LOOPBACK = "127.0.0.1"
ROUTER_PORT = 7447
LOCAL_ROUTER = f"tcp/{LOOPBACK}:{ROUTER_PORT}"
"""Where ``loco router`` listens by default and where peers connect by default."""
EPHEMERAL_LISTEN = f"tcp/{LOOPBACK}:0"
BLOCK_WAIT_BEFORE_CLOSE_US = 10_000_000
"""How long a ``CongestionControl.BLOCK`` put may wait for queue space before Zenoh closes the link
(with Zenoh's default 10 s lease; a shorter lease shortens it, see :func:`block_wait_before_close_us`)."""
BLOCK_WAIT_MIN_US = 1_000_000


def block_wait_before_close_us(lease_ms: int) -> int:
    """The BLOCK close-after for a session lease of ``lease_ms``: twice the lease, within 1..10 s.

    Measured (zenoh 1.10.2, netns tests): a put blocked on a link that went dead keeps that transport
    open until the close-after runs out, even after the lease expired: the session cannot reconnect
    and the collector stays cut off for the whole close-after, not for the outage (a 3 s cut with the
    1 s test lease and a 10 s close-after cost 10-20 s). So a deployment that shortens the lease to
    notice cuts sooner gets a close-after to match; Zenoh's default lease (10 s) keeps 10 s.
    """
    return int(min(BLOCK_WAIT_BEFORE_CLOSE_US, max(BLOCK_WAIT_MIN_US, 2 * 1000 * int(lease_ms))))

# Same character set as schemas.ID_PATTERN: safe in key expressions and file names.
_CHUNK_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:+@=-]{0,127}")
_ENDPOINT_RE = re.compile(r"[a-z0-9]+/\S+")
_REGION_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:+@=-]{0,127}")


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the Zenoh bus (flags shared by every ``loco`` command)."""

    mode: Mode | None = None
    """Zenoh session mode; unset: the config file's mode, else ``peer`` (``router`` for loco router)."""
    connect: tuple[str, ...] | None = None
    """Endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``; unset: the file's, else the command's
    default (peers: the local router ``tcp/127.0.0.1:7447``; routers: none)."""
    listen: tuple[str, ...] | None = None
    """Endpoints to listen on; unset: the file's, else the command's default (peers:
    ``tcp/127.0.0.1:0``; ``loco router``: ``tcp/127.0.0.1:7447``). Give none (``--listen``) to not listen."""
    zenoh_config: Path | None = None
    """A Zenoh JSON5 config file loaded first (TLS, user/password, ACL, tuning); flags override it."""
    region: str | None = None
    """This process's Zenoh region name (``region_name``): the same name for all processes of one host,
    listed in the router's ``--south-regions``, so that peers on several hosts get their data through
    the router; unset: the file's, else none."""
    south_regions: tuple[str, ...] | None = None
    """Routers only: one south region per name (``gateway/south``, matched on the peers' ``--region``);
    the router forwards between regions, never within one (its peers must reach each other directly).
    Peers and clients without a listed region share one more, catch-all region. Unset or empty: the
    file's, else Zenoh's automatic single region for all peers."""


@dataclass(frozen=True)
class BusDefaults:
    """What a command uses for settings that neither the flags nor the config file give."""

    mode: Mode = "peer"
    connect: tuple[str, ...] = (LOCAL_ROUTER,)
    listen: tuple[str, ...] = (EPHEMERAL_LISTEN,)


PEER_DEFAULTS = BusDefaults()
ROUTER_DEFAULTS = BusDefaults(mode="router", connect=(), listen=(LOCAL_ROUTER,))


def _check_endpoints(endpoints: tuple[str, ...], flag: str) -> list[str]:
    for endpoint in endpoints:
        if not _ENDPOINT_RE.fullmatch(endpoint):
            raise UserError(f"{flag} {endpoint!r} is not a Zenoh endpoint like tcp/127.0.0.1:7447")
    return list(endpoints)


def _file_sets(conf: zenoh.Config, key: str) -> bool:
    """True when the loaded file changed ``key`` from Zenoh's built-in default."""
    import zenoh

    return conf.get_json(key) != zenoh.Config().get_json(key)


def _check_region(name: str, flag: str) -> str:
    if not isinstance(name, str) or not _REGION_RE.fullmatch(name):
        raise UserError(f"{flag} {name!r} must match {_REGION_RE.pattern}")
    return name


def south_regions_gateway(names: list[str]) -> dict[str, object]:
    """A router's Zenoh ``gateway`` with one south region per name, then one for everyone else.

    A peer whose ``region_name`` is ``names[i]`` lands in south region ``i``; the last region takes
    the remaining peers and clients (Zenoh refuses a peer or client that matches no south region of
    a router); routers match none and stay north (the router mesh).
    """
    named = [{"filters": [{"region_names": [name]}]} for name in dict.fromkeys(names)]
    return {"south": [*named, {"filters": [{"modes": ["peer", "client"]}]}]}


_ZENOH_MSG = re.compile(r'msg: "((?:[^"\\]|\\.)*)"(?:, location: Some\(Location \{ line: (\d+), column: (\d+) \}\))?')


def zenoh_reason(err: BaseException) -> str:
    """Zenoh's own reason for an error, on one line: the serde message and its location when Zenoh
    gives one (``invalid type: string "x", expected a boolean (line 1, column 31)``), else the
    first line of the error text."""
    text = str(err).strip()
    match = _ZENOH_MSG.search(text)
    if match:
        reason = match.group(1).replace('\\"', '"')
        return reason + (f" (line {match.group(2)}, column {match.group(3)})" if match.group(2) else "")
    return text.splitlines()[0] if text else type(err).__name__


def build_config(bus: BusConfig, defaults: BusDefaults = PEER_DEFAULTS) -> zenoh.Config:
    """The ``zenoh.Config`` for ``bus``: file first, then flags, then loopback defaults.

    Raises:
        UserError: unreadable or invalid config file, malformed endpoint.
        FileNotFoundError: the config file does not exist.
    """
    import zenoh

    if bus.zenoh_config is not None:
        path = Path(bus.zenoh_config)
        if not path.is_file():
            raise FileNotFoundError(f"no Zenoh config file at {path}")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as err:  # zenoh raises ZError with a multi-line message
            raise UserError(f"bad Zenoh config {path}: {zenoh_reason(err)}") from None
    else:
        conf = zenoh.Config()
    from_file = bus.zenoh_config is not None

    def resolve(key: str, flag_value: object, default: object) -> object | None:
        if flag_value is not None:
            return flag_value
        if from_file and _file_sets(conf, key):
            return None  # keep the file's value
        return default

    mode = resolve("mode", bus.mode, defaults.mode)
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    effective_mode = mode if mode is not None else json.loads(conf.get_json("mode"))
    connect = resolve("connect/endpoints", bus.connect, defaults.connect)
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(_check_endpoints(tuple(connect), "--connect")))
    listen = resolve("listen/endpoints", bus.listen, defaults.listen)
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(_check_endpoints(tuple(listen), "--listen")))
    if bus.region is not None:
        conf.insert_json5("region_name", json.dumps(_check_region(bus.region, "--region")))
    if bus.south_regions:
        if effective_mode != "router":
            raise UserError(f"--south-regions is for routers, not for --mode {effective_mode}")
        conf.insert_json5("gateway", json.dumps(south_regions_gateway(
            [_check_region(name, "--south-regions") for name in bus.south_regions])))
    if not (from_file and _file_sets(conf, "scouting/multicast/enabled")):
        conf.insert_json5("scouting/multicast/enabled", "false")
    if effective_mode != "client" and not (from_file and _file_sets(conf, "connect/exit_on_failure")):
        # keep retrying configured endpoints: a collector may start before its router / recorder
        conf.insert_json5("connect/exit_on_failure", "false")
    block_key = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    if not (from_file and _file_sets(conf, block_key)):
        # Zenoh closes a link whose BLOCK publisher waited 5 s for queue space; a recorder busy with a
        # disk stall or a loaded machine should slow collectors down, not cut them off. But a blocked put
        # also keeps a dead link open past its lease (see block_wait_before_close_us): never wait much
        # longer than the lease
        lease_ms = int(json.loads(conf.get_json("transport/link/tx/lease")))
        conf.insert_json5(block_key, str(block_wait_before_close_us(lease_ms)))
    if not (from_file and _file_sets(conf, "transport/shared_memory/enabled")):
        # measured here: with Zenoh's automatic shared-memory transport, BLOCK publishers of large
        # batches stall for good (until the link is closed) when the subscriber falls behind
        conf.insert_json5("transport/shared_memory/enabled", "false")
    if not (from_file and _file_sets(conf, "timestamping/enabled")):
        conf.insert_json5("timestamping/enabled", "true")  # advanced pub/sub caches need timestamps
    return conf


def open_session(bus: BusConfig, defaults: BusDefaults = PEER_DEFAULTS) -> zenoh.Session:
    """Open a Zenoh session for ``bus`` (see :func:`build_config`)."""
    import zenoh

    conf = build_config(bus, defaults)
    if os.environ.get("RUST_LOG"):  # opt-in Zenoh logging (to stdout, Zenoh's choice) for debugging
        zenoh.init_log_from_env_or("warn")
    try:
        return zenoh.open(conf)
    except Exception as err:
        raise UserError(f"cannot open Zenoh session: {zenoh_reason(err)}") from None


# ------------------------------------------------------------------------------- key expressions


def _chunk(value: str, name: str) -> str:
    if not isinstance(value, str) or not (value == "*" or _CHUNK_RE.fullmatch(value)):
        raise UserError(f"{name} {value!r} must match {_CHUNK_RE.pattern} (or be '*')")
    return value


def tx_key(run: str, collector: str = "*") -> str:
    """``loco/<run>/tx/<collector>``: transition batches (``collector='*'`` matches all)."""
    return f"loco/{_chunk(run, 'run id')}/tx/{_chunk(collector, 'collector id')}"


def ev_key(run: str, collector: str = "*") -> str:
    """``loco/<run>/ev/<collector>``: episode and lifecycle events."""
    return f"loco/{_chunk(run, 'run id')}/ev/{_chunk(collector, 'collector id')}"


def alive_key(run: str, collector: str = "*") -> str:
    """``loco/<run>/alive/<collector>``: a collector's liveliness token."""
    return f"loco/{_chunk(run, 'run id')}/alive/{_chunk(collector, 'collector id')}"


def replay_key(run: str, collector: str = "*") -> str:
    """``loco/<run>/replay/<collector>``: a collector's queryable that re-sends cached batches.

    Selector parameters ``first`` and ``last`` (inclusive seq range); each reply is one batch payload.
    The recorder uses it to fill gaps that Zenoh's own history / recovery left.
    """
    return f"loco/{_chunk(run, 'run id')}/replay/{_chunk(collector, 'collector id')}"


def ckpt_key(variant: str, version: int | str = "latest") -> str:
    """``loco/ckpt/<variant>/<version>`` (an int >= 0, ``latest`` or ``*``)."""
    if isinstance(version, bool) or not (
        (isinstance(version, int) and version >= 0) or version in ("latest", "*")
    ):
        raise UserError(f"checkpoint version must be an int >= 0, 'latest' or '*', got {version!r}")
    return f"loco/ckpt/{_chunk(variant, 'variant')}/{version}"


def ack_key(run: str, collector: str = "*") -> str:
    """``loco/<run>/ack/<collector>``: the recorder's confirmation to a stopped collector.

    JSON ``{"last_seq": N}``: this recorder holds the collector's stop event and every batch ``0..N``.
    A stopped collector lingers (``loco collect --linger-s``, its cache still up) until it gets one with
    ``N`` >= its own last seq.
    """
    return f"loco/{_chunk(run, 'run id')}/ack/{_chunk(collector, 'collector id')}"


def collector_of(key: str) -> str:
    """The last chunk of a ``loco/<run>/<kind>/<collector>`` key expression."""
    return str(key).rsplit("/", 1)[-1]


# ------------------------------------------------------------------------------------ ports


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that was free on ``host`` a moment ago (for tests and ``loco launch``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def tcp_endpoint(port: int, host: str = LOOPBACK) -> str:
    """``tcp/<host>:<port>``."""
    return f"tcp/{host}:{port}"
