"""Security promises: loopback by default, documented TLS/mTLS, user/password and ACL configs that
actually keep strangers out, checkpoints loaded with ``weights_only=True`` and sha256-checked, and no
network payload ever unpickled."""

from __future__ import annotations

import json
import pickle
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from pipeline.bus import ROUTER_DEFAULTS, BusConfig, build_config, free_port
from tests.reliability.zenoh_util import REPO, delivered, doc_config, plain_config, refused_by, try_open

# ------------------------------------------------------------------------------ loopback defaults


def _endpoints(conf, key: str) -> list[str]:
    return json.loads(conf.get_json(key))


def test_default_bus_config_is_loopback_only() -> None:
    peer = build_config(BusConfig())
    router = build_config(BusConfig(), ROUTER_DEFAULTS)
    for conf in (peer, router):
        for ep in _endpoints(conf, "listen/endpoints") + _endpoints(conf, "connect/endpoints"):
            assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", ep), ep
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert _endpoints(router, "listen/endpoints") == ["tcp/127.0.0.1:7447"]


def test_started_peer_listens_on_loopback_only() -> None:
    """An in-process session with the default flags: the sockets it adds are all bound to 127.0.0.1."""
    import psutil
    import zenoh

    def listening() -> set:
        return {c.laddr for c in psutil.Process().net_connections("inet") if c.status == psutil.CONN_LISTEN}

    before = listening()
    session = zenoh.open(build_config(BusConfig(connect=())))
    try:
        added = listening() - before
    finally:
        session.close()
    assert added and all(addr.ip == "127.0.0.1" for addr in added), added


def test_started_recorder_listens_on_loopback_only(tmp_path: Path) -> None:
    """A real ``loco record`` with default flags: every socket it listens on is bound to 127.0.0.1."""
    import psutil

    from tests.pipeline.test_recorder_harness import Procs, recorder_args, wait_for

    procs = Procs(tmp_path)
    try:
        drop = ("--listen", "tcp/127.0.0.1:0", "--connect", "tcp/127.0.0.1:1")  # default bus flags only
        args = [a for a in recorder_args("sec", tmp_path / "runs", "tcp/127.0.0.1:1") if a not in drop]
        rec = procs.start("recorder", *args, "--seconds", "20")
        wait_for(rec.json_lines, 30, "the recorder to subscribe")

        def listening() -> list:
            return [c for c in psutil.Process(rec.popen.pid).net_connections("inet") if c.status == psutil.CONN_LISTEN]

        socks = wait_for(listening, 10, "a listening socket")
        assert all(c.laddr.ip == "127.0.0.1" for c in socks), socks
    finally:
        procs.kill_all()


# ------------------------------------------------------------------------------------ TLS / mTLS


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=loco-test-ca", cwd=d)
    ext = d / "san.ext"
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
    for name in ("server", "client", "rogue"):
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", f"/CN={name}", cwd=d)
    for name in ("server", "client"):
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", "san.ext", cwd=d)
    # a certificate from a CA the router does not trust
    _openssl("x509", "-req", "-in", "rogue.csr", "-signkey", "rogue.key", "-out", "rogue.pem", "-days", "2",
             "-extfile", "san.ext", cwd=d)
    return d


def _tls_router(certs: Path, mtls: bool) -> tuple[object, str]:
    """The documented mTLS router on a free port; ``mtls=False``: the same router without client
    certificates (the control that admits any client trusting its CA)."""
    import zenoh

    endpoint = f"tls/localhost:{free_port()}"
    conf = doc_config("router-mtls.json5", **{
        "listen__endpoints": [endpoint],
        "transport__link__tls__root_ca_certificate": str(certs / "ca.pem"),
        "transport__link__tls__listen_private_key": str(certs / "server.key"),
        "transport__link__tls__listen_certificate": str(certs / "server.pem"),
        "transport__link__tls__enable_mtls": mtls,
    })
    return zenoh.open(conf), endpoint


@pytest.fixture
def mtls_router(certs: Path) -> Iterator[str]:
    router, endpoint = _tls_router(certs, mtls=True)
    try:
        yield endpoint
    finally:
        router.close()


@pytest.fixture
def open_routers(certs: Path) -> Iterator[tuple[str, str]]:
    """Controls: a TLS router that asks for no client certificate, and a plain-tcp router."""
    import zenoh

    tls, tls_endpoint = _tls_router(certs, mtls=False)
    tcp_endpoint = f"tcp/127.0.0.1:{free_port()}"
    tcp = zenoh.open(plain_config("router", listen=[tcp_endpoint]))
    try:
        yield tls_endpoint, tcp_endpoint
    finally:
        tls.close()
        tcp.close()


