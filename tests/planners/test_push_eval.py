"""``loco eval-push`` on a tiny run: survival counts, the rows' fields, the written push.json."""

from __future__ import annotations

import json
from dataclasses import replace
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
    for key in ("controller", "kick", "survival", "n", "rmse_after", "median_hz", "survival_ci95"):
        assert key in saved[0]
    trials = [json.loads(line) for line in (tmp_path / "push_trials.jsonl").read_text().splitlines()]
    assert len(trials) == 8 and {t["trial"] for t in trials} == {0, 1, 2, 3}
    # a rerun resumes: finished trials are skipped, new ones appended
    again = run(replace(cfg, kicks=(4.0,), trials=5))
    assert [(r["kick"], r["n"]) for r in again] == [(4.0, 5)]
    assert len((tmp_path / "push_trials.jsonl").read_text().splitlines()) == 9
    # --no-append starts over
    fresh = run(replace(cfg, kicks=(4.0,), trials=2, append=False))
    assert [(r["kick"], r["n"]) for r in fresh] == [(4.0, 2)]
    assert json.loads((tmp_path / "push.json").read_text()) == fresh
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


def _rows(surv: dict[str, float], kick: float = 0.8, n: int = 4) -> list[dict]:
    """One row per controller with survival ``surv[name]`` from ``n`` trials (multiples of 1/n)."""
    return [summarise(name, "push", kick, [Trial(i < round(s * n), [0.01 * (1 + s)], [0.01 + 0.01 * s])
                                          for i in range(n)], [0] * n) for name, s in surv.items()]


def test_merge_over_training_seeds_gives_the_spread_over_seeds() -> None:
    from planners.push_report import markdown_table, merge_training_seeds

    runs = {0: _rows({"a": 1.0, "b": 0.25}), 1: _rows({"a": 0.5, "b": 0.25}), 2: _rows({"a": 0.75, "b": 0.25})}
    pooled = {r["controller"]: r for r in merge_training_seeds(runs)}
    assert pooled["a"]["survival"] == pytest.approx(0.75) and pooled["a"]["n"] == 12
    assert pooled["a"]["survival_std"] == pytest.approx(np.std([1.0, 0.5, 0.75]))
    assert pooled["a"]["survival_training_seeds"] == [1.0, 0.5, 0.75] and pooled["a"]["training_seeds"] == [0, 1, 2]
    assert pooled["b"]["survival_std"] == 0.0 and pooled["b"]["median_hz_std"] == 0.0
    assert pooled["a"]["rmse_after_std"] > 0.0
    table = markdown_table([*pooled.values(), *_rows({"expert": 0.5})])
    assert "| a | 0.80 | 0.75 ± 0.20 | 12 |" in table and "3 training seeds |" in table
    assert "| expert | 0.80 | 0.50 ± 0.00 | 4 |" in table and "eval seed groups |" in table
    with pytest.raises(ValueError, match="expected"):
        merge_training_seeds({0: _rows({"a": 1.0}), 1: _rows({"b": 1.0})})


def test_rank_correlation_over_variant_and_seed_points() -> None:
    from planners.push_report import kstep_errors, rank_correlation_points

    runs = {0: _rows({"a": 1.0, "b": 0.625, "c": 0.25, "policy": 0.5}, n=8),
            1: _rows({"a": 0.875, "b": 0.5, "c": 0.0}, n=8)}
    kstep = [{"variant": v, "seed": s, "k": k, "state_err": e * k}
             for (v, s, e) in (("a", 0, 0.1), ("b", 0, 0.3), ("c", 0, 0.9), ("a", 1, 0.2), ("b", 1, 0.5), ("c", 1, 1.5))
             for k in (1, 25)]
    errors = kstep_errors(kstep, 25)
    assert errors[("b", 1)] == pytest.approx(12.5)
    out = rank_correlation_points(runs, errors)
    assert out["n"] == 6 and {(q["variant"], q["seed"]) for q in out["points"]} == {
        (v, s) for v in "abc" for s in (0, 1)}
    assert out["spearman_rho"] == pytest.approx(-1.0) and out["p_value"] < 0.01
    assert out["variants"]["variants"] == ["a", "b", "c"] and out["variants"]["spearman_rho"] == pytest.approx(-1.0)
    # the sign is measured, not assumed: error rising with survival gives +1
    flipped = {key: -e for key, e in errors.items()}
    assert rank_correlation_points(runs, flipped)["spearman_rho"] == pytest.approx(1.0)
    assert np.isnan(rank_correlation_points({0: runs[0]}, {("a", 0): 0.1, ("b", 0): 0.2})["spearman_rho"])
    with pytest.raises(ValueError, match="k = 10"):
        kstep_errors(kstep, 10)


