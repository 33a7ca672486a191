"""``loco bench load``: K real collectors at full rate into one recorder, through ``loco launch``.

The sustained recording rate under load, with its check in the same run: every transition the
collectors say they published must be on disk (``recorded_ratio`` = recorded / published, 1.0 means
nothing was lost), the recorder's peak RSS (sampled with psutil every 0.1 s) and the disk bytes per
row. One JSON line::

    {"bench": "load", "collectors": 8, "seconds": 30, "published": ..., "recorded": ...,
     "recorded_ratio": 1.0, "lost_batches": 0, "sustained_transitions_per_s": ...,
     "recorder_peak_rss_mb": ..., "disk_bytes_per_row": ...}

The 5-minute version of this is ``tests/reliability/test_load.py`` (slow); ``loco bench load
--seconds 300`` reproduces it from the command line.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import psutil

from pipeline.cliutil import entry_point, last_json_line, parse
from pipeline.errors import UserError


@dataclass(frozen=True)
class LoadBenchConfig:
    """K collectors at full rate into one recorder on loopback (``loco launch``), for ``--seconds``."""

    collectors: int = 8
    """Collector processes."""
    envs: int = 4
    """Robots per collector."""
    seconds: float = 30.0
    """Wall time each collector runs (s)."""
    policy: Literal["scripted", "random"] = "scripted"
    """Collector policy (no checkpoint needed)."""
    compression: Literal["zstd", "lz4", "none"] = "lz4"
    """Recorder chunk compression."""
    out: Path | None = None
    """Keep the recording under this directory (default: a temporary one, removed afterwards)."""


def _sample_rss(pid: int, stop: threading.Event, peak: list[int]) -> None:
    """Track the peak RSS of ``pid`` into ``peak[0]`` until ``stop`` is set or the process ends."""
    try:
        proc = psutil.Process(pid)
    except psutil.Error:
        return
    while not stop.is_set():
        try:
            peak[0] = max(peak[0], proc.memory_info().rss)
        except psutil.Error:
            return
        stop.wait(0.1)


def run_load(cfg: LoadBenchConfig, out: Path) -> dict[str, Any]:
    """Run ``loco launch`` with ``cfg`` under ``out`` and measure it; returns the JSON record."""
    run_id = "load"
    cmd = [sys.executable, "-m", "pipeline.cli", "launch", "--run-id", run_id, "--out", str(out),
           "--collectors", str(cfg.collectors), "--envs", str(cfg.envs), "--policy", cfg.policy,
           "--seconds", str(cfg.seconds), "--compression", cfg.compression, "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline()
    try:
        pids = json.loads(first)["pids"]
    except (ValueError, KeyError):
        proc.kill()
        raise UserError(f"loco launch did not start: {first.strip() or proc.stderr.read().strip()}") from None
    stop, peak = threading.Event(), [0]
    sampler = threading.Thread(target=_sample_rss, args=(int(pids["recorder"]), stop, peak), daemon=True)
    sampler.start()
    t0 = time.monotonic()
    _, err = proc.communicate()
    wall = time.monotonic() - t0
    stop.set()
    sampler.join(5)
    if proc.returncode != 0:
        raise UserError(f"loco launch exited with {proc.returncode}: {err.strip().splitlines()[-1:]}")
    run_dir = out / run_id
    published = batches = 0
    for i in range(cfg.collectors):
        done = last_json_line(run_dir / "logs" / f"c{i}.out") or {}
        published += int(done.get("transitions", 0))
        batches += int(done.get("batches", 0))
    manifest = json.loads((run_dir / "manifest.json").read_text())
    per = manifest["collectors"].values()
    recorded = sum(int(c["transitions"]) for c in per)
    received = sum(int(c["received"]) for c in per)
    disk = sum(p.stat().st_size for p in run_dir.glob("*.mcap"))
    return {
        "bench": "load", "collectors": cfg.collectors, "envs": cfg.envs, "seconds": cfg.seconds,
        "wall_s": round(wall, 1), "compression": cfg.compression, "published": published, "recorded": recorded,
        "recorded_ratio": round(recorded / published, 6) if published else 0.0,
        "lost_batches": batches - received, "missing": sum(int(c["missing"]) for c in per),
        "sustained_transitions_per_s": round(recorded / cfg.seconds, 1),
        "recorder_peak_rss_mb": round(peak[0] / 2**20, 1), "disk_bytes": disk,
        "disk_bytes_per_row": round(disk / recorded, 1) if recorded else None,
    }


@entry_point("loco bench load")
def main(argv: list[str]) -> int:
    """``loco bench load``: prints one JSON line."""
    cfg = parse(LoadBenchConfig, argv, "loco bench load", description=__doc__.split("\n\n")[0])
    if cfg.collectors < 1 or cfg.envs < 1 or cfg.seconds <= 0:
        raise UserError("--collectors and --envs must be >= 1 and --seconds > 0")
    if cfg.out is not None:
        cfg.out.mkdir(parents=True, exist_ok=True)
        out = Path(tempfile.mkdtemp(prefix="bench-load-", dir=cfg.out))
        print(json.dumps(run_load(cfg, out)), flush=True)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        print(json.dumps(run_load(cfg, Path(tmp))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
