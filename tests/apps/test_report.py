"""`loco report`: figures and tables from eval, plan and training outputs."""

import json
from pathlib import Path

import numpy as np

from apps.report import build_report, fmt


def make_run(root: Path) -> Path:
    run = root / "r1"
    (run / "eval").mkdir(parents=True)
    (run / "plan").mkdir()
    kstep = [
        {"variant": v, "seed": s, "k": k, "base_pos_err": 0.001 * k * (2 if v == "bnn" else 1), "state_err": 0.1 * k}
        for v in ("bnn", "lnn_fd") for s in (0, 1) for k in (1, 5, 10)
    ]
    (run / "eval" / "eval.json").write_text(json.dumps({
        "kstep": kstep, "physics": [{"variant": "lnn_fd", "seed": 0, "mass_rel_frob": 0.5, "spd_fraction": 1.0,
                                     "energy_residual_rms": 2.0, "true_energy_residual_rms": 1.5}],
        "sample_efficiency": [{"variant": "bnn", "n_train": n, "test_one_step_err": 1.0 / n} for n in (100, 1000)],
        "claims": {"lnn_fd_vs_bnn_25_step": {"holds": False, "reduction": -1.0}},
    }))
    for v in ("bnn", "lnn_fd"):
        rec = {"variant": v, "preset": "realtime", "weights": "trained", "rmse_lin_vel_xy": 0.2, "rmse_yaw_rate": 0.3,
               "fall_rate": 0.0, "return_mean": 1.0, "median_hz": 60.0, "p25_hz": 50.0, "p75_hz": 70.0, "min_hz": 20.0,
               "max_hz": 90.0}
        (run / "plan" / f"plan_{v}_realtime.json").write_text(json.dumps(
            {"record": rec, "control_s": list(np.linspace(0.01, 0.03, 20))}))
    ck = run / "checkpoints" / "bnn" / "0"
    ck.mkdir(parents=True)
    (ck / "metrics.csv").write_text("iteration,val_loss,val_state_err\n0,10,1\n100,1,0.5\n200,0.5,0.3\n")
    return run


def test_report_writes_every_figure_and_parsable_tables(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    summary = build_report(run, run / "report")
    assert set(summary["figures"]) == {"dynamics_loss.png", "prediction_error.png", "controller_hz.png",
                                       "sample_efficiency.png", "planner_tracking.png"}
    for name in summary["figures"]:
        data = (run / "report" / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000
    md = (run / "report" / "report.md").read_text()
    assert "| bnn | 0.002 ± 0 (n=2)" in md
    assert "does not hold" in md
    assert "| lnn_fd | realtime | trained | 0.200 | 0.300 |" in md


def test_report_on_missing_dir_is_user_error(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "report", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1


def test_fmt() -> None:
    assert fmt(float("nan"), 0.0, 0) == "n/a"
    assert fmt(1.23456, 0.1, 3) == "1.23 ± 0.1 (n=3)"


def test_report_carries_the_push_evaluation_with_its_rank_correlation(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    ev = json.loads((run / "eval" / "eval.json").read_text())
    ev["kstep"] += [{"variant": v, "seed": 0, "k": 25, "base_pos_err": 0.1, "state_err": e}
                    for v, e in (("bnn", 0.7), ("lnn_fd", 1.5), ("lnn_id", 10.0))]
    (run / "eval" / "eval.json").write_text(json.dumps(ev))
    rows = [{"controller": c, "kick": k, "survival": s, "survival_std": 0.1, "n": 21, "rmse_after": 0.4,
             "median_hz": 70.0}
            for c, base in (("expert", 0.9), ("bnn", 0.8), ("lnn_fd", 0.6), ("lnn_id", 0.3))
            for k, s in ((0.7, base), (1.0, base / 3))]
    (run / "eval" / "push.json").write_text(json.dumps(rows))
    summary = build_report(run, run / "report")
    assert "push_survival.png" in summary["figures"] and summary["sections"]["push"]
    assert (run / "report" / "push_survival.png").read_bytes().startswith(b"\x89PNG")
    md = (run / "report" / "report.md").read_text()
    assert "## Push recovery" in md and "| lnn_id | 1.00 | 0.10 ± 0.10 | 21 |" in md
    # lower open-loop error, higher survival, for all three learned variants: rho = -1
    assert '"spearman_rho": -1.0' in md
    (run / "eval" / "push.json").write_text("[{\"kick\": 1}]")
    import pytest

    from pipeline.errors import UserError

    with pytest.raises(UserError, match="unreadable eval-push rows"):
        build_report(run, run / "report")


def test_report_carries_bnn_obs_obs_err_and_sample_efficiency_tables(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    ev = json.loads((run / "eval" / "eval.json").read_text())
    for r in ev["kstep"]:
        r["obs_err"] = 0.2 * r["k"]
    ev["kstep"] += [{"variant": "bnn_obs", "seed": s, "k": k, "state_err": float("nan"), "obs_err": 0.3 * k}
                    for s in (0, 1) for k in (1, 5, 10)]
    ev["sample_efficiency"] += [{"variant": "bnn_obs", "n_train": 100, "test_one_step_err": float("nan"),
                                 "obs_err_k": 0.75}]
    ev["claims"]["bnn_obs_vs_bnn_on_observation"] = {"metric": "obs_err", "k1": {"ratio_bnn_obs_to_bnn": 1.5}}
    (run / "eval" / "eval.json").write_text(json.dumps(ev))
    build_report(run, run / "report")
    md = (run / "report" / "report.md").read_text()
    assert "normalised observation error" in md and "| bnn_obs | n/a | n/a | n/a |" in md
    assert "| bnn_obs | 0.3 ± 0 (n=2) | 1.5 ± 0 (n=2) | 3 ± 0 (n=2) |" in md
    assert "| bnn_obs | 100 | n/a | 0.75 ± 0 |" in md
    assert "`bnn_obs_vs_bnn_on_observation`: measured" in md
