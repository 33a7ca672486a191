"""Every archive loco has written stays readable (RELIABILITY.md promise 30).

``tests/fixtures/archives/`` holds one small run per layout (see its README): schema v2 batches with
the untyped start events collectors wrote before ``schemas.StartInfo`` (made by the code of that time,
git 2c23a34), the current layout, and schema v1 batches. Each is read by ``loco info``,
``Run.iter_events()``, ``loco export``, ``loco view`` and ``loco learn`` (in-process entry points,
the same ``main(argv)`` the ``loco`` command runs), and must read back as ``expected.json`` says.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.archive.info import summarize
from pipeline.archive.reader import open_run
from schemas import START_KEYS
from schemas.events import LEGACY_START_KEYS

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "archives"
EXPECTED: dict[str, dict] = json.loads((FIXTURES / "expected.json").read_text())
NAMES = sorted(EXPECTED)


def test_the_corpus_holds_every_layout() -> None:
    """One fixture per layout: untyped start events, typed ones, schema v1 and v2 batches."""
    assert {e["start_keys"] for e in EXPECTED.values()} == {"legacy", "typed", None}
    assert {v for e in EXPECTED.values() for v in e["schema_versions"]} == {"v1", "v2"}
    for name in NAMES:
        assert any((FIXTURES / name).glob("*.mcap")), name


@pytest.mark.parametrize("name", NAMES)
def test_fixture_start_events_are_what_their_layout_wrote(name: str) -> None:
    """The raw start events on disk have the key set of their time (the corpus does test old ones)."""
    want = EXPECTED[name]["start_keys"]
    keys = [set(json.loads(bytes(m.data))["data"]) for _, info, m in open_run(FIXTURES / name).iter_raw(("ev",))
            if json.loads(bytes(m.data))["kind"] == "start"]
    if want is None:
        assert keys == []
    else:
        assert len(keys) == 2 and all(k == (LEGACY_START_KEYS if want == "legacy" else START_KEYS) for k in keys)


@pytest.mark.parametrize("name", NAMES)
def test_info_and_iter_events_read_every_fixture(name: str) -> None:
    expected = EXPECTED[name]
    path = FIXTURES / name
    summary = summarize(path)
    assert summary["errors"] == [], summary["errors"]
    assert summary["run_id"] == expected["run_id"]
    assert summary["schema_versions"] == expected["schema_versions"]
    assert summary["events"] == expected["events"]
    for cid, want in expected["collectors"].items():
        got = summary["collectors"][cid]
        assert got["undecodable"] == 0 and got["missing"] == 0 and got["duplicates"] == 0, (cid, got)
        assert {k: got[k] for k in want} == want, cid
        assert (got["manifest"] is not None) == expected["manifest"]
    run = open_run(path)
    events = list(run.iter_events())
    assert Counter(e.kind for e in events) == Counter(expected["events"])
    for event in events:
        if event.kind == "start":  # typed, whatever its age: the layout every batch of the run shares
            layout = event.start.layout
            assert (layout.obs_dim, layout.action_dim, layout.schema_version) == (42, 12, 2)
            assert event.start.policy_id == expected["collectors"][event.collector_id]["policy_id"]
    columns = run.read_columns(["obs", "action", "policy_action", "reward_terms"])
    rows = sum(c["transitions"] for c in expected["collectors"].values())
    assert columns["obs"].shape == (rows, 42) and columns["policy_action"].shape == (rows, 12)


@pytest.mark.parametrize("name", NAMES)
def test_export_view_and_learn_read_every_fixture(name: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from learners.learn import main as learn_main
    from pipeline.archive.export import main as export_main
    from pipeline.view import main as view_main

    expected = EXPECTED[name]
    run = tmp_path / name  # a copy: readers must not need to write next to a fixture
    shutil.copytree(FIXTURES / name, run)
    rows = sum(c["transitions"] for c in expected["collectors"].values())

    assert export_main([str(run), "--out", str(tmp_path / "parquet"), "--no-progress"]) == 0
    exported = pq.read_table(tmp_path / "parquet")  # every column, a v1 run's zero-width one included
    assert exported.num_rows == rows and set(exported.column("collector_id").to_pylist()) == set(expected["collectors"])

    assert view_main([str(run), "--save", str(tmp_path / "view.rrd"), "--max-episodes", "1"]) == 0
    assert (tmp_path / "view.rrd").stat().st_size > 0

    code = learn_main([str(run), "--variant", "bnn", "--steps", "2", "--eval-every", "1",
                       "--checkpoints", str(tmp_path / "ck"), "--no-progress"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["variant"] == "bnn" and result["iteration"] == 2
    assert any((tmp_path / "ck" / "bnn").iterdir())


def test_exported_v1_parquet_reads_back_whole(tmp_path: Path) -> None:
    """A v1 run has no reward terms: its zero-width ``reward_terms`` column reads back (as empty lists)."""
    from pipeline.archive.export import main as export_main

    assert export_main([str(FIXTURES / "v1-batches"), "--out", str(tmp_path / "parquet"), "--no-progress"]) == 0
    table = pq.read_table(tmp_path / "parquet")
    assert table.num_rows == 400 and table.column("reward_terms").to_pylist() == [[]] * 400