def test_pooling_disjoint_eval_sets_counts_every_trial() -> None:
    from planners.push_report import pool_eval_sets

    a = summarise("a", "push", 0.8, [Trial(i < 3, [0.04], [0.01]) for i in range(4)], [0, 0, 1, 1])
    b = summarise("a", "push", 0.8, [Trial(i < 1, [0.16], [0.02]) for i in range(4)], [0, 0, 1, 1])
    (row,) = pool_eval_sets([a], [b])
    assert row["survival"] == pytest.approx(0.5) and row["n"] == 8 and row["eval_sets"] == 2
    assert row["survival_seeds"] == [1.0, 0.5, 0.5, 0.0]
    assert row["survival_std"] == pytest.approx(np.std([1, 0.5, 0.5, 0]))
    assert row["rmse_after"] == pytest.approx(np.sqrt(0.1)) and row["median_hz"] == pytest.approx(75.0)
    with pytest.raises(ValueError, match="1 of 2 eval sets"):
        pool_eval_sets([a], [])


def test_paired_trials_meet_identical_kicked_states(tmp_path: Path) -> None:
    """Every controller gets the same kicked state per trial (the expert drives until the kick), different
    trials get different states, and the rows carry the paired comparison against the expert."""
    root = tmp_path / "ckpt"
    root.mkdir()
    from planners.options import PlannerOptions

    cfg = PushEvalConfig(checkpoints=root, controllers=("expert", "oracle"), kicks=(0.8,), trials=3, seeds=1,
                         before_s=0.3, after_s=0.1, out=tmp_path, oracle_preset="oracle_fast", label=":tiny",
                         planner=PlannerOptions(horizon=2, samples=6, policy_trajectories=2, elites=2))
    rows = run(cfg)
    trials = [json.loads(line) for line in (tmp_path / "push_trials.jsonl").read_text().splitlines()]
    by = {(t["controller"], t["trial"]): t for t in trials}
    for i in range(3):
        a, b = by[("expert", i)], by[("oracle:tiny", i)]
        assert a["state_sha"] == b["state_sha"] and a["phase"] == b["phase"] and a["side"] == b["side"]
        assert a["before_steps"] == b["before_steps"]
    assert len({by[("expert", i)]["state_sha"] for i in range(3)}) == 3
    oracle = next(r for r in rows if r["controller"] == "oracle:tiny")
    assert oracle["vs_expert"]["n"] == 3 and 0.0 < oracle["vs_expert"]["mcnemar_p"] <= 1.0
    lo, hi = oracle["survival_ci95"]
    assert lo <= oracle["survival"] <= hi


def test_a_planner_without_a_dreamer_says_what_stood_in(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The oracle over an empty checkpoint root warm-starts from the expert: one warning line per
    controller says so, and every trial record names the component that filled each role."""
    from planners.push_eval import stand_ins

    root = tmp_path / "ckpt"
    root.mkdir()
    cfg = PushEvalConfig(checkpoints=root, controllers=("oracle",), kicks=(0.0,), trials=2, seeds=1,
                         before_s=0.1, after_s=0.1, out=tmp_path, oracle_preset="realtime")
    capsys.readouterr()
    run(cfg)
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("loco eval-push: warning:")]
    assert warnings == ["loco eval-push: warning: oracle: warm-start policy is the expert (no dreamer checkpoint)"]
    trials = [json.loads(line) for line in (tmp_path / "push_trials.jsonl").read_text().splitlines()]
    assert [t["components"]["warm_policy"] for t in trials] == ["expert", "expert"]
    assert trials[0]["components"]["dynamics"] == "mujoco"
    assert stand_ins({"warm_policy": "dreamer", "value": "zero"}) == ["terminal value is zero (no dreamer checkpoint)"]
    assert stand_ins({"warm_policy": "dreamer", "value": "model-rollout"}) == []


def test_knobs_are_checked_against_the_planners_preset_not_the_drivers(tmp_path: Path) -> None:
    """``--oracle-preset long --knots 4`` is valid for the oracle (H 25) while ``--preset`` (H 3) is not what
    anyone plans with: the expert driving until the kick must not reject it. The knobs reach the oracle, and
    the same knobs over a learned planner's H 3 preset are still one clear error before any trial."""
    from planners.options import PlannerOptions
    from planners.push_eval import mppi_config

    root = tmp_path / "ckpt"
    root.mkdir()
    knobs = PlannerOptions(knots=4, samples=6, policy_trajectories=2, elites=2, std_source="fixed", init_std=0.5)
    cfg = PushEvalConfig(checkpoints=root, controllers=("oracle",), kicks=(0.8,), trials=1, seeds=1,
                         before_s=0.1, after_s=0.04, out=tmp_path, oracle_preset="long", preset="realtime",
                         planner=knobs)
    oracle = mppi_config(cfg, "oracle", 0)
    assert (oracle.horizon, oracle.knots, oracle.std_source, oracle.init_std) == (25, 4, "fixed", 0.5)
    assert mppi_config(cfg, "expert", 0).knots == 0  # the driver: its preset, untouched by the planners' knobs
    rows = run(cfg)
    assert [r["controller"] for r in rows] == ["oracle"] and rows[0]["n"] == 1
    with pytest.raises(UserError, match=r"knots \(4\) must not exceed the horizon \(3\)"):
        run(replace(cfg, controllers=("bnn",), out=tmp_path / "b"))
