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


_COUNTS_SIGINTS = """
import signal, sys, time
seen = []
signal.signal(signal.SIGINT, lambda *_: seen.append(time.monotonic()))
print("ready", flush=True)
while not seen:
    time.sleep(0.01)
print("asked", flush=True)
time.sleep(1.0)  # lingers like a collector waiting for the recorder's last confirmation
print(len(seen), flush=True)
"""


def test_stop_child_does_not_signal_twice_a_child_already_asked_to_stop(tmp_path: Path) -> None:
    """The launcher sends every collector one SIGINT, then waits for each: a second SIGINT at once is a
    collector's hard stop (its linger for the recorder's last confirmation cut short, the ring spooled,
    exit 3), the flake of ``test_launch_ctrl_c_shuts_everything_down_cleanly``. The child counts them."""
    from apps.launch import Child, stop_child

    out_path, err_path = tmp_path / "c.out", tmp_path / "c.err"
    out, err = open(out_path, "wb"), open(err_path, "wb")  # noqa: SIM115 - closed by stop_child
    proc = subprocess.Popen([sys.executable, "-c", _COUNTS_SIGINTS], stdout=out, stderr=err)
    child = Child("c0", proc, out_path, err_path, (out, err))
    deadline = time.monotonic() + 30
    while b"ready" not in out_path.read_bytes() and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    while b"asked" not in out_path.read_bytes() and time.monotonic() < deadline:  # handled (no coalescing)
        time.sleep(0.02)
    assert stop_child(child, 20.0, signalled=True) == 0
    assert out_path.read_text().split() == ["ready", "asked", "1"]  # one SIGINT, and it finished its linger
