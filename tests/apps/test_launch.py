"""``loco launch`` (router + recorder + K collectors as processes) and ``loco bench pipeline``, end to end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.pipeline.test_recorder_harness import REPO, mcap_seqs, read_manifest


def _loco(*args: str, cwd: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "pipeline.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=cwd, start_new_session=True)


@pytest.mark.timeout(120)
def test_launch_runs_to_completion_and_prints_the_recorders_summary(tmp_path: Path) -> None:
    proc = _loco("launch", "--run-id", "L1", "--out", str(tmp_path / "runs"), "--collectors", "2", "--envs", "2",
                 "--batch", "10", "--transitions", "400", "--no-progress", cwd=tmp_path)
    try:
        out, err = proc.communicate(timeout=100)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    lines = [json.loads(line) for line in out.strip().splitlines()]
    assert lines[0]["launch"] == "L1" and lines[0]["router"].startswith("tcp/127.0.0.1:")
    summary = lines[-1]
    assert summary["exit"] == "collectors_stopped" and summary["transitions"] == 800 and summary["missing"] == 0
    assert summary["stopped"] == ["c0", "c1"] and summary["lost"] == []
    seqs = mcap_seqs(tmp_path / "runs" / "L1")
    assert {cid: sorted(s) for cid, s in seqs.items()} == {"c0": list(range(20)), "c1": list(range(20))}
    assert (tmp_path / "runs" / "L1" / "logs" / "c0.out").is_file()


@pytest.mark.timeout(120)
def test_launch_ctrl_c_shuts_everything_down_cleanly(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "L2"
    proc = _loco("launch", "--run-id", "L2", "--out", str(tmp_path / "runs"), "--collectors", "2", "--envs", "2",
                 "--batch", "10", cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            manifest = read_manifest(run_dir)
            accounts = manifest.collectors.values() if manifest else ()
            if len(accounts) == 2 and all(a.received >= 3 for a in accounts):
                break
            time.sleep(0.2)
        else:
            pytest.fail("no data from the launched collectors")
        proc.send_signal(signal.SIGINT)  # what Ctrl-C sends to the launcher
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["stopped"] == ["c0", "c1"] and summary["missing"] == 0 and summary["lost"] == []
    manifest = read_manifest(run_dir)
    assert manifest is not None and manifest.finished
    seqs = mcap_seqs(run_dir)
    for cid in ("c0", "c1"):
        assert sorted(seqs[cid]) == list(range(manifest.collectors[cid].last_seq + 1))
    assert "c0" in err  # the progress line was shown


@pytest.mark.timeout(120)
def test_bench_pipeline_prints_the_fields(tmp_path: Path) -> None:
    proc = _loco("bench", "pipeline", "--publishers", "2", "--batches", "4", "--envs", "16", "--steps", "16",
                 "--read-repeats", "1", cwd=tmp_path)
    out, err = proc.communicate(timeout=110)
    assert proc.returncode == 0, err
    record = json.loads(out.strip().splitlines()[-1])
    assert record["bench"] == "pipeline" and record["lost"] == 0 and record["batches"] == 8
    assert record["transitions"] == 8 * 256 and record["duplicates"] == 0 and record["quarantined"] == 0
    for name in ("recorder_transitions_per_s", "raw_mcap_write_transitions_per_s", "read_mb_per_s",
                 "raw_read_mb_per_s", "floor_read_mb_per_s"):
        assert record[name] > 0, name
    for name in ("write_ratio", "read_ratio", "floor_ratio"):  # how each is computed: test_archive_cli.py
        assert record[name] > 0, name                        # (fake timings, exact ratios)


@pytest.mark.parametrize("bad", [("--transitions", "0"), ("--envs", "-2"), ("--seconds", "-1"), ("--noise", "-0.5"),
                                 ("--run-id", "bad/id")])
def test_launch_refuses_bad_collector_arguments_before_starting_anything(tmp_path: Path, bad: tuple[str, str]) -> None:
    proc = _loco("launch", "--run-id", "V1", "--out", str(tmp_path / "runs"), *bad, "--no-progress", cwd=tmp_path)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    # nothing started: no run dir, no status line from a child, no process left behind
    assert out == "" and not (tmp_path / "runs").exists() and not list(tmp_path.rglob("*.mcap")), out


def test_launch_refuses_a_tampered_checkpoint_up_front(tmp_path: Path) -> None:
    import shutil

    ckpt = tmp_path / "expert"
    shutil.copytree(REPO / "learners" / "ppo" / "data" / "expert", ckpt)
    weights = next(ckpt.glob("*/weights.pt"))
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    proc = _loco("launch", "--run-id", "V2", "--out", str(tmp_path / "runs"), "--policy", "expert", "--checkpoint",
                 str(ckpt), "--transitions", "100", "--no-progress", cwd=tmp_path)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and "sha256" in err, err
    assert not (tmp_path / "runs").exists()


@pytest.mark.timeout(120)
def test_launch_names_a_dead_recorder_and_exits_non_zero(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "L3"
    proc = _loco("launch", "--run-id", "L3", "--out", str(tmp_path / "runs"), "--collectors", "2", "--envs", "2",
                 "--batch", "10", "--seconds", "30", "--no-progress", cwd=tmp_path)
    try:
        first = json.loads(proc.stdout.readline())
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            manifest = read_manifest(run_dir)
            accounts = manifest.collectors.values() if manifest else ()
            if len(accounts) == 2 and all(a.received >= 2 for a in accounts):
                break
            time.sleep(0.2)
        else:
            pytest.fail("no data from the launched collectors")
        os.kill(first["pids"]["recorder"], signal.SIGKILL)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode != 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["exit"] == "recorder_died" and summary["children"]["recorder"] == -signal.SIGKILL
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("loco launch: recorder exited with signal SIGKILL: "), err