def _mtls_client(certs: Path, endpoint: str, cert: str = "client", with_cert: bool = True):
    """The documented mTLS client config; ``with_cert=False``: a valid TLS client that has no
    certificate of its own (and so does not ask for mTLS)."""
    overrides = {
        "connect__endpoints": [endpoint],
        "transport__link__tls__root_ca_certificate": str(certs / "ca.pem"),
        "transport__link__tls__connect_private_key": str(certs / f"{cert}.key"),
        "transport__link__tls__connect_certificate": str(certs / f"{cert}.pem"),
        "connect__exit_on_failure": True,
        "connect__timeout_ms": 3000,
    }
    conf = doc_config("client-mtls.json5", **overrides)
    if not with_cert:
        conf.insert_json5("transport/link/tls/connect_private_key", "null")
        conf.insert_json5("transport/link/tls/connect_certificate", "null")
        conf.insert_json5("transport/link/tls/enable_mtls", "false")
    return conf


def _assert_kept_out(stranger, insider_pub, insider_sub, key: str, who: str) -> None:
    """A stranger the router let link (``stranger`` not None) still neither publishes nor subscribes."""
    if stranger is None:
        return  # refused at connect: the strongest outcome
    try:
        assert not delivered(stranger, insider_sub, key, timeout=2), f"{who} published"
        assert not delivered(insider_pub, stranger, key, timeout=2), f"{who} subscribed"
    finally:
        stranger.close()


@pytest.mark.timeout(90)
def test_mtls_router_admits_only_clients_with_a_ca_signed_certificate(
    certs: Path, mtls_router: str, open_routers: tuple[str, str]
) -> None:
    """Each stranger's config is first shown to connect to a router that admits it (the control),
    then kept out by the mTLS router: no certificate, a certificate from an untrusted CA, plain tcp."""
    open_tls, open_tcp = open_routers
    good_a = try_open(_mtls_client(certs, mtls_router))
    good_b = try_open(_mtls_client(certs, mtls_router))
    assert good_a is not None and good_b is not None, "authenticated clients could not connect"
    try:
        assert delivered(good_a, good_b, "loco/sec/tx/c0"), "authenticated data did not flow"
        strangers = {
            "no certificate": (lambda ep: _mtls_client(certs, ep, with_cert=False), mtls_router, open_tls),
            "untrusted CA": (lambda ep: _mtls_client(certs, ep, cert="rogue"), mtls_router, open_tls),
            "plain tcp": (_plain_client, mtls_router.replace("tls/", "tcp/"), open_tcp),
        }
        for who, (make, guarded, control) in strangers.items():
            _assert_kept_out(refused_by(make, guarded, control), good_a, good_b, "loco/sec/tx/c0", who)
    finally:
        good_a.close()
        good_b.close()


def _plain_client(endpoint: str, user: str | None = None, password: str | None = None):
    conf = plain_config("peer", connect=[endpoint])
    conf.insert_json5("connect/exit_on_failure", "true")
    conf.insert_json5("connect/timeout_ms", "3000")
    if user is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


# ------------------------------------------------------------------------------ user / password


CREDENTIALS = {"c0": "pw-c0", "c1": "pw-c1", "recorder": "pw-rec"}
STRANGERS = {"c0": "wrong", "nobody": "pw-c0"}
"""Credentials the router does not accept; the control router's dictionary holds exactly these."""


def _usrpwd_router(tmp_path: Path, doc: str, credentials: dict[str, str] = CREDENTIALS) -> tuple[object, str]:
    import zenoh

    creds = tmp_path / f"credentials-{free_port()}.txt"
    creds.write_text("".join(f"{u}:{p}\n" for u, p in credentials.items()))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = doc_config(doc, **{"listen__endpoints": [endpoint],
                              "transport__auth__usrpwd__dictionary_file": str(creds)})
    return zenoh.open(conf), endpoint


def _usrpwd_conf(endpoint: str, user: str | None, password: str | None):
    if user is None:
        return _plain_client(endpoint)
    return doc_config("client-usrpwd.json5", **{
        "connect__endpoints": [endpoint], "transport__auth__usrpwd__user": user,
        "transport__auth__usrpwd__password": password, "connect__exit_on_failure": True,
        "connect__timeout_ms": 3000})


def _usrpwd_client(endpoint: str, user: str | None, password: str | None):
    return try_open(_usrpwd_conf(endpoint, user, password))


