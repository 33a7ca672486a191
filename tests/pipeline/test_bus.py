"""The Zenoh bus config: loopback defaults, config files under flags, key expressions, ``loco router``."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import pytest
import tyro

from pipeline.bus import (
    LOCAL_ROUTER,
    PEER_DEFAULTS,
    ROUTER_DEFAULTS,
    BusConfig,
    alive_key,
    build_config,
    ckpt_key,
    collector_of,
    ev_key,
    free_port,
    open_session,
    tcp_endpoint,
    tx_key,
)
from pipeline.cliutil import parse
from pipeline.errors import UserError

REPO = Path(__file__).resolve().parents[2]


def get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_peer_defaults_are_loopback_only() -> None:
    conf = build_config(BusConfig())
    assert get(conf, "mode") == "peer"
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(conf, "connect/endpoints") == [LOCAL_ROUTER] == ["tcp/127.0.0.1:7447"]
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "timestamping/enabled") is True
    assert get(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close") == 10_000_000
    assert get(conf, "transport/shared_memory/enabled") is False


def test_router_defaults_and_flags_override() -> None:
    conf = build_config(BusConfig(), ROUTER_DEFAULTS)
    assert get(conf, "mode") == "router" and get(conf, "listen/endpoints") == [LOCAL_ROUTER]
    assert get(conf, "connect/endpoints") == []
    conf = build_config(BusConfig(mode="client", connect=("tcp/127.0.0.1:9000",), listen=()), PEER_DEFAULTS)
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9000"] and get(conf, "listen/endpoints") == []


def test_config_file_is_kept_where_flags_are_silent(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text("""{
      // a user's file: TLS, ACL and the like live here
      mode: "client",
      connect: { endpoints: ["tcp/127.0.0.1:9100"] },
      transport: { link: { tx: { queue: { congestion_control: { block: { wait_before_close: 1234 } } } } } },
    }""")
    conf = build_config(BusConfig(zenoh_config=path))
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9100"]
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]  # unset in the file: loopback default
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close") == 1234
    conf = build_config(BusConfig(zenoh_config=path, mode="peer", connect=("tcp/127.0.0.1:9200",)))
    assert get(conf, "mode") == "peer" and get(conf, "connect/endpoints") == ["tcp/127.0.0.1:9200"]


def test_bad_inputs_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no Zenoh config file"):
        build_config(BusConfig(zenoh_config=tmp_path / "missing.json5"))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(UserError, match="bad Zenoh config"):
        build_config(BusConfig(zenoh_config=bad))
    with pytest.raises(UserError, match="not a Zenoh endpoint"):
        build_config(BusConfig(connect=("127.0.0.1:7447",)))


def test_regions_for_peers_on_several_hosts() -> None:
    conf = build_config(BusConfig(region="host-a"))
    assert get(conf, "region_name") == "host-a"
    router = build_config(BusConfig(south_regions=("host-a", "host-b", "host-a")), ROUTER_DEFAULTS)
    south = [[{k: v for k, v in f.items() if v} for f in r["filters"]] for r in get(router, "gateway")["south"]]
    assert south == [[{"region_names": ["host-a"]}], [{"region_names": ["host-b"]}],
                     [{"modes": ["peer", "client"]}]]  # duplicates once, then the catch-all
    with pytest.raises(UserError, match="for routers"):
        build_config(BusConfig(south_regions=("host-a",)))
    with pytest.raises(UserError, match="--region"):
        build_config(BusConfig(region="bad name"))
    with pytest.raises(UserError, match="--south-regions"):
        build_config(BusConfig(south_regions=("a/b",)), ROUTER_DEFAULTS)


def test_key_expressions() -> None:
    assert tx_key("run-1", "c0") == "loco/run-1/tx/c0"
    assert tx_key("run-1") == "loco/run-1/tx/*"
    assert ev_key("r", "c1") == "loco/r/ev/c1" and alive_key("r") == "loco/r/alive/*"
    assert ckpt_key("lnn_full", 3) == "loco/ckpt/lnn_full/3" and ckpt_key("ppo_expert") == "loco/ckpt/ppo_expert/latest"
    assert collector_of("loco/r/tx/c7") == "c7"
    for bad in ("a/b", "x*", "", "$z"):
        with pytest.raises(UserError):
            tx_key(bad, "c0")
    with pytest.raises(UserError):
        ckpt_key("v", -1)
    with pytest.raises(UserError):
        ckpt_key("v", True)  # type: ignore[arg-type]


@dataclass(frozen=True)
class _Cmd:
    """A command that embeds the bus flags like every loco command."""

    name: str = "x"
    bus: Annotated[BusConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=BusConfig)


def test_every_cli_gets_the_same_flags(tmp_path: Path) -> None:
    cfg = parse(_Cmd, ["--connect", "tcp/127.0.0.1:1", "tcp/127.0.0.1:2", "--listen", "--mode", "client",
                       "--zenoh-config", str(tmp_path / "z.json5")], "x")
    assert cfg.bus == BusConfig("client", ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"), (), tmp_path / "z.json5")
    assert parse(_Cmd, [], "x").bus == BusConfig()


def test_two_sessions_talk_over_loopback() -> None:
    endpoint = tcp_endpoint(free_port())
    a = open_session(BusConfig(listen=(endpoint,), connect=()))
    b = open_session(BusConfig(connect=(endpoint,), listen=()))
    try:
        got: list[bytes] = []
        sub = a.declare_subscriber("loco/test/x", lambda s: got.append(s.payload.to_bytes()))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            b.put("loco/test/x", b"hello")
            time.sleep(0.1)
        sub.undeclare()
        assert got and got[0] == b"hello"
    finally:
        b.close()
        a.close()


@pytest.mark.timeout(60)
def test_loco_router_listens_on_loopback_and_stops_on_sigint() -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "router", "--listen", tcp_endpoint(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert proc.stdout is not None
        first = json.loads(proc.stdout.readline())
        assert first["listen"] == [f"tcp/127.0.0.1:{port}"]
        session = open_session(BusConfig(mode="client", connect=(tcp_endpoint(port),), listen=()))
        try:
            assert [str(z) for z in session.info.routers_zid()] == [first["router"]]
        finally:
            session.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert json.loads(out.strip().splitlines()[-1])["router"] == "stopped"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_malformed_zenoh_config_keeps_zenohs_reason(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text('{ scouting: { multicast: { enabled: "no" } } }')
    with pytest.raises(UserError) as info:
        build_config(BusConfig(zenoh_config=bad))
    assert str(info.value) == (f'bad Zenoh config {bad}: invalid type: string "no", expected a boolean '
                               "(line 1, column 37)")
