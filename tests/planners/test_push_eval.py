"""``loco eval-push`` on a tiny run: survival counts, the rows' fields, the written push.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main as loco
from pipeline.errors import UserError
from planners.push_eval import PushEvalConfig, Trial, disturbance, run, summarise


def test_survival_counts_by_hand() -> None:
    trials = [Trial(True, [0.04, 0.04], [0.01, 0.02]), Trial(False, [0.16], [0.01]), Trial(True, [], [0.02])]
    row = summarise("policy", "push", 0.7, trials, [0, 1, 0])
    assert row["survival"] == pytest.approx(2 / 3) and row["n"] == 3
    assert row["survival_seeds"] == [1.0, 0.0] and row["survival_std"] == pytest.approx(0.5)
    assert row["rmse_after"] == pytest.approx(np.sqrt(0.24 / 3))
    assert row["median_hz"] == pytest.approx(75.0)  # 100, 50, 100, 50 Hz


def test_kicks_are_sideways_of_the_heading() -> None:
    rng = np.random.default_rng(0)
    dv = disturbance("push", 0.8, np.pi / 2, rng)  # heading +y: sideways is ±x
    np.testing.assert_allclose(np.abs(dv), [0.8, 0.0, 0.0], atol=1e-12)
    assert np.linalg.norm(disturbance("command", 0.5, 0.0, rng)) == pytest.approx(0.5)


def test_tiny_push_run_counts_survivors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No kick: every trial survives; a 4 m/s kick fells every one; push.json holds both rows.
    (An empty checkpoint root: the shipped expert is found in the package.)"""
    root = tmp_path / "ckpt"
    root.mkdir()
    cfg = PushEvalConfig(checkpoints=root, controllers=("expert",), kicks=(0.0, 4.0), trials=4, seeds=2,
                         before_s=0.3, after_s=0.8, out=tmp_path)
    rows = run(cfg)
    by_kick = {r["kick"]: r for r in rows}
    assert by_kick[0.0]["survival"] == 1.0 and by_kick[0.0]["n"] == 4
    assert by_kick[4.0]["survival"] == 0.0 and by_kick[4.0]["survival_seeds"] == [0.0, 0.0]
    assert by_kick[0.0]["rmse_after"] < by_kick[4.0]["rmse_after"]
    saved = json.loads((tmp_path / "push.json").read_text())
    assert saved == rows
    for key in ("controller", "kick", "survival", "n", "rmse_after", "median_hz"):
        assert key in saved[0]
    # bad input is one line, exit 2
    capsys.readouterr()
    assert loco(["eval-push", "--trials", "0", "--checkpoints", str(root)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_survival_figure_and_table(tmp_path: Path) -> None:
    from planners.push_report import load_rows, markdown_table, survival_figure

    rows = [summarise(name, "push", k, [Trial(k < lim, [0.01], [0.01])] * 2, [0, 1])
            for name, lim in (("expert", 0.75), ("oracle", 0.9)) for k in (0.5, 0.7, 0.8, 1.0)]
    (tmp_path / "push.json").write_text(json.dumps(rows))
    loaded = load_rows(tmp_path / "push.json")
    png = survival_figure(loaded, tmp_path / "fig" / "push_survival.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = markdown_table(loaded)
    assert table.count("\n") == 2 + 8 - 1 and "| oracle | 0.80 | 1.00 ± 0.00 | 2 |" in table
    (tmp_path / "bad.json").write_text(json.dumps([{"kick": 1}]))
    with pytest.raises(ValueError, match="eval-push rows"):
        load_rows(tmp_path / "bad.json")


def test_rank_correlation_of_survival_and_error() -> None:
    from planners.push_report import rank_correlation

    rows = [summarise(n, "push", 0.8, [Trial(i < s, [], [0.01]) for i in range(4)], [0] * 4)
            for n, s in (("a", 4), ("b", 3), ("c", 1), ("policy", 2))]
    out = rank_correlation(rows, {"a": 0.1, "b": 0.2, "c": 0.9})
    assert out["variants"] == ["a", "b", "c"] and out["spearman_rho"] == pytest.approx(-1.0)
    assert np.isnan(rank_correlation(rows, {"a": 0.1, "b": 0.2})["spearman_rho"])


def test_eval_push_takes_the_run_folder(tmp_path: Path) -> None:
    from planners.push_eval import PushEvalConfig, with_run_folder

    run = tmp_path / "runs" / "r1"
    run.mkdir(parents=True)
    cfg = with_run_folder(PushEvalConfig(run=run))
    assert cfg.checkpoints == run / "checkpoints" and cfg.out == run / "eval"
    assert with_run_folder(PushEvalConfig()).checkpoints == Path("checkpoints")
    with pytest.raises(UserError, match="not a run folder"):
        with_run_folder(PushEvalConfig(run=tmp_path / "nope"))
