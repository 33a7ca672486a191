"""``loco bench pipeline``: publishers -> Zenoh -> recorder -> MCAP on loopback, against raw MCAP writes.

Several publisher processes (``--publishers``) each send ``--batches`` synthetic, valid transition
batches of ``--envs x --steps`` rows through the collectors' own publishing code (an advanced
publisher with cache, reliable, ``CongestionControl.BLOCK``) to a ``loco record`` process, which
validates each one with ``schemas.decode`` and writes it with ``SegmentWriter``. Publishers encode
their batches before the clock starts and then publish as fast as Zenoh's back-pressure allows, so
the measured rate is the recorder's.

Printed (one JSON line):

* ``recorder_transitions_per_s``: rows written by the recorder per second, first to last write.
* ``lost``: batches published minus distinct batches recorded (must be 0).
* ``raw_mcap_write_transitions_per_s``: the same number of batches of the same size written straight
  into a bare ``mcap.Writer`` with the same compression and chunk size, in this run
  (:func:`pipeline.archive.bench.raw_mcap_write_rate`); ``write_ratio`` = recorder / raw.
* ``read_mb_per_s`` / ``raw_read_mb_per_s`` / ``read_ratio``: the recording read back into tensors
  versus the ``mcap`` library's reader over the same files (every message's bytes, nothing decoded);
  ``floor_read_mb_per_s`` / ``floor_ratio``: versus a bare chunk read + decompress, the least any
  reader pays (:func:`pipeline.archive.bench.read_rates`).

Targets: recorder >= 200000 transitions/s with lost = 0, write_ratio >= 0.5, read_ratio >= 0.5.
"""

from __future__ import annotations

import faulthandler
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pipeline.bus import free_port, tcp_endpoint
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.provenance import packages_root

RUN_ID = "bench"


@dataclass(frozen=True)
class PipelineBenchConfig:
    """Benchmark the collector -> Zenoh -> recorder -> MCAP path against raw MCAP writes."""

    publishers: int = 2
    """Publisher processes."""
    batches: int = 40
    """Batches per publisher."""
    envs: int = 64
    """Robots per synthetic batch step."""
    steps: int = 64
    """Steps per batch (rows per batch = envs x steps)."""
    compression: Literal["zstd", "lz4", "none"] = "lz4"
    """MCAP chunk compression (recorder and raw baseline alike)."""
    chunk_mb: float = 4.0
    """Uncompressed MCAP chunk size (MiB), recorder and raw baseline alike."""
    cache_depth: int = 8
    """Publisher cache depth (batches)."""
    out: Path | None = None
    """Keep the recording and logs in a new directory under this one (default: a temporary
    directory, removed afterwards)."""
    read_repeats: int = 2
    """Best-of repeats for the read rates."""
    timeout_s: float = 300.0
    """Give up after this long (s)."""


# ----------------------------------------------------------------------------- publisher process


def _publisher(spec: dict[str, Any]) -> int:
    """Child process: pre-encode, say ready, wait for ``go`` on stdin, publish all, send stop."""
    from collectors.publisher import CollectorBus, PublishConfig
    from pipeline.archive.synthetic import REWARD_TERMS, SyntheticCollector
    from pipeline.bus import BusConfig, open_session

    source = SyntheticCollector(RUN_ID, spec["collector_id"], envs=spec["envs"], steps=spec["steps"],
                                seed=spec["seed"])
    payloads = [payload for _, payload in source.payloads(spec["batches"])]
    rows = source.rows_per_batch
    session = open_session(BusConfig(connect=(spec["endpoint"],), listen=()))
    bus = CollectorBus(session, RUN_ID, spec["collector_id"], 42, "synthetic", REWARD_TERMS,
                       PublishConfig(cache_depth=spec["cache_depth"], queue_size=1))
    try:
        print("ready", flush=True)
        sys.stdin.readline()
        start = time.perf_counter()
        for seq, payload in enumerate(payloads):
            bus.put_encoded(seq, payload, rows)
        elapsed = time.perf_counter() - start
        bus.event("stop", {"last_seq": bus.stats.last_seq, "transitions": bus.stats.transitions, "reason": "done"})
        time.sleep(1.0)  # linger: the recorder may still ask the cache
        bus.close()
    finally:
        session.close()
    print(json.dumps({"collector": spec["collector_id"], "batches": bus.stats.batches,
                      "transitions": bus.stats.transitions, "seconds": elapsed}), flush=True)
    return 0


# ----------------------------------------------------------------------------------- the bench


