"""``loco replay``: a recording published back onto the bus and recorded again is the same data."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa

from apps.replay import main
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.bus import free_port, tcp_endpoint

REPO = Path(__file__).resolve().parents[2]


def _batches(run_dir: Path) -> set[tuple[str, int, int, str]]:
    """(collector, seq, rows, sha256 of the columns) of every batch."""
    out = set()
    for header, batch in open_run(run_dir).iter_batches():
        plain = batch.replace_schema_metadata(None)  # the header (with its run id) lives in the metadata
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, plain.schema) as writer:
            writer.write_batch(plain)
        out.add((header.collector_id, header.seq, batch.num_rows, hashlib.sha256(sink.getvalue()).hexdigest()))
    return out


def _events(run_dir: Path) -> list[tuple[str, str, str]]:
    return sorted((e.collector_id, e.kind, json.dumps(e.data, sort_keys=True)) for e in open_run(run_dir).iter_events())


def test_replay_then_record_gives_the_same_batches_and_events(tmp_path: Path, capsys) -> None:
    source = tmp_path / "src" / "orig"
    write_synthetic_run(source, "orig", collectors=("c0", "c1"), batches=5, envs=2, steps=4, episode_len=6)
    endpoint = tcp_endpoint(free_port())
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    recorder = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "record", "--run-id", "copy", "--out", str(tmp_path / "runs"),
         "--until-collectors-stop", "2", "--no-attach-mjcf", "--mode", "peer", "--listen", endpoint, "--connect",
         "--seconds", "90"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)
        assert recorder.poll() is None, recorder.communicate()
        code = main([str(source), "--run-id", "copy", "--mode", "peer", "--connect", endpoint, "--listen",
                     "--no-progress", "--linger-s", "20"])
        assert code == 0
        result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        _, err = recorder.communicate(timeout=60)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    assert recorder.returncode == 0, err
    assert result["acked"] == {"c0": True, "c1": True}
    assert result["batches"] == 10 and result["run_id"] == "copy"
    copy = tmp_path / "runs" / "copy"
    assert _batches(copy) == _batches(source)  # identical (collector, seq, rows) and the same columns
    assert _events(copy) == _events(source)  # the same events (kinds and data)
    for header, _ in open_run(copy).iter_batches():
        assert header.run_id == "copy"


def test_replay_refuses_its_own_run_id(tmp_path: Path, capsys) -> None:
    source = tmp_path / "orig"
    write_synthetic_run(source, "orig", batches=1)
    assert main([str(source), "--run-id", "orig"]) == 2
    assert "own id" in capsys.readouterr().err
    assert main([str(tmp_path / "missing")]) == 2
