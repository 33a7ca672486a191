"""Network namespaces joined by veth pairs, for multi-host tests on one machine (needs root + iproute2).

Layout (``Hosts``)::

    <p>-col (10.200.<n>.2) ==veth== (10.200.<n>.1) <p>-rtr (10.200.<n+1>.1) ==veth== (10.200.<n+1>.2) <p>-rec

Everything is created with a per-test prefix and deleted in :meth:`Hosts.close` (netns deletion
takes its veth ends with it).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from tests.pipeline.test_recorder_harness import Proc, Procs


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess[str]:
    cmd = ["ip", *(["netns", "exec", ns, "ip"] if ns else []), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=10, check=check)


def netns_unavailable() -> str | None:
    """Why namespaces cannot be used here, or None."""
    if shutil.which("ip") is None:
        return "iproute2 'ip' not installed"
    if os.geteuid() != 0:
        return "ip netns needs root"
    probe = f"loco-probe-{os.getpid()}"
    done = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        return f"ip netns add failed: {done.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, timeout=10)
    return None


@dataclass
class Hosts:
    prefix: str
    subnet: int
    made: list[str] = field(default_factory=list)

    @property
    def router(self) -> str:
        return f"{self.prefix}-rtr"

    @property
    def recorder(self) -> str:
        return f"{self.prefix}-rec"

    @property
    def collectors(self) -> str:
        return f"{self.prefix}-col"

    def ip(self, host: str) -> str:
        """Address of ``host`` on its link (the router has one per link: see :meth:`router_ip`)."""
        return {self.collectors: f"10.200.{self.subnet}.2", self.recorder: f"10.200.{self.subnet + 1}.2"}[host]

    def router_ip(self, side: str) -> str:
        return f"10.200.{self.subnet}.1" if side == self.collectors else f"10.200.{self.subnet + 1}.1"

    def col_link(self) -> str:
        return f"{self.prefix[-6:]}c"

    def build(self) -> None:
        for ns in (self.router, self.recorder, self.collectors):
            subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True, timeout=10)
            self.made.append(ns)
            _ip("link", "set", "lo", "up", ns=ns)
        for host, net in ((self.collectors, self.subnet), (self.recorder, self.subnet + 1)):
            tag = "c" if host == self.collectors else "r"
            a, b = f"{self.prefix[-6:]}{tag}", f"{self.prefix[-6:]}{tag.upper()}"
            _ip("link", "add", a, "netns", host, "type", "veth", "peer", "name", b, "netns", self.router)
            _ip("addr", "add", f"10.200.{net}.2/24", "dev", a, ns=host)
            _ip("addr", "add", f"10.200.{net}.1/24", "dev", b, ns=self.router)
            _ip("link", "set", a, "up", ns=host)
            _ip("link", "set", b, "up", ns=self.router)
        subprocess.run(["ip", "netns", "exec", self.router, "sysctl", "-qw", "net.ipv4.ip_forward=1"],
                       capture_output=True, timeout=10)

    def link(self, up: bool) -> None:
        """Bring the collectors' link down or up (from the collectors' side)."""
        _ip("link", "set", self.col_link(), "up" if up else "down", ns=self.collectors)

    def close(self) -> None:
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        self.made.clear()


def start_in(procs: Procs, ns: str, name: str, *args: str) -> Proc:
    """Like :meth:`Procs.start`, inside network namespace ``ns``."""
    out, err = procs.logs / f"{name}.out", procs.logs / f"{name}.err"
    with open(out, "wb") as fo, open(err, "wb") as fe:
        popen = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", "pipeline.cli", *args], stdout=fo, stderr=fe,
            stdin=subprocess.DEVNULL, env=procs.env, cwd=procs.tmp, start_new_session=True,
        )
    proc = Proc(name, popen, out, err)
    procs.started.append(proc)
    return proc


def write_lease_config(path: Path, lease_ms: int) -> Path:
    """A Zenoh config that only shortens the session lease (so a cut link is noticed in ~lease)."""
    path.write_text(f"{{ transport: {{ link: {{ tx: {{ lease: {lease_ms}, keep_alive: 4 }} }} }} }}\n")
    return path
