"""``loco survival-vs-error``: the join of eval-push rows and eval-dynamics k-step rows, its ρ, its
files, its refusals, and ``loco report`` showing it (with the keep-out table)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from apps.report import build_report
from pipeline.errors import UserError
from planners.survival_error import SurvivalErrorConfig, correlate, main

VARIANTS = {"bnn": 1.0, "bnn_act": 0.5, "bnn_si_act": 0.7, "lnn_fd": 2.0, "lnn_fd_act": 0.4}
"""variant -> base k = 25 error; torque-fed ones (bnn, lnn_fd) also get an `actuator` row."""


def _push_row(controller: str, survival: float, kick: float = 0.8) -> dict:
    return {"controller": controller, "kick": kick, "survival": survival, "n": 30, "rmse_after": 0.4,
            "median_hz": 9.0}


def make_grid(root: Path, sign: float = -1.0) -> tuple[list[str], Path]:
    """Three seeds' eval-push folders and one eval.json; survival falls with the *actuator* error
    (``sign`` -1) across 15 points; the torque models' small logged-input errors go with the lowest survival."""
    push, kstep = [], []
    for seed in (0, 1, 2):
        rows = [_push_row("expert", 0.4), _push_row("bnn:H3+V", 0.99), _push_row("bnn:H3+mr25", 0.01, kick=1.0)]
        for v, e in VARIANTS.items():
            err = e * (1 + 0.1 * seed)
            surv = 0.5 + sign * 0.1 * err
            rows.append(_push_row(f"{v}:H3+mr25", surv))
            if v in ("bnn", "lnn_fd"):
                kstep.append({"variant": v, "seed": seed, "k": 25, "drive": "actuator", "state_err": err})
                kstep.append({"variant": v, "seed": seed, "k": 25, "drive": "input", "state_err": 0.05 * err})
            else:
                kstep.append({"variant": v, "seed": seed, "k": 25, "drive": "input", "state_err": err})
            kstep.append({"variant": v, "seed": seed, "k": 50, "drive": "input", "state_err": 5.0})
        d = root / f"s{seed}"
        d.mkdir(parents=True)
        (d / "push.json").write_text(json.dumps(rows))
        push.append(f"{seed}={d}")
    (root / "kstep").mkdir()
    (root / "kstep" / "eval.json").write_text(json.dumps({"kstep": kstep}))
    return push, root / "kstep" / "eval.json"


def test_rho_over_points_uses_the_planners_drive_and_label(tmp_path: Path) -> None:
    push, kstep = make_grid(tmp_path)
    res = correlate(SurvivalErrorConfig(push=tuple(push), kstep=kstep, out=tmp_path / "o"))
    assert res["n"] == 15 and res["variants"]["n"] == 5
    assert res["spearman_rho"] == pytest.approx(-1.0) and res["p_value"] < 1e-6
    assert res["variants"]["spearman_rho"] == pytest.approx(-1.0)
    bnn0 = next(q for q in res["points"] if q["variant"] == "bnn" and q["seed"] == 0)
    assert bnn0["error"] == pytest.approx(1.0) and bnn0["mean_survival"] == pytest.approx(0.4)  # not H3+V, not 1.0 m/s
    # the logged-input rows of the torque models are ordered against survival: rho is no longer -1
    res_in = correlate(SurvivalErrorConfig(push=tuple(push), kstep=kstep, out=tmp_path / "o", drive="input"))
    assert res_in["spearman_rho"] > -0.5
    flipped = tmp_path / "flip"
    push_f, kstep_f = make_grid(flipped, sign=+1.0)
    assert correlate(SurvivalErrorConfig(push=tuple(push_f), kstep=kstep_f, out=tmp_path / "o"))[
        "spearman_rho"] == pytest.approx(1.0)


def test_cli_writes_json_and_png_and_the_report_shows_them(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    push, kstep = make_grid(tmp_path / "g")
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    (run / "eval" / "other.txt").write_text("kept")
    assert main(["--push", *push, "--kstep", str(kstep), "--out", str(run / "eval")]) == 0
    line = json.loads(capsys.readouterr().out)
    assert line["n"] == 15 and line["spearman_rho"] == pytest.approx(-1.0)
    assert (run / "eval" / "other.txt").read_text() == "kept"  # --out's other files are left alone
    assert (run / "eval" / "survival_vs_error.png").read_bytes().startswith(b"\x89PNG")
    assert not list((run / "eval").glob(".*partial"))
    keep = [{"controller": c, "task": "keepout", "kick": 0.0, "survival": s, "n": 10, "survived": int(10 * s),
             "rmse_after": 0.1, "median_hz": 15.0, "inside_fraction": f}
            for c, s, f in (("expert", 1.0, 0.195), ("bnn:H3+mr25", 0.9, 0.0))]
    (run / "eval" / "keepout.json").write_text(json.dumps(keep))
    summary = build_report(run, run / "report")
    assert "survival_vs_error.png" in summary["figures"]
    assert (run / "report" / "survival_vs_error.png").read_bytes().startswith(b"\x89PNG")
    md = (run / "report" / "report.md").read_text()
    assert "Spearman ρ over (variant, seed) points: -1.00" in md and "| lnn_fd_act | 2 | 0.480 |" in md
    assert "| expert | 10 | 0 | 19.5 % |" in md and "| bnn:H3+mr25 | 10 | 1 | 0.0 % |" in md
    (run / "eval" / "keepout.json").write_text('[{"controller": "x", "kick": 0, "survival": 1}]')
    with pytest.raises(UserError, match="unreadable keep-out rows"):
        build_report(run, run / "report")


@pytest.mark.parametrize("args, says", [
    (["--push", "0:dir"], "expected SEED=DIR"),
    (["--push", "0=NOPE"], "no push.json"),
    (["--k", "7"], "no k-step rows at k = 7"),
    (["--label", ":nothing"], "only 0 (variant, seed) points"),
])
def test_bad_input_is_one_line_exit_2(tmp_path: Path, args: list[str], says: str) -> None:
    push, kstep = make_grid(tmp_path / "g")
    argv = {"--push": push, "--kstep": [str(kstep)], "--out": [str(tmp_path / "o")]}
    for i in range(0, len(args), 2):
        argv[args[i]] = [args[i + 1].replace("NOPE", str(tmp_path / "nope"))]
    flat = [x for k, v in argv.items() for x in (k, *v)]
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "survival-vs-error", *flat],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], lines
    assert not (tmp_path / "o").exists()  # nothing written on refusal
