"""The manifest is derived data (RELIABILITY.md promise 31): a run whose ``manifest.json`` was cut in
half (what a SIGKILL during a non-atomic copy or a damaged disk leaves) is still read by ``loco info``
and ``loco learn`` (from its segments, one warning), ``loco reindex`` rebuilds a manifest equal to
the recorder's own (:func:`pipeline.archive.reindex.comparable`: every count a manifest derives from
disk), and a recorder restarted on the run rebuilds it instead of refusing.

One real recording (router, recorder, two collectors on loopback) is made per test module.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.archive.reindex import comparable, reindex
from schemas import RunManifest
from tests.pipeline.test_recorder_harness import (
    REPO,
    Procs,
    collector_args,
    mcap_seqs,
    read_manifest,
    recorder_args,
    start_router,
    wait_for,
)

RUN = "reidx"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, RunManifest]:
    """A finished real run (2 collectors x 5 batches) and the manifest its recorder wrote."""
    tmp = tmp_path_factory.mktemp("reindex")
    procs = Procs(tmp)
    try:
        router = start_router(procs)
        out = tmp / "runs"
        recorder = procs.start("recorder", *recorder_args(RUN, out, router, "--until-collectors-stop", "2"))
        wait_for(recorder.json_lines, 30, "the recorder to subscribe")
        collectors = [procs.start(f"c{i}", *collector_args(RUN, f"c{i}", router, "--transitions", "100",
                                                           "--seed", str(i))) for i in range(2)]
        for proc in collectors:
            assert proc.wait(60) == 0, proc.stderr
        assert recorder.wait(30) == 0, recorder.stderr
    finally:
        procs.kill_all()
    manifest = read_manifest(out / RUN)
    assert manifest is not None and manifest.finished
    return out / RUN, manifest


def _cut_copy(run: Path, dest: Path) -> Path:
    """A copy of ``run`` whose manifest.json holds only its first half."""
    shutil.copytree(run, dest, ignore=shutil.ignore_patterns("logs", ".lock"))
    text = (dest / "manifest.json").read_text()
    (dest / "manifest.json").write_text(text[: len(text) // 2])
    with pytest.raises(ValueError):
        json.loads((dest / "manifest.json").read_text())
    return dest


def _loco(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd=cwd)


@pytest.mark.timeout(240)
def test_cut_manifest_is_read_by_info_and_learn_and_reindex_rebuilds_it(
        recorded: tuple[Path, RunManifest], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from learners.learn import main as learn_main

    source, original = recorded
    run = _cut_copy(source, tmp_path / RUN)
    on_disk = mcap_seqs(run)
    batches = {cid: len(seqs) for cid, seqs in on_disk.items()}
    assert batches == {"c0": 5, "c1": 5}

    info = _loco("info", str(run), "--json", cwd=tmp_path)  # reads the segments: every batch counted
    summary = json.loads(info.stdout)
    assert {cid: c["batches"] for cid, c in summary["collectors"].items()} == batches
    assert summary["totals"]["transitions"] == sum(a.transitions for a in original.collectors.values())
    lines = info.stderr.strip().splitlines()  # exit 1, one line: the manifest is damaged, and how to fix it
    assert info.returncode == 1 and len(lines) == 1 and "manifest.json is unreadable" in lines[0], info.stderr
    assert "loco reindex" in lines[0] and "Traceback" not in info.stderr

    code = learn_main([str(run), "--variant", "bnn", "--steps", "2", "--eval-every", "1",
                       "--checkpoints", str(tmp_path / "ck"), "--no-progress"])
    captured = capsys.readouterr()
    assert code == 0, captured.err[-2000:]
    warnings = [ln for ln in captured.err.splitlines() if "manifest.json is unreadable" in ln]
    assert len(warnings) == 1 and "loco reindex" in warnings[0]
    assert json.loads(captured.out.strip().splitlines()[-1])["iteration"] == 2

    done = _loco("reindex", str(run), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["written"] and result["batches"] == 10 and result["missing"] == 0
    rebuilt = RunManifest.from_json((run / "manifest.json").read_text())
    assert comparable(rebuilt) == comparable(original)
    assert rebuilt.created_unix_ns == original.created_unix_ns  # stored beside the recorder's config
    assert any("rebuilt by `loco reindex`" in e for e in rebuilt.errors)
    again = _loco("info", str(run), cwd=tmp_path)
    assert again.returncode == 0, again.stderr


@pytest.mark.timeout(120)
def test_restarted_recorder_rebuilds_a_cut_manifest_instead_of_refusing(
        recorded: tuple[Path, RunManifest], tmp_path: Path) -> None:
    source, original = recorded
    run = _cut_copy(source, tmp_path / "runs" / RUN)
    done = _loco("record", "--run-id", RUN, "--out", str(run.parent), "--no-attach-mjcf", "--seconds", "1",
                 "--listen", "tcp/127.0.0.1:0", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "rebuilding it from the segments" in done.stderr and "Traceback" not in done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["exit"] == "seconds" and summary["restored_batches"] == 10
    rebuilt = read_manifest(run)
    assert rebuilt is not None and rebuilt.finished
    assert comparable(rebuilt)["collectors"] == comparable(original)["collectors"]
    assert rebuilt.created_unix_ns == original.created_unix_ns


def test_reindex_dry_run_writes_nothing_and_a_run_lock_refuses_it(
        recorded: tuple[Path, RunManifest], tmp_path: Path) -> None:
    from pipeline.errors import UserError
    from pipeline.runlock import RunLock

    run = _cut_copy(recorded[0], tmp_path / RUN)
    cut = (run / "manifest.json").read_bytes()
    assert reindex(run, dry_run=True)["written"] is False
    assert (run / "manifest.json").read_bytes() == cut
    with RunLock(run, "test"), pytest.raises(UserError, match="being written by test"):
        reindex(run)
    assert (run / "manifest.json").read_bytes() == cut
