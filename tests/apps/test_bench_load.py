"""``loco bench load``: real collectors through ``loco launch``; what they published is what is on disk."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from apps.bench_load import main


@pytest.mark.timeout(120)
def test_two_collectors_for_three_seconds(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """What the bench reports as recorded is what a reader gets back from the run on disk (counted
    independently of the manifest the bench reads), and equals what the collectors published."""
    from pipeline.archive.reader import open_run

    assert main(["--collectors", "2", "--envs", "2", "--seconds", "3", "--out", str(tmp_path)]) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert record["bench"] == "load" and record["collectors"] == 2
    assert record["published"] > 0 and record["recorded"] == record["published"]
    assert record["recorded_ratio"] == 1.0 and record["lost_batches"] == 0 and record["missing"] == 0
    (run_dir,) = tmp_path.glob("bench-load-*/load")  # --out keeps the recording
    on_disk = sum(b.num_rows for _, b in open_run(run_dir).iter_batches())
    assert on_disk == record["recorded"]
    assert record["disk_bytes"] == sum(p.stat().st_size for p in run_dir.glob("*.mcap"))
    assert record["sustained_transitions_per_s"] > 0 and 0 < record["recorder_peak_rss_mb"] < 600


def test_bad_arguments_are_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--seconds", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seconds" in err[0]