@pytest.mark.timeout(90)
def test_usrpwd_router_keeps_out_clients_without_valid_credentials(tmp_path: Path) -> None:
    """Strangers (no credentials, a wrong password, an unknown user) are kept out; each one's config
    first connects to a control router that accepts exactly it (a plain router for no credentials)."""
    import zenoh

    router, endpoint = _usrpwd_router(tmp_path, "router-usrpwd.json5")
    control_auth, control_auth_ep = _usrpwd_router(tmp_path, "router-usrpwd.json5", STRANGERS)
    control_plain_ep = f"tcp/127.0.0.1:{free_port()}"
    control_plain = zenoh.open(plain_config("router", listen=[control_plain_ep]))
    try:
        a = _usrpwd_client(endpoint, "c0", "pw-c0")
        b = _usrpwd_client(endpoint, "recorder", "pw-rec")
        assert a is not None and b is not None
        try:
            assert delivered(a, b, "loco/sec/tx/c0")
            for user, pw in ((None, None), *STRANGERS.items()):
                control = control_plain_ep if user is None else control_auth_ep
                stranger = refused_by(lambda ep, u=user, p=pw: _usrpwd_conf(ep, u, p), endpoint, control)
                _assert_kept_out(stranger, a, b, "loco/sec/tx/c0", str(user))
        finally:
            a.close()
            b.close()
    finally:
        router.close()
        control_auth.close()
        control_plain.close()


# ------------------------------------------------------------------------------- access control


@pytest.mark.timeout(60)
def test_acl_lets_a_collector_publish_only_under_its_own_key(tmp_path: Path) -> None:
    router, endpoint = _usrpwd_router(tmp_path, "router-acl.json5")
    try:
        c0 = _usrpwd_client(endpoint, "c0", "pw-c0")
        rec = _usrpwd_client(endpoint, "recorder", "pw-rec")
        assert c0 is not None and rec is not None
        try:
            assert delivered(c0, rec, "loco/run1/tx/c0"), "c0 could not publish under its own key"
            assert delivered(c0, rec, "loco/run1/ev/c0")
            assert not delivered(c0, rec, "loco/run1/tx/c1", timeout=2), "c0 published under c1's key"
            assert not delivered(c0, rec, "loco/ckpt/expert/latest", timeout=2), "c0 published a checkpoint key"
        finally:
            c0.close()
            rec.close()
    finally:
        router.close()


# -------------------------------------------------------------------------------- checkpoints


class _Bomb:
    def __reduce__(self):  # executed by an unrestricted unpickler
        return (Path.write_text, (Path("/tmp/loco-pickle-bomb-fired"), "pwned"))


def test_checkpoint_with_a_custom_class_is_refused(tmp_path: Path) -> None:
    from learners.store import CheckpointError, decode_weights, load_checkpoint
    from pipeline.provenance import sha256_file
    from tests.learners.test_store import _save

    marker = Path("/tmp/loco-pickle-bomb-fired")
    marker.unlink(missing_ok=True)
    path, _ = _save(tmp_path)
    weights = path / "weights.pt"
    torch.save({"state_dict": {}, "config": {"x": _Bomb()}}, weights)
    with pytest.raises((CheckpointError, pickle.UnpicklingError)):
        decode_weights(weights.read_bytes())
    # even with a manifest whose sha256 matches the bomb, loading refuses it
    manifest = json.loads((path / "manifest.json").read_text())
    for key in ("weights_sha256", "sha256"):
        if key in manifest:
            manifest[key] = sha256_file(weights)
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises((CheckpointError, pickle.UnpicklingError)):
        load_checkpoint(path).build()
    assert not marker.exists(), "the pickle payload ran"


def test_checkpoint_sha_mismatch_is_refused(tmp_path: Path) -> None:
    """Covered in depth by tests/learners/test_store.py::test_tampered_weights_are_refused (disk) and
    ::test_fetch_over_zenoh_and_tampering (network); this is the one-line restatement."""
    from learners.store import CheckpointError, load_checkpoint
    from tests.learners.test_store import _save

    path, _ = _save(tmp_path)
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(path, expected_sha="f" * 64)


# ------------------------------------------------------------------------- no pickle off the wire

NETWORK_FACING = ["pipeline", "collectors", "learners", "planners", "schemas"]


def _py_files() -> list[Path]:
    return [p for d in NETWORK_FACING for p in (REPO / d).rglob("*.py")]


def test_no_pickle_loads_and_no_unsafe_torch_load_in_the_source_tree() -> None:
    offenders = []
    for path in _py_files():
        text = path.read_text(errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            code = line.split("#", 1)[0]
            if re.search(r"\b(c?pickle|dill|cloudpickle|marshal)\.loads?\(|\bUnpickler\(", code):
                offenders.append(f"{path.relative_to(REPO)}:{lineno}: {line.strip()}")
        for match in re.finditer(r"torch\.load\(", text):
            call = text[match.start(): text.find(")", match.start()) + 200]
            depth, end = 0, None
            for i, ch in enumerate(call):
                depth += ch == "("
                depth -= ch == ")"
                if depth == 0 and ch == ")":
                    end = i
                    break
            args = call[: end] if end else call
            if "weights_only=True" not in args:
                lineno = text[: match.start()].count("\n") + 1
                offenders.append(f"{path.relative_to(REPO)}:{lineno}: torch.load without weights_only=True")
    assert not offenders, "\n".join(offenders)
    assert len(_py_files()) > 20  # the scan saw the tree
