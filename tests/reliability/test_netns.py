"""Several hosts: router, recorder and two collectors in three network namespaces joined by veth
links. All data arrives; a 3 s cut of the collectors' link is healed with zero loss; a cut longer than
a tiny cache window leaves gaps that the manifest reports exactly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.pipeline.test_recorder_harness import Procs, mcap_seqs, read_manifest, wait_for
from tests.reliability.netns import Hosts, netns_unavailable, start_in, write_lease_config

WHY = netns_unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"network namespaces unavailable: {WHY}")
PORT = 7447
LEASE_MS = 1000
MODE = "client"
# peer mode across hosts needs a region per host (RELIABILITY.md F1): without, the router sees all
# peers in one region, takes them to reach each other directly and forwards nothing between them
REGIONS = {"router": ("--south-regions", "rec", "col"), "recorder": ("--region", "rec"),
           "collectors": ("--region", "col")}
_counter = [0]


@pytest.fixture
def hosts(procs: Procs) -> Iterator[Hosts]:  # after procs: processes die before their namespaces
    _counter[0] += 1
    h = Hosts(prefix=f"lr{os.getpid() % 10000}{_counter[0]}", subnet=(os.getpid() % 50) * 4 + _counter[0] * 2 % 4)
    try:
        h.build()
        yield h
    finally:
        procs.kill_all()
        h.close()


def _start(procs: Procs, hosts: Hosts, tmp: Path, run: str, *, cache: int, seconds: float,
           history: int = 1024, stop: tuple[str, ...] = ("--until-collectors-stop", "2"), mode: str | None = None,
           linger: float = 4.0, collector_extra: tuple[str, ...] = ()) -> tuple:
    cfg = str(write_lease_config(tmp / "lease.json5", LEASE_MS))
    zc = ("--zenoh-config", cfg)
    mode = mode or MODE
    region = REGIONS if mode == "peer" else {"router": (), "recorder": (), "collectors": ()}
    r_col, r_rec = hosts.router_ip(hosts.collectors), hosts.router_ip(hosts.recorder)
    router = start_in(procs, hosts.router, "router", "router", *zc, *region["router"],
                      "--listen", f"tcp/{r_col}:{PORT}", f"tcp/{r_rec}:{PORT}")
    wait_for(lambda: router.json_lines() or router.popen.poll() is not None, 30, "the router")
    assert router.popen.poll() is None, router.stderr
    out = tmp / "runs"
    recorder = start_in(procs, hosts.recorder, "recorder", "record", "--run-id", run, "--out", str(out),
                        "--no-attach-mjcf", *stop, "--history", str(history), *zc, "--mode", mode, *region["recorder"],
                        "--connect", f"tcp/{r_rec}:{PORT}", "--listen", f"tcp/{hosts.ip(hosts.recorder)}:0")
    wait_for(recorder.json_lines, 30, "the recorder to subscribe")
    collectors = [
        start_in(procs, hosts.collectors, f"c{i}", "collect", "--run-id", run, "--collector-id", f"c{i}",
                 "--envs", "2", "--batch", "10", "--policy", "scripted", "--linger-s", str(linger), "--seed", str(i),
                 "--seconds", str(seconds), "--cache-depth", str(cache), *zc, "--mode", mode, *region["collectors"],
                 "--connect", f"tcp/{r_col}:{PORT}", "--listen", f"tcp/{hosts.ip(hosts.collectors)}:0",
                 *collector_extra)
        for i in range(2)
    ]
    return recorder, collectors, out / run


def _received(run_dir: Path, n: int) -> bool:
    manifest = read_manifest(run_dir)
    return manifest is not None and all(
        manifest.collectors.get(f"c{i}") is not None and manifest.collectors[f"c{i}"].received >= n for i in range(2))


def _check_zero_loss(collectors, run_dir: Path) -> dict:
    seqs = mcap_seqs(run_dir)
    manifest = read_manifest(run_dir)
    assert manifest is not None and manifest.finished
    figures = {}
    for proc in collectors:
        done = proc.last_json()
        assert sorted(seqs[proc.name]) == list(range(done["batches"])), f"{proc.name}: loss or duplicates"
        account = manifest.collectors[proc.name]
        assert account.missing == 0 and account.gaps == ()
        assert account.transitions == done["transitions"]
        figures[proc.name] = {"batches": done["batches"], "recovered": account.recovered}
    return figures


@pytest.mark.timeout(120)
@pytest.mark.parametrize("mode", ["client", "peer"])
def test_three_hosts_all_data_arrives(procs: Procs, hosts: Hosts, tmp_path: Path, mode: str) -> None:
    """Promise 1; in peer mode with a region per host (``--region``, router ``--south-regions``): F1."""
    t0 = time.monotonic()
    recorder, collectors, run_dir = _start(procs, hosts, tmp_path, f"ns1{mode[0]}", cache=256, seconds=6, mode=mode)
    for proc in collectors:
        assert proc.wait(60) == 0, proc.stderr
    assert recorder.wait(40) == 0, recorder.stderr
    assert recorder.last_json()["missing"] == 0
    figures = _check_zero_loss(collectors, run_dir)
    print("netns all-data", mode, figures, "took", round(time.monotonic() - t0, 1), "s")


@pytest.mark.timeout(120)
def test_three_second_link_cut_until_collectors_stop(procs: Procs, hosts: Hosts, tmp_path: Path) -> None:
    """Promise 2 with --until-collectors-stop (and F2): both sessions are cut for 3 s (3 leases) and
    reconnect, the recording does not end during the partition, and it ends only once both collectors
    sent stop and every batch is on disk: zero loss by exact count."""
    t0 = time.monotonic()
    recorder, collectors, run_dir = _start(procs, hosts, tmp_path, "ns2", cache=4096, seconds=14, linger=20)
    wait_for(lambda: _received(run_dir, 10), 40, "batches from both collectors")
    hosts.link(up=False)
    time.sleep(3.0)
    assert recorder.popen.poll() is None, f"the recorder exited during the partition: {recorder.last_json()}"
    hosts.link(up=True)
    for proc in collectors:
        assert proc.wait(90) == 0, proc.stderr
    assert recorder.wait(60) == 0, recorder.stderr
    summary = recorder.last_json()
    # ended by the stop events of both, not by a collector lost in the partition (F2)
    assert summary["exit"] == "collectors_stopped" and summary["stopped"] == ["c0", "c1"] and summary["lost"] == []
    manifest = read_manifest(run_dir)
    assert manifest is not None
    for proc in collectors:  # the cut did close both sessions, and both came back
        assert any(e.startswith(f"collector {proc.name} lost") for e in manifest.errors), manifest.errors
        assert any(e.startswith(f"collector {proc.name} is back") for e in manifest.errors), manifest.errors
        assert proc.last_json()["acked"], f"{proc.name} left without the recorder's confirmation"
    figures = _check_zero_loss(collectors, run_dir)
    print("netns 3s cut until-stop", figures, "took", round(time.monotonic() - t0, 1), "s")


@pytest.mark.timeout(120)  # ~12 s (was ~70 s while a blocked put kept the dead link for 60 s: RELIABILITY.md F4)
def test_three_second_link_cut_is_healed_with_zero_loss(procs: Procs, hosts: Hosts, tmp_path: Path) -> None:
    """The recorder runs for a fixed time (the --until-collectors-stop variant is the test above)."""
    t0 = time.monotonic()
    recorder, collectors, run_dir = _start(procs, hosts, tmp_path, "ns2b", cache=4096, seconds=8,
                                           stop=("--seconds", "100"))
    wait_for(lambda: _received(run_dir, 10), 40, "batches from both collectors")
    hosts.link(up=False)
    time.sleep(3.0)  # 3 x the lease: the sessions are closed and must reconnect
    hosts.link(up=True)
    for proc in collectors:
        assert proc.wait(120) == 0, proc.stderr
    ended = time.monotonic() - t0

    def all_there() -> bool:
        m = read_manifest(run_dir)
        return m is not None and all(
            m.collectors[p.name].received + m.collectors[p.name].recovered == p.last_json()["batches"]
            for p in collectors)

    wait_for(all_there, 30, "the recorder to fill the gaps")
    recorder.send(signal.SIGTERM)
    assert recorder.wait(30) == 0, recorder.stderr
    figures = _check_zero_loss(collectors, run_dir)
    print("netns 3s cut", figures, "collectors ended after", round(ended, 1), "s")


@pytest.mark.timeout(120)
def test_outage_longer_than_the_cache_is_reported_exactly(procs: Procs, hosts: Hosts, tmp_path: Path) -> None:
    # without flow control (which would pause the collectors instead: nothing to report), so that
    # the outage outruns the cache and its gaps are reported
    recorder, collectors, run_dir = _start(procs, hosts, tmp_path, "ns3", cache=4, seconds=8, history=4,
                                           stop=("--seconds", "100", "--stop-grace-s", "2"),
                                           collector_extra=("--no-flow-control",))
    wait_for(lambda: _received(run_dir, 10), 40, "batches from both collectors")
    hosts.link(up=False)
    time.sleep(4.0)
    hosts.link(up=True)
    for proc in collectors:  # what no recorder confirmed went to the collector's spool: exit 3
        assert proc.wait(120) == 3, proc.stderr
        assert proc.last_json()["spooled"] > 0 and "loco ingest" in proc.stderr
    time.sleep(4.0)  # replay attempts for the gaps (they cannot succeed: the cache is 4 batches)
    recorder.send(signal.SIGTERM)
    assert recorder.wait(30) == 0, recorder.stderr
    seqs = mcap_seqs(run_dir)
    manifest = read_manifest(run_dir)
    assert manifest is not None
    total_missing = 0
    for proc in collectors:
        done = proc.last_json()
        account = manifest.collectors[proc.name]
        absent = sorted(set(range(done["batches"])) - set(seqs[proc.name]))
        reported = [q for a, b in account.gaps for q in range(a, b + 1)]
        assert account.last_seq == done["last_seq"]
        assert reported == absent and account.missing == len(absent), (proc.name, account.gaps, absent[:20])
        total_missing += len(absent)
    assert total_missing > 0, "the outage was shorter than the cache window: nothing to report"
    # the spools hold what the outage cost: merged, the run is complete (promise 24)
    spools = [str(procs.tmp / p) for proc in collectors for p in proc.last_json()["spool"]]
    merged = subprocess.run([sys.executable, "-m", "pipeline.cli", "ingest", *spools, "--run", str(run_dir)],
                            capture_output=True, text=True, timeout=120, env=procs.env, cwd=procs.tmp)
    assert merged.returncode == 0, merged.stderr
    figures = _check_zero_loss(collectors, run_dir)
    print("netns long cut missing", total_missing, "then ingested:", figures)
