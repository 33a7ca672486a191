"""``loco report runs/<id>``: ``report.md`` with figures and tables from what the pipeline wrote.

Reads the run's ``manifest.json`` (data provenance), ``eval/eval.json`` (``loco eval-dynamics``),
the training ``metrics.csv`` of every checkpoint under ``checkpoints/`` and ``plan/plan_*.json``
(``loco plan``), and writes under ``<run>/report/``:

* ``dynamics_loss.png``: normalised validation dynamics loss against iterations (log scale);
* ``prediction_error.png``: k-step open-loop prediction error against the horizon;
* ``controller_hz.png``: controller frequency per variant as a candle plot (min, quartiles, max);
* ``sample_efficiency.png``: validation error against training transitions (if measured);
* ``planner_tracking.png``: tracking RMSE per variant;
* ``push_survival.png`` / ``command_survival.png``: ``loco eval-push`` survival (``eval/push.json``,
  ``eval/command.json``), with the keep-out task's table (``eval/keepout.json``) beside them;
* ``survival_vs_error.png``: planner survival against open-loop k-step error over variants and
  training seeds (``eval/survival_vs_error.json`` of ``loco survival-vs-error``);
* ``report.md``: every metric as mean ± std over seeds, the claims checked, the data manifest.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tyro.conf import Positional

from learners.registry import EVAL_VARIANTS
from pipeline.cliutil import atomic_dir, entry_point, parse
from pipeline.errors import UserError
from pipeline.provenance import git_rev

FIGURES = ("dynamics_loss.png", "prediction_error.png", "controller_hz.png", "sample_efficiency.png",
           "planner_tracking.png", "push_survival.png", "command_survival.png", "survival_vs_error.png")
"""Every figure the report can draw (written only when it has data)."""


@dataclass(frozen=True)
class ReportConfig:
    """Write report.md and figures for a run directory."""

    run: Positional[Path]
    """The run directory (``runs/<id>``)."""
    out: Path | None = None
    """Output directory (default ``<run>/report``)."""


def _mean_std(values: Iterable[float]) -> tuple[float, float, int]:
    arr = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return float("nan"), float("nan"), 0
    return float(arr.mean()), float(arr.std(ddof=0)), int(arr.size)


def fmt(mean: float, std: float, n: int) -> str:
    """``mean ± std (n)`` with a sensible number of digits."""
    if n == 0 or not math.isfinite(mean):
        return "n/a"
    return f"{mean:.3g} ± {std:.2g}" + (f" (n={n})" if n > 1 else "")


def _read_csv(path: Path) -> list[dict[str, float]]:
    with path.open() as fh:
        rows = []
        for row in csv.DictReader(fh):
            parsed = {}
            for k, v in row.items():
                try:
                    parsed[k] = float(v)
                except (TypeError, ValueError):
                    continue
            rows.append(parsed)
        return rows


def _training_curves(ckpt_root: Path) -> dict[str, list[list[dict[str, float]]]]:
    """variant -> list of metrics.csv rows, one list per trained checkpoint (seed)."""
    curves: dict[str, list[list[dict[str, float]]]] = defaultdict(list)
    if not ckpt_root.is_dir():
        return curves
    for metrics in sorted(ckpt_root.glob("*/*/metrics.csv")):
        rows = _read_csv(metrics)
        if rows:
            curves[metrics.parent.parent.name].append(rows)
    return curves




def _fig_dynamics_loss(curves: dict[str, list[list[dict[str, float]]]], path: Path) -> bool:
    """Left: each variant's validation loss over its initial value (the paper's figure, log scale).
    Right: the one-step normalised state error, which means the same for every variant."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    drawn = False
    for ci, variant in enumerate(EVAL_VARIANTS):
        for i, rows in enumerate(curves.get(variant, [])):
            it = np.array([r.get("iteration", j) for j, r in enumerate(rows)])
            for ax, key, normalise in ((axes[0], "val_loss", True), (axes[1], "val_state_err", False)):
                y = np.array([r.get(key, np.nan) for r in rows], dtype=float)
                if not np.isfinite(y).any():
                    continue
                if normalise:
                    if not np.isfinite(y[0]) or y[0] == 0:
                        continue
                    y = np.abs(y) / abs(y[0])
                ax.plot(it, y, color=f"C{ci}", alpha=0.8, label=variant if i == 0 else None)
                drawn = True
    for ax, title in ((axes[0], "validation loss / initial"), (axes[1], "one-step state error (normalised)")):
        ax.set_yscale("log")
        ax.set_xlabel("iteration")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        if drawn:
            ax.legend()
    if not drawn:  # no empty axes on disk: the report says the figure has no data instead
        plt.close(fig)
        path.unlink(missing_ok=True)
        return False
    fig.suptitle("Dynamics training on the archive (validation episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _save(fig: Any, ax: Any, path: Path, title: str, grid: bool = False) -> bool:
    """Title, optional log-friendly grid, legend; write ``path`` (PNG, 120 dpi) and close. Returns True."""
    ax.set_title(title)
    if grid:
        ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _fig_prediction_error(kstep: list[dict[str, Any]], path: Path) -> bool:
    by: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in kstep:
        value = row.get("base_pos_err")
        if value is not None and math.isfinite(value):
            by[row.get("model", row["variant"])][row["k"]].append(value)
    if not by:
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for variant, ks in sorted(by.items()):
        k = sorted(ks)
        mean = np.array([np.mean(ks[x]) for x in k])
        std = np.array([np.std(ks[x]) for x in k])
        ax.errorbar(k, mean, yerr=std, marker="o", capsize=3, label=variant)
    ax.set_yscale("log")
    ax.set_xlabel("prediction horizon k (steps of 0.02 s)")
    ax.set_ylabel("base position error (m)")
    return _save(fig, ax, path, "Open-loop prediction error on held-out episodes", grid=True)


def _fig_candles(plans: dict[str, dict[str, Any]], path: Path) -> bool:
    data, labels = [], []
    for variant, detail in sorted(plans.items()):
        control = np.asarray(detail.get("control_s", []), dtype=float)
        control = control[control > 0]
        if control.size:
            data.append(1.0 / control)
            labels.append(variant)
    if not data:
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.boxplot(data, whis=(0, 100), showfliers=False)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.axhline(50.0, color="gray", linestyle="--", linewidth=1, label="50 Hz (ctrl_dt)")
    ax.set_yscale("log")
    ax.set_ylabel("controller frequency (Hz)")
    return _save(fig, ax, path, "Controller frequency per step (min, quartiles, max)")


def _fig_sample_efficiency(rows: list[dict[str, Any]], path: Path) -> bool:
    by: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in rows:
        err = row.get("test_one_step_err", row.get("val_state_err"))
        size = row.get("n_train", row.get("transitions"))
        if err is not None and size is not None and math.isfinite(err):
            by[row["variant"]][size].append(err)
    if not by:
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for variant, sizes in sorted(by.items()):
        n = sorted(sizes)
        ax.plot(n, [np.mean(sizes[x]) for x in n], marker="o", label=variant)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training transitions")
    ax.set_ylabel("one-step test error (normalised)")
    return _save(fig, ax, path, "Sample efficiency", grid=True)


def _fig_tracking(records: dict[str, dict[str, Any]], path: Path) -> bool:
    if not records:
        return False
    names = sorted(records)
    lin = [records[n].get("rmse_lin_vel_xy", float("nan")) for n in names]
    yaw = [records[n].get("rmse_yaw_rate", float("nan")) for n in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.bar(x - 0.2, lin, width=0.4, label="linear velocity RMSE (m/s)")
    ax.bar(x + 0.2, yaw, width=0.4, label="yaw-rate RMSE (rad/s)")
    ax.set_xticks(x, names)
    return _save(fig, ax, path, "Closed-loop tracking per variant")


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _disturbance_section(eval_dir: Path, kstep: list[dict[str, Any]], out: Path) -> tuple[list[str], dict[str, bool]]:
    """Markdown and figures of ``loco eval-push`` (``push.json``: kicks, ``command.json``: command jumps),
    with the rank correlation of survival and the 25-step open-loop state error when both exist."""
    from planners import push_report

    md: list[str] = []
    drawn = {"push_survival.png": False, "command_survival.png": False, "survival_vs_error.png": False}
    errors: dict[str, float] = {}
    for v in sorted({r["variant"] for r in kstep}):
        vals = [r["state_err"] for r in kstep if r["variant"] == v and r["k"] == 25 and "state_err" in r]
        if vals:
            errors[v] = float(np.mean(vals))
    for file, fig, title in (("push.json", "push_survival.png", "Push recovery (sideways kicks while walking)"),
                             ("command.json", "command_survival.png", "Sudden command changes")):
        path = eval_dir / file
        if not path.is_file():
            continue
        try:
            rows = push_report.load_rows(path)
        except (ValueError, json.JSONDecodeError) as err:
            raise UserError(f"{path}: unreadable eval-push rows ({err})") from None
        if not rows:
            continue
        push_report.survival_figure(rows, out / fig)
        drawn[fig] = True
        md += ["", f"## {title} (`loco eval-push`)", "", push_report.markdown_table(rows), ""]
        if any("survival_ci95" in r for r in rows):  # paired trials (issue 22): intervals and McNemar p
            md += ["Paired (every controller met the same kicked states):", "", push_report.paired_table(rows), ""]
        if errors:
            rc = push_report.rank_correlation(rows, errors)
            md.append(f"Rank correlation of survival with the 25-step open-loop state error: {json.dumps(rc)}")
    md += _keepout_section(eval_dir / "keepout.json")
    grid_md, drawn["survival_vs_error.png"] = _survival_error_section(eval_dir / "survival_vs_error.json", out)
    md += grid_md
    return md, drawn


def _keepout_section(path: Path) -> list[str]:
    """The keep-out task's table (``loco eval-push --task keepout``: ``keepout.json``)."""
    if not path.is_file():
        return []
    from planners import push_report

    try:
        rows = push_report.load_rows(path)
        body = [[str(r["controller"]), str(int(r["n"])),
                 str(int(r["n"]) - int(r.get("survived", round(r["survival"] * r["n"])))),
                 f"{100 * float(r['inside_fraction']):.1f} %", f"{float(r['rmse_after']):.3f}",
                 f"{float(r['median_hz']):.1f}"] for r in rows]
    except (ValueError, KeyError, TypeError, json.JSONDecodeError) as err:
        raise UserError(f"{path}: unreadable keep-out rows ({err})") from None
    return ["", "## Keep-out disc on the walking path (`loco eval-push --task keepout`)", "",
            _table(["controller", "trials", "falls", "steps inside the disc", "tracking RMSE (m/s)", "median Hz"],
                   body), ""]


def _survival_error_section(path: Path, out: Path) -> tuple[list[str], bool]:
    """Survival against open-loop error (``loco survival-vs-error``'s JSON), its figure redrawn here."""
    if not path.is_file():
        return [], False
    from planners import survival_error

    try:
        res = json.loads(path.read_text())
        survival_error.figure(res, out / "survival_vs_error.png")
        rows = [[q["variant"], str(q["seed"]), f"{q['error']:.3f}", f"{q['mean_survival']:.2f}"] for q in res["points"]]
        v = res["variants"]
        line = (f"Spearman ρ over (variant, seed) points: {res['spearman_rho']:.2f} (p {res['p_value']:.2g}, "
                f"n {res['n']}); over variant means: {v['spearman_rho']:.2f} (p {v['p_value']:.2g}, n {v['n']}).")
    except (ValueError, KeyError, TypeError) as err:
        raise UserError(f"{path}: unreadable survival-vs-error result ({err})") from None
    return ["", f"## Survival against open-loop error (`loco survival-vs-error`, k = {res['k']}, "
                f"kick {res['kick']:g} m/s, planners `{res['label']}`)", "", line, "",
            _table(["variant", "training seed", f"k = {res['k']} state error", "survival"], rows), ""], True


def build_report(run: Path, out: Path) -> dict[str, Any]:
    """Write ``report.md`` and the figures; returns a summary with the figure list and key numbers."""
    if not run.is_dir():
        raise UserError(f"{run}: not a run directory")
    out.mkdir(parents=True, exist_ok=True)
    manifest = json.loads((run / "manifest.json").read_text()) if (run / "manifest.json").exists() else {}
    eval_path = run / "eval" / "eval.json"
    ev = json.loads(eval_path.read_text()) if eval_path.exists() else {}
    plans: dict[str, dict[str, Any]] = {}
    for path in sorted((run / "plan").glob("plan_*.json")):
        detail = json.loads(path.read_text())
        record = detail.get("record", detail)
        plans[record.get("variant", path.stem)] = detail
    curves = _training_curves(run / "checkpoints")
    for name in FIGURES:  # a figure with no data this time must not survive from an earlier report
        (out / name).unlink(missing_ok=True)
    figures = {}
    for name, drawn in (
        ("dynamics_loss.png", _fig_dynamics_loss(curves, out / "dynamics_loss.png")),
        ("prediction_error.png", _fig_prediction_error(ev.get("kstep", []), out / "prediction_error.png")),
        ("controller_hz.png", _fig_candles(plans, out / "controller_hz.png")),
        ("sample_efficiency.png", _fig_sample_efficiency(ev.get("sample_efficiency", []),
                                                         out / "sample_efficiency.png")),
        ("planner_tracking.png", _fig_tracking({k: v.get("record", v) for k, v in plans.items()},
                                               out / "planner_tracking.png")),
    ):
        figures[name] = drawn
    rev = git_rev(short=True)
    md = [f"# loco report: {run.name}", "", f"git revision {rev}; generated by `loco report {run}`.", ""]
    md += ["## Data", ""]
    accounts = manifest.get("collectors", {})
    rows = [[cid, str(a.get("transitions", "")), str(a.get("received", "")), str(a.get("recovered", "")),
             str(a.get("missing", "")), str(a.get("quarantined", "")), str(a.get("lost", ""))]
            for cid, a in sorted(accounts.items())]
    if rows:
        md.append(_table(["collector", "transitions", "batches", "recovered", "missing", "quarantined", "lost"], rows))
    md += ["", f"ctrl_dt {manifest.get('ctrl_dt', 'n/a')} s, sim_dt {manifest.get('sim_dt', 'n/a')} s, "
           f"segments {len(manifest.get('segments', []))}, data hash `{ev.get('data_hash', 'n/a')}`; "
           f"train/test transitions {ev.get('train_transitions', 'n/a')}/{ev.get('test_transitions', 'n/a')}.", ""]
    md += ["## Dynamics models (held-out episodes)", ""]
    kstep = [dict(r, variant=r.get("model", r["variant"])) for r in ev.get("kstep", [])]  # one row per scored model
    ks = sorted({row["k"] for row in kstep})
    variants = sorted({row["variant"] for row in kstep})
    capped = any("state_err_mean" in r for r in kstep)  # issue 21: means over all windows, diverged capped
    metrics = ([("base_pos_err_mean", "base position error (m), capped mean over all windows"),
                ("state_err_mean", "normalised state error, capped mean over all windows"),
                ("state_err_median", "normalised state error, median over all windows"),
                ("diverged", "share of diverged windows")] if capped else
               [("base_pos_err", "base position error (m)"), ("state_err", "normalised state error")])
    if any("obs_err" in r for r in kstep):
        metrics.append(("obs_err", "normalised observation error (dynamic observation columns; state models "
                                   "through the state -> observation map, bnn_obs directly)"))
    for metric, label in metrics:
        rows = []
        for v in variants:
            rows.append([v] + [fmt(*_mean_std(r.get(metric) for r in kstep if r["variant"] == v and r["k"] == k))
                               for k in ks])
        if rows:
            md += [f"k-step {label}, mean ± std over seeds:", "",
                   _table(["variant"] + [f"k={int(k)}" for k in ks], rows), ""]
    physics = [dict(r, variant=r.get("model", r["variant"])) for r in ev.get("physics", [])]
    if physics:
        rows = []
        for v in sorted({r["variant"] for r in physics}):
            sel = [r for r in physics if r["variant"] == v]
            rows.append([v] + [fmt(*_mean_std(r.get(m) for r in sel)) for m in
                               ("mass_rel_frob", "spd_fraction", "energy_residual_rms", "true_energy_residual_rms")])
        md += ["Physical consistency (learned M(q) against MuJoCo's, energy balance over one step):", "",
               _table(["variant", "M rel. error", "SPD share", "energy residual (J)", "MuJoCo residual (J)"], rows),
               ""]
    se = ev.get("sample_efficiency", [])
    if se:
        se_metrics = [m for m in ("test_one_step_err", "state_err_k", "test_one_step_obs_err", "obs_err_k")
                      if any(m in r for r in se)]
        rows = []
        for v in sorted({r["variant"] for r in se}):
            for n in sorted({r["n_train"] for r in se if r["variant"] == v}):
                sel = [r for r in se if r["variant"] == v and r["n_train"] == n]
                rows.append([v, str(n)] + [fmt(*_mean_std(r.get(m) for r in sel)) for m in se_metrics])
        md += ["Sample efficiency (test errors against training transitions, mean ± std over seeds):", "",
               _table(["variant", "n_train", *se_metrics], rows), ""]
    claims = ev.get("claims", {})
    if claims:
        md += ["Claims of the paper, checked on this data:", ""]
        for name, claim in claims.items():
            verdict = "measured" if "holds" not in claim else "holds" if claim["holds"] else "does not hold"
            md.append(f"- `{name}`: {verdict} "
                      f"({json.dumps({k: v for k, v in claim.items() if k != 'holds'}, default=str)})")
        md.append("")
    md += ["## Planner (closed loop in MuJoCo)", ""]
    keys = ("rmse_lin_vel_xy", "rmse_yaw_rate", "fall_rate", "return_mean", "median_hz", "p25_hz", "p75_hz",
            "min_hz", "max_hz")
    rows = []
    for variant, detail in sorted(plans.items()):
        rec = detail.get("record", detail)
        rows.append([variant, str(rec.get("preset", "")), str(rec.get("weights", ""))]
                    + [f"{rec[k]:.3f}" if isinstance(rec.get(k), (int, float)) else "n/a" for k in keys])
    if rows:
        md.append(_table(["variant", "preset", "weights", *keys], rows))
    stand_ins = [(variant, text) for variant, detail in sorted(plans.items())
                 for text in detail.get("record", detail).get("fallbacks", [])]
    md += ["", "### Stand-ins for missing checkpoints", ""]
    md += [f"- `{variant}`: {text}" for variant, text in stand_ins] or [
        "- none: every component came from a checkpoint"]
    comps = [[variant, *(str(detail.get("record", detail).get("components", {}).get(k, "n/a")) for k in
                         ("dynamics", "actuator", "reward", "warm_policy", "state"))]
             for variant, detail in sorted(plans.items())]
    if comps:
        md += ["", "Components used:", "", _table(["variant", "dynamics", "actuator", "reward", "warm start", "state"],
                                                  comps)]
    disturbance, drawn_push = _disturbance_section(run / "eval", ev.get("kstep", []), out)
    md += disturbance
    figures.update(drawn_push)
    md += ["", "## Figures", ""]
    for name, drawn in figures.items():
        md.append(f"![{name}]({name})" if drawn else f"- {name}: no data for this figure in this run")
    md.append("")
    tmp = out / ".report.md.tmp"
    tmp.write_text("\n".join(md))
    tmp.replace(out / "report.md")
    sections = {"data": bool(accounts), "dynamics": bool(kstep), "physics": bool(physics), "claims": bool(claims),
                "training_curves": figures["dynamics_loss.png"], "planner": bool(plans),
                "push": figures["push_survival.png"]}
    return {"report": str(out / "report.md"), "figures": [n for n, d in figures.items() if d],
            "missing": [n for n, d in figures.items() if not d], "sections": sections,
            "missing_sections": [n for n, ok in sections.items() if not ok],
            "fallbacks": [f"{v}: {t}" for v, t in stand_ins]}


def refuse_unreadable(run: Path) -> None:
    """Raise :class:`UserError` for a run that is not a directory, cannot be read
    (:func:`pipeline.archive.info.run_problem`) or holds nothing a report is made from."""
    from pipeline.archive.info import run_problem

    if not run.is_dir():
        raise UserError(f"{run}: not a run directory")
    problem = run_problem(run)
    if problem is not None:
        raise UserError(f"cannot report on {run}: {problem} (see `loco info {run}`)")
    if not any((run / name).exists() for name in ("manifest.json", "eval", "plan", "checkpoints")) and not any(
            run.glob("*.mcap")):
        raise UserError(f"{run} holds nothing to report (no manifest.json, segments, eval/, plan/ or checkpoints/)")


@entry_point("loco report")
def main(argv: list[str]) -> int:
    """Write the report and print its location as JSON."""
    cfg = parse(ReportConfig, argv, "loco report")
    out = cfg.out or cfg.run / "report"
    refuse_unreadable(cfg.run)
    with atomic_dir(out) as tmp:  # renamed into place once every file is written
        summary = build_report(cfg.run, tmp)
    summary["report"] = str(out / "report.md")
    print(json.dumps(summary))
    return 0
