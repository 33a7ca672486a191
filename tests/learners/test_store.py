"""Checkpoint store: disk round trip, sha refusal, envelope, and fetch over real Zenoh on loopback."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import torch

from learners.heads import ActuatorConfig, ActuatorNet
from learners.registry import config_to_dict
from learners.store import (
    CheckpointError,
    CheckpointServer,
    decode_envelope,
    encode_envelope,
    fetch_checkpoint,
    load_checkpoint,
    read_manifest,
    save_checkpoint,
)
from pipeline.bus import BusConfig, free_port, open_session, tcp_endpoint


def _save(root: Path, **kw) -> tuple[Path, ActuatorNet]:
    torch.manual_seed(0)
    net = ActuatorNet(ActuatorConfig())
    path = save_checkpoint(root, "actuator", net, config_to_dict(net.cfg), data_hash="sha256:abc", samples=10,
                           metrics={"val_loss": 0.5, "bad": float("nan")}, **kw)
    return path, net


def test_round_trip_latest_and_weights_only(tmp_path: Path) -> None:
    p0, net = _save(tmp_path)
    p1, _ = _save(tmp_path)
    assert (p0.name, p1.name) == ("0", "1")
    assert (tmp_path / "actuator" / "latest").read_text().strip() == "1"
    ck = load_checkpoint(tmp_path / "actuator")
    assert ck.path == p1 and ck.manifest.version == 1 and ck.manifest.metrics == {"val_loss": 0.5}
    raw = torch.load(p0 / "weights.pt", weights_only=True)
    assert set(raw) == {"state_dict", "config"}
    model = load_checkpoint(p0).build()
    for k, v in net.state_dict().items():
        assert torch.equal(model.state_dict()[k], v)
    assert read_manifest(p0).data_hash == "sha256:abc"
    assert load_checkpoint(tmp_path / "actuator", version=0).path == p0


def test_tampered_weights_are_refused(tmp_path: Path) -> None:
    p, _ = _save(tmp_path)
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(p, expected_sha="0" * 64)
    data = bytearray((p / "weights.pt").read_bytes())
    data[-20] ^= 0xFF
    (p / "weights.pt").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="refusing"):
        load_checkpoint(p)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nope")


def test_envelope_round_trip_and_refusal(tmp_path: Path) -> None:
    p, _ = _save(tmp_path)
    manifest, weights = (p / "manifest.json").read_text(), (p / "weights.pt").read_bytes()
    m, w = decode_envelope(encode_envelope(manifest, weights))
    assert w == weights and m.variant == "actuator"
    with pytest.raises(CheckpointError, match="does not match"):
        decode_envelope(encode_envelope(manifest, weights[:-1] + bytes([weights[-1] ^ 1])))
    with pytest.raises(CheckpointError, match="magic"):
        decode_envelope(b"PICKLE" + weights)


def test_fetch_over_zenoh_and_tampering(tmp_path: Path) -> None:
    root = tmp_path / "ck"
    p, _ = _save(root)
    ep = tcp_endpoint(free_port())
    server = open_session(BusConfig(mode="peer", listen=(ep,), connect=()))
    client = open_session(BusConfig(mode="peer", listen=(), connect=(ep,)))
    try:
        srv = CheckpointServer(server, root)
        time.sleep(0.5)
        got = fetch_checkpoint(client, "actuator", "latest", timeout=5.0, cache_dir=tmp_path / "cache")
        assert (got / "weights.pt").read_bytes() == (p / "weights.pt").read_bytes()
        assert load_checkpoint(got).manifest.sha256 == read_manifest(p).sha256
        assert fetch_checkpoint(client, "actuator", 0, timeout=5.0, cache_dir=tmp_path / "cache2").name == "0"
        # a variant the root does not hold is served from the shipped root (the expert), as locate() finds it
        expert = fetch_checkpoint(client, "expert", "latest", timeout=5.0, cache_dir=tmp_path / "cache2")
        assert expert.name == "1800" and load_checkpoint(expert).manifest.variant == "expert"
        with pytest.raises(CheckpointError):
            fetch_checkpoint(client, "bnn", "latest", timeout=1.0, cache_dir=tmp_path / "cache3")
        # a tampered file on the server's disk is not served
        data = bytearray((p / "weights.pt").read_bytes())
        data[-20] ^= 0xFF
        (p / "weights.pt").write_bytes(bytes(data))
        with pytest.raises(CheckpointError, match="sha256"):
            fetch_checkpoint(client, "actuator", "latest", timeout=3.0, cache_dir=tmp_path / "cache4")
        srv.close()
        # a rogue replier sending tampered weights is refused by the client
        good = root / "good"
        _save(good)
        gp = good / "actuator" / "0"
        w = (gp / "weights.pt").read_bytes()
        envelope = encode_envelope((gp / "manifest.json").read_bytes(), w[:-1] + bytes([w[-1] ^ 1]))
        rogue = server.declare_queryable("loco/ckpt/**", lambda q: q.reply("loco/ckpt/actuator/latest", envelope))
        time.sleep(0.3)
        with pytest.raises(CheckpointError, match="does not match"):
            fetch_checkpoint(client, "actuator", "latest", timeout=3.0, cache_dir=tmp_path / "cache5")
        rogue.undeclare()
    finally:
        client.close()
        server.close()


def test_tags_and_the_search_path(tmp_path: Path) -> None:
    from learners.store import locate, resolve_dir, shipped_root, write_tag

    p0, _ = _save(tmp_path / "a")
    p1, _ = _save(tmp_path / "a")
    write_tag(tmp_path / "a", "actuator", "best", 0)
    assert resolve_dir(tmp_path / "a" / "actuator", "best") == p0
    assert resolve_dir(tmp_path / "a" / "actuator") == p1  # latest untouched
    with pytest.raises(FileNotFoundError, match="tagged 'nope'"):
        resolve_dir(tmp_path / "a" / "actuator", "nope")
    with pytest.raises(CheckpointError, match="no checkpoint actuator/9"):
        write_tag(tmp_path / "a", "actuator", "best", 9)
    # the first root holding the variant wins; a variant no root holds comes from the shipped root
    assert locate("actuator", [tmp_path / "missing", tmp_path / "a"]) == p1
    assert locate("actuator", [tmp_path / "missing"]) is None
    assert locate("expert", [tmp_path / "a"]).parent == shipped_root() / "expert"
    assert locate("expert", [tmp_path / "a"], shipped=False) is None
    # a manifest whose sha256 is not the weights' is never written
    p = save_checkpoint(tmp_path / "b", "actuator", ActuatorNet(ActuatorConfig()), {}, point_latest=False)
    assert not (tmp_path / "b" / "actuator" / "latest").exists() and p.name == "0"
