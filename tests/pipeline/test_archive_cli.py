"""``loco info`` / ``loco recover`` / ``loco export`` and the archive benchmark functions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pytest
import torch  # noqa: F401 - imported at collection, so the bench test times reading, not importing

from pipeline.archive import bench, export, info, recover
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import synthetic_payloads, write_synthetic_run
from pipeline.archive.writer import WriterConfig
from schemas import CollectorAccount, RunManifest


def _manifest(run_dir: Path, segments: list[str]) -> None:
    manifest = RunManifest(
        run_id="run-1", created_unix_ns=1, git_rev="abc", ctrl_dt=0.02, sim_dt=0.005, obs_dim=42,
        collectors={
            "c0": CollectorAccount(received=4, missing=2, gaps=((2, 3),), transitions=40, last_seq=5, stopped=True),
            "c1": CollectorAccount(received=6, transitions=60, last_seq=5, stopped=True),
            "c9": CollectorAccount(lost=True),
        },
        segments=segments, finished=True,
    )
    (run_dir / "manifest.json").write_text(manifest.to_json())


def test_info_json_counts_match_what_was_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = WriterConfig(attach_mjcf=False, chunk_size=8 * 1024, rotate_bytes=40_000)
    written, _ = write_synthetic_run(tmp_path, "run-1", batches=6, config=config, skip={"c0": [2, 3]}, quarantine=3)
    _manifest(tmp_path, [s.path.name for s in written.segments])
    assert info.main([str(tmp_path), "--json"]) == 0
    out = capsys.readouterr()
    summary = json.loads(out.out)
    assert out.err == ""
    t = summary["totals"]
    assert t["segments"] == len(written.segments) >= 2 and summary["complete"] and summary["run_id"] == "run-1"
    assert t["batches"] == 10 and t["transitions"] == written.transitions == 100
    assert t["events"] == len(written.events) and t["quarantined"] == 3
    assert t["episodes"] == 2 * 2 * 5  # 2 collectors x 2 envs x ceil(30 / 7) episodes
    assert t["compressed_bytes"] > 0 and t["compression_ratio"] == pytest.approx(
        t["uncompressed_bytes"] / t["compressed_bytes"], rel=1e-3)
    assert t["messages"] == sum(s.messages for s in written.segments)
    assert t["bytes"] == sum(s.path.stat().st_size for s in written.segments)
    assert summary["schema_versions"] == {"v2": 10}
    c0 = summary["collectors"]["c0"]
    assert c0["gaps"] == [[2, 3]] and c0["missing"] == 2 and c0["batches"] == 4 and c0["quarantined"] == 2
    assert c0["manifest"]["gaps"] == [[2, 3]] and c0["first_seq"] == 0 and c0["last_seq"] == 5
    assert summary["collectors"]["c1"]["gaps"] == [] and summary["collectors"]["c9"]["batches"] == 0
    assert summary["events"] == {"episode_end": t["events"] - 2, "stop": 2}
    assert sorted(summary["quarantine_reasons"]) == [f"transition batch: junk {i}" for i in range(3)]

    assert info.main([str(tmp_path)]) == 0
    table = capsys.readouterr().out
    assert "run-1-0000.mcap" in table and "2-3" in table and "transitions 100" in table


def test_info_reports_segments_missing_from_disk(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    written, _ = write_synthetic_run(tmp_path, "run-1", batches=2)
    _manifest(tmp_path, [written.segments[0].path.name, "run-1-0001.mcap"])
    assert info.main([str(tmp_path), "--json"]) == 1
    out = capsys.readouterr()
    assert json.loads(out.out)["errors"] == ["run-1-0001.mcap: listed in manifest.json, missing on disk"]
    assert out.err.startswith("loco info: error: run-1-0001.mcap: listed in manifest.json") and out.err.count("\n") == 1


def test_seq_gaps() -> None:
    assert info.seq_gaps([0, 1, 2]) == ([], 0, 0)
    assert info.seq_gaps([1, 1, 4, 5], last_seq=8) == ([(0, 0), (2, 3), (6, 8)], 6, 1)
    assert info.seq_gaps([]) == ([], 0, 0)


def test_recover_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    written, _ = write_synthetic_run(tmp_path / "r", "r", batches=4, config=WriterConfig(attach_mjcf=False,
                                                                                        chunk_size=4096))
    path = written.segments[0].path
    assert recover.main([str(path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["lost"] is False and result["complete_input"] and result["messages"] == written.segments[0].messages
    assert Path(result["output"]) == path.with_name("r-0000.recovered.mcap")
    assert open_run(tmp_path / "r").segments == (path.with_name("r-0000.recovered.mcap"),)  # stands in for it
    assert recover.main([str(path)]) == 2  # output exists
    assert "exists" in capsys.readouterr().err
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert recover.main([str(cut), "-o", str(tmp_path / "fixed.mcap")]) == 1
    out = capsys.readouterr()
    assert "dropped" in out.out and len(out.err.strip().splitlines()) == 1
    assert recover.main([str(cut), "-o", str(cut)]) == 2


def test_export_partitions_filter_by_collector_and_episode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    written, _ = write_synthetic_run(tmp_path / "run-1", batches=6)
    assert export.main([str(tmp_path / "run-1"), "--episode-bucket-size", "4", "--no-progress"]) == 0
    result = json.loads(capsys.readouterr().out)
    out = Path(result["out"])
    assert out == tmp_path / "run-1" / "parquet" and result["rows"] == written.transitions == 120
    assert {p.name for p in out.iterdir()} == {"collector_id=c0", "collector_id=c1"}
    assert {p.name for p in (out / "collector_id=c0").iterdir()} == {"episode_bucket=0", "episode_bucket=1",
                                                                     "episode_bucket=2"}
    data = ds.dataset(out, format="parquet", partitioning=ds.partitioning(export.PARTITION_SCHEMA, flavor="hive"))
    c1 = data.to_table(filter=ds.field("collector_id") == "c1")
    assert c1.num_rows == 60 and set(c1["collector_id"].to_pylist()) == {"c1"}
    assert c1.schema.field("obs").type == pa.list_(pa.float32(), 42)
    bucket = data.to_table(filter=(ds.field("collector_id") == "c0") & (ds.field("episode_bucket") == 1))
    assert set(bucket["episode_id"].to_pylist()) == {4, 5, 6, 7}
    want = open_run(tmp_path / "run-1").read_columns(["obs", "episode_id", "step"], collectors=["c1"])
    order = np.lexsort((want["step"], want["episode_id"]))  # (episode_id, step) identifies a row
    got = c1.sort_by([("episode_id", "ascending"), ("step", "ascending")])
    np.testing.assert_array_equal(np.stack(got["obs"].to_numpy(zero_copy_only=False)), want["obs"][order])
    assert data.schema.metadata[b"loco.obs_dim"] == b"42"
    assert export.main([str(tmp_path / "run-1"), "--no-progress"]) == 2  # exists
    assert "not empty" in capsys.readouterr().err

    segment = written.segments[0].path  # a damaged run: strict export fails and leaves nothing behind
    segment.write_bytes(segment.read_bytes()[: segment.stat().st_size // 2])
    assert export.main([str(tmp_path / "run-1"), "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert "cut off" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / ".x.partial").exists()
    assert export.main([str(tmp_path / "run-1"), "--out", str(tmp_path / "x"), "--no-progress", "--lenient"]) == 0
    assert 0 < json.loads(capsys.readouterr().out)["rows"] < 120


def test_bench_functions_report_positive_rates(tmp_path: Path) -> None:
    payloads = synthetic_payloads(4, collector_ids=("c0", "c1"), envs=2, steps=4)
    assert bench.raw_mcap_write_rate([p for _, p in payloads], directory=tmp_path) > 0
    assert bench.archive_write_rate(payloads, directory=tmp_path) > 0
    write_synthetic_run(tmp_path / "run", "run", batches=3)
    rates = bench.read_rates(tmp_path / "run", repeats=1)
    assert rates.archive_mb_per_s > 0 and rates.raw_mb_per_s > 0 and rates.floor_mb_per_s > 0


def test_read_rates_are_segment_bytes_over_the_best_time_of_each_reader(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With a fake timer (floor, raw, archive take 1, 2, 4 s in the first round and half that in the
    second): each rate is the run's segment bytes / 1e6 over its best time, and the ratios are the
    inverse time ratios, archive / raw = 0.5 and archive / floor = 0.25. The readers really run."""
    write_synthetic_run(tmp_path / "run", "run", batches=3)
    size = sum(p.stat().st_size for p in (tmp_path / "run").glob("*.mcap"))
    seconds = iter([1.0, 2.0, 4.0, 0.5, 1.0, 2.0])  # interleaved: floor, raw, archive per round
    ran: list[str] = []

    def fake_timed(fn) -> float:
        fn()
        ran.append(fn.__name__)
        return next(seconds)

    monkeypatch.setattr(bench, "_timed", fake_timed)
    rates = bench.read_rates(tmp_path / "run", repeats=2)
    assert ran == ["floor", "raw", "archive"] * 2
    assert rates.floor_mb_per_s == pytest.approx(size / 1e6 / 0.5)
    assert rates.raw_mb_per_s == pytest.approx(size / 1e6 / 1.0)
    assert rates.archive_mb_per_s == pytest.approx(size / 1e6 / 2.0)
    assert rates.ratio == pytest.approx(0.5) and rates.floor_ratio == pytest.approx(0.25)


def test_recover_is_not_a_dead_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """After `loco recover`, info, export and the learners' reader use the recovered copy in place."""
    from learners.dataset import load_columns

    written, _ = write_synthetic_run(tmp_path / "run-1", batches=6, config=WriterConfig(chunk_size=4096))
    segment = written.segments[0].path
    segment.write_bytes(segment.read_bytes()[: segment.stat().st_size * 2 // 3])  # a crash mid-write
    with pytest.raises(Exception, match=f"run `loco recover {segment}`"):
        open_run(tmp_path / "run-1").read_columns(["step"])
    assert recover.main([str(segment)]) == 1  # recovered with loss
    capsys.readouterr()
    run = open_run(tmp_path / "run-1")
    assert run.segments[0] == segment.with_name(f"{segment.stem}.recovered.mcap")
    rows = len(run.read_columns(["step"])["step"])  # strict read works now
    assert 0 < rows < written.transitions
    assert info.main([str(tmp_path / "run-1"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["segments"][0]["recovered"] is True and not summary["segments"][0]["error"]
    cols, _ = load_columns(tmp_path / "run-1")  # what `loco learn` reads
    assert len(cols["step"]) == rows
    assert export.main([str(tmp_path / "run-1"), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == rows
