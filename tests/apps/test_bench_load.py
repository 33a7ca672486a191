"""``loco bench load``: real collectors through ``loco launch``; what they published is what is on disk."""

from __future__ import annotations

import json

import pytest

from apps.bench_load import main


@pytest.mark.timeout(120)
def test_two_collectors_for_three_seconds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--collectors", "2", "--envs", "2", "--seconds", "3"]) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert record["bench"] == "load" and record["collectors"] == 2
    assert record["published"] > 0 and record["recorded"] == record["published"]
    assert record["recorded_ratio"] == 1.0 and record["lost_batches"] == 0 and record["missing"] == 0
    assert record["sustained_transitions_per_s"] == pytest.approx(record["recorded"] / 3, rel=1e-3)
    assert 0 < record["recorder_peak_rss_mb"] < 600 and record["disk_bytes_per_row"] > 0


def test_bad_arguments_are_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--seconds", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seconds" in err[0]
