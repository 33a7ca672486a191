"""Peak RSS of a real ``loco record`` when a 50 MiB junk payload arrives on ``tx/c0``, with the payload
bound on (``--max-payload-mb 16``, the default) and effectively off (``--max-payload-mb 1000``).

Run from the worktree root: ``PYTHONPATH=$PWD python docs/results/issue13/rss_probe.py /tmp/rss 16 1000``;
one JSON line per bound (``rss_probe.jsonl`` beside this file holds 3 runs of each).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import zenoh

from pipeline.bus import BusConfig, free_port, open_session, tcp_endpoint, tx_key


def probe(tmp: Path, bound: str) -> dict:
    """Start a router and a recorder, put one 50 MiB junk payload, sample the recorder's RSS for 6 s."""
    endpoint = tcp_endpoint(free_port())
    cli = [sys.executable, "-m", "pipeline.cli"]
    router = subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    time.sleep(3)
    recorder = subprocess.Popen(
        [*cli, "record", "--run-id", "rss", "--out", str(tmp / bound), "--no-attach-mjcf", "--connect", endpoint,
         "--listen", "tcp/127.0.0.1:0", "--max-payload-mb", bound],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert recorder.stdout is not None
    recorder.stdout.readline()  # subscribed
    process = psutil.Process(recorder.pid)
    time.sleep(1.0)
    before = process.memory_info().rss
    session = open_session(BusConfig(connect=(endpoint,), listen=()))
    junk = np.random.default_rng(0).bytes(50 * 2**20)
    session.put(tx_key("rss", "c0"), junk, congestion_control=zenoh.CongestionControl.BLOCK)
    peak = before
    started = time.monotonic()
    while time.monotonic() - started < 6:
        peak = max(peak, process.memory_info().rss)
        time.sleep(0.02)
    session.close()
    for proc in (recorder, router):
        proc.terminate()
        proc.wait(30)
    segment = sum(f.stat().st_size for f in (tmp / bound / "rss").glob("*.mcap"))
    return {"max_payload_mb": float(bound), "rss_before_mb": round(before / 2**20, 1),
            "rss_peak_mb": round(peak / 2**20, 1), "growth_mb": round((peak - before) / 2**20, 1),
            "segment_bytes": segment}


if __name__ == "__main__":
    root = Path(sys.argv[1])
    root.mkdir(parents=True, exist_ok=True)
    for value in sys.argv[2:] or ["16", "1000"]:
        print(json.dumps(probe(root, value)), flush=True)