@dataclass
class _Child:
    """A bench child process; stdout and stderr go to files (a pipe nobody reads could fill up)."""

    proc: subprocess.Popen[str]
    out: Path

    def lines(self) -> list[str]:
        return self.out.read_text(errors="replace").splitlines()

    def wait_line(self, text: str, deadline: float, what: str) -> None:
        while not any(text in line for line in self.lines()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise UserError(f"bench pipeline: {what} did not start (exit {self.proc.poll()}); see {self.out}")
            time.sleep(0.05)

    def last_json(self) -> dict[str, Any]:
        for line in reversed(self.lines()):
            if line.startswith("{"):
                return json.loads(line)
        raise UserError(f"bench pipeline: no result from {self.out}")


def _python(args: list[str], log: Path, stdin: int | None = None) -> _Child:
    env = dict(os.environ)
    root = str(packages_root())
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    out = log.with_suffix(".out")
    with open(out, "w") as fo, open(log.with_suffix(".err"), "w") as fe:
        proc = subprocess.Popen([sys.executable, *args], env=env, text=True, stdin=stdin, stdout=fo, stderr=fe)
    return _Child(proc, out)


def run_bench(cfg: PipelineBenchConfig, out_dir: Path) -> dict[str, Any]:
    """Run the benchmark, writing under ``out_dir``; returns the JSON record."""
    from pipeline.archive.bench import raw_mcap_write_rate, read_rates
    from pipeline.archive.synthetic import SyntheticCollector
    from pipeline.archive.writer import WriterConfig

    deadline = time.monotonic() + cfg.timeout_s
    endpoint = tcp_endpoint(free_port())
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    recorder = _python(
        ["-m", "pipeline.cli", "record", "--run-id", RUN_ID, "--out", str(out_dir), "--listen", endpoint,
         "--connect", "--compression", cfg.compression, "--chunk-mb", str(cfg.chunk_mb), "--history",
         str(cfg.cache_depth), "--until-collectors-stop", str(cfg.publishers), "--no-attach-mjcf",
         "--queue-size", "16"],
        logs / "recorder",
    )
    publishers: list[_Child] = []
    try:
        recorder.wait_line('"recorder": "up"', deadline, "the recorder")
        for i in range(cfg.publishers):
            spec = {"collector_id": f"p{i}", "envs": cfg.envs, "steps": cfg.steps, "seed": i,
                    "batches": cfg.batches, "endpoint": endpoint, "cache_depth": cfg.cache_depth}
            publishers.append(_python(["-m", "apps.bench_pipeline", "_publish", json.dumps(spec)],
                                      logs / f"p{i}", stdin=subprocess.PIPE))
        for child in publishers:
            child.wait_line("ready", deadline, "a publisher")
        time.sleep(0.5)  # let Zenoh finish declaring routes
        for child in publishers:
            assert child.proc.stdin is not None
            child.proc.stdin.write("go\n")
            child.proc.stdin.close()
        for child in [*publishers, recorder]:
            child.proc.wait(max(1.0, deadline - time.monotonic()))
        pub_results = [child.last_json() for child in publishers]
        summary = recorder.last_json()
    except subprocess.TimeoutExpired:
        raise UserError(f"bench pipeline: timed out after {cfg.timeout_s} s; logs in {logs}") from None
    finally:
        for child in [*publishers, recorder]:
            if child.proc.poll() is None:
                child.proc.kill()
                child.proc.wait()
    rows_per_batch = cfg.envs * cfg.steps
    published = sum(r["batches"] for r in pub_results)
    recorded = summary["batches"]
    span = summary["write_span_s"]
    recorder_rate = (summary["transitions"] - rows_per_batch) / span if span > 0 else 0.0
    publish_span = max(r["seconds"] for r in pub_results)

    # raw baseline: as many batches of the same size, straight into a bare mcap.Writer
    payloads = []
    for i in range(cfg.publishers):
        source = SyntheticCollector(RUN_ID, f"p{i}", envs=cfg.envs, steps=cfg.steps, seed=i)
        payloads += [payload for _, payload in source.payloads(cfg.batches)]
    writer_cfg = WriterConfig(compression=cfg.compression, chunk_size=int(cfg.chunk_mb * 2**20), attach_mjcf=False)
    raw_rate = raw_mcap_write_rate(payloads, config=writer_cfg, directory=out_dir)
    payload_bytes = sum(len(p) for p in payloads)
    del payloads
    rates = read_rates(out_dir / RUN_ID, repeats=cfg.read_repeats)
    return {
        "bench": "pipeline",
        "publishers": cfg.publishers,
        "rows_per_batch": rows_per_batch,
        "batch_bytes": payload_bytes // max(1, cfg.publishers * cfg.batches),
        "batches": published,
        "transitions": summary["transitions"],
        "compression": cfg.compression,
        "recorder_transitions_per_s": round(recorder_rate),
        "recorder_mb_per_s": round(recorder_rate * payload_bytes / max(1, published * rows_per_batch) / 1e6, 1),
        "publisher_transitions_per_s": round(published * rows_per_batch / publish_span) if publish_span else 0,
        "lost": published - recorded,
        "missing": summary["missing"],
        "duplicates": summary["duplicates"],
        "quarantined": summary["quarantined"],
        "raw_mcap_write_transitions_per_s": round(raw_rate),
        "write_ratio": _sig(recorder_rate / raw_rate) if raw_rate else 0.0,
        "read_mb_per_s": round(rates.archive_mb_per_s, 1),
        "raw_read_mb_per_s": round(rates.raw_mb_per_s, 1),
        "read_ratio": _sig(rates.ratio),
        "floor_read_mb_per_s": round(rates.floor_mb_per_s, 1),
        "floor_ratio": _sig(rates.floor_ratio),
    }


def _sig(x: float) -> float:
    """``x`` to 3 significant digits (a ratio of a tiny, loaded run stays > 0 instead of rounding to 0.0)."""
    return float(f"{x:.3g}")


@entry_point("loco bench pipeline")
def main(argv: list[str]) -> int:
    """``loco bench pipeline``: one JSON line."""
    if argv[:1] == ["_publish"]:
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        return _publisher(json.loads(argv[1]))
    cfg = parse(PipelineBenchConfig, argv, "loco bench pipeline", description=__doc__.split("\n\n")[0])
    if cfg.publishers < 1 or cfg.batches < 2 or cfg.envs < 1 or cfg.steps < 1:
        raise UserError("--publishers, --envs, --steps must be >= 1 and --batches >= 2")
    if cfg.out is not None:  # a fresh directory inside it: a recorder resumes whatever it finds
        cfg.out.mkdir(parents=True, exist_ok=True)
        record = run_bench(cfg, Path(tempfile.mkdtemp(prefix="bench-", dir=cfg.out)))
    else:
        with tempfile.TemporaryDirectory(prefix="loco-bench-") as tmp:
            record = run_bench(cfg, Path(tmp))
    print(json.dumps(record), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
