"""Figures and a markdown table of ``loco eval-push`` rows (``push.json`` / ``command.json``).

:func:`survival_figure` draws survival against disturbance magnitude, one curve per controller,
with the spread over seed groups as error bars; :func:`markdown_table` gives the same rows as a table
(survival mean ± std over seed groups, n, RMSE after, median Hz), :func:`paired_table` the paired
statistics of ``loco eval-push``'s rows (Clopper–Pearson interval, rescued / lost and McNemar p
against the expert and π_θ). ``loco report`` can call them.

Over several *training* seeds (one ``push.json`` per seed's checkpoints), :func:`merge_training_seeds`
pools the rows of each (controller, kick) into one row whose spread is the std over training seeds,
and :func:`rank_correlation_points` correlates survival with open-loop error over every
(variant, training seed) point; :func:`kstep_errors` reads those errors from ``loco eval-dynamics``.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any


def load_rows(path: Path) -> list[dict[str, Any]]:
    """Rows of a ``push.json`` (a JSON list of objects with controller, kick, survival, ...)."""
    rows = json.loads(Path(path).read_text())
    if not isinstance(rows, list) or any(not {"controller", "kick", "survival"} <= set(r) for r in rows):
        raise ValueError(f"{path} is not a list of eval-push rows (controller, kick, survival, ...)")
    return rows


def _by_controller(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[r["controller"]].append(r)
    return {k: sorted(v, key=lambda r: r["kick"]) for k, v in groups.items()}


def survival_figure(rows: list[dict[str, Any]], path: Path, title: str | None = None) -> Path:
    """Survival vs kick (one curve per controller, error bars = std over seed groups) as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, rs in _by_controller(rows).items():
        kicks = [r["kick"] for r in rs]
        surv = [r["survival"] for r in rs]
        err = [r.get("survival_std", 0.0) for r in rs]
        ax.errorbar(kicks, surv, yerr=err, marker="o", capsize=3, label=f"{name}")
    task = rows[0].get("task", "push") if rows else "push"
    ax.set_xlabel("sideways kick (m/s)" if task == "push" else "command jump (m/s)")
    ax.set_ylabel("survival rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    n = sorted({r["n"] for r in rows}) if rows else []
    ax.set_title(title or f"survival after a {'kick' if task == 'push' else 'command jump'} (n = {n} per point)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """One line per (controller, kick): survival (mean ± std over seed groups), n, RMSE after, median Hz.

    Rows pooled by :func:`merge_training_seeds` (with ``training_seeds``) get a last column saying
    the ± is over training seeds, and the RMSE and Hz columns give their spread over seeds too.
    """
    pooled = any("training_seeds" in r for r in rows)
    head = "| controller | kick (m/s) | survival | n | lin. RMSE after (m/s) | median Hz |"
    lines = [head + (" ± over |" if pooled else ""), "|---|---|---|---|---|---|" + ("---|" if pooled else "")]
    for name, rs in _by_controller(rows).items():
        for r in rs:
            line = (f"| {name} | {r['kick']:.2f} | {r['survival']:.2f} ± {r.get('survival_std', 0.0):.2f} | "
                    f"{r['n']} | {r['rmse_after']:.3f}")
            if "training_seeds" in r:
                line += (f" ± {r['rmse_after_std']:.3f} | {r['median_hz']:.0f} ± {r['median_hz_std']:.0f} | "
                         f"{len(r['training_seeds'])} training seeds |")
            else:
                line += f" | {r['median_hz']:.0f} |" + (" eval seed groups |" if pooled else "")
            lines.append(line)
    return "\n".join(lines)


def _vs(r: dict[str, Any], ref: str) -> str:
    c = r.get(f"vs_{ref}")
    if not c:
        return "–"
    return f"+{c['rescued']} / −{c['lost']}, p {c['mcnemar_p']:.3g}"


def paired_table(rows: list[dict[str, Any]]) -> str:
    """One line per (controller, kick) of a paired run: survived / n with the Clopper–Pearson 95 %
    interval, rescued / lost and the exact McNemar p against the expert and against π_θ, median fall
    step, RMSE after and median Hz. Rows without paired fields (older runs) show ``–`` there."""
    lines = ["| controller | kick (m/s) | survived | 95 % CI | vs expert: rescued / lost, McNemar p | "
             "vs π_θ | median fall step | lin. RMSE after (m/s) | median Hz |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, rs in _by_controller(rows).items():
        for r in rs:
            ci = r.get("survival_ci95")
            ci_s = f"{ci[0]:.2f}–{ci[1]:.2f}" if ci else "–"
            fall = r.get("fall_step_median")
            lines.append(f"| {name} | {r['kick']:.2f} | {r.get('survived', round(r['survival'] * r['n']))}/{r['n']} | "
                         f"{ci_s} | {_vs(r, 'expert')} | {_vs(r, 'policy')} | "
                         f"{'–' if fall is None else f'{fall:.0f}'} | {r['rmse_after']:.3f} | {r['median_hz']:.1f} |")
    return "\n".join(lines)


def rank_correlation(rows: list[dict[str, Any]], errors: dict[str, float]) -> dict[str, Any]:
    """Spearman ρ between each learned variant's mean survival (over the kicks in ``rows``) and its
    open-loop error ``errors[variant]`` (e.g. the k-step state error of ``loco eval-dynamics``).

    A negative ρ means lower error, higher survival. Controllers without an error entry are left
    out; ``rho`` is NaN with fewer than 3 variants or constant inputs.
    """
    from scipy.stats import spearmanr

    groups = _by_controller(rows)
    names = [n for n in groups if n in errors]
    surv = [sum(r["survival"] for r in groups[n]) / len(groups[n]) for n in names]
    err = [float(errors[n]) for n in names]
    rho = float("nan")
    p = float("nan")
    if len(names) >= 3 and len(set(surv)) > 1 and len(set(err)) > 1:
        res = spearmanr(err, surv)
        rho, p = float(res.statistic), float(res.pvalue)
    return {"variants": names, "mean_survival": surv, "error": err, "spearman_rho": rho, "p_value": p,
            "n": len(names)}


def _std(xs: list[float]) -> float:
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def merge_training_seeds(runs: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Pool the rows of one controller and kick over training seeds (``runs``: seed -> its push.json rows).

    Each pooled row has ``survival`` = mean over seeds of the seed's survival, ``survival_std`` = their
    std (population, ddof 0), ``survival_training_seeds`` = the per-seed values, ``training_seeds``,
    ``n`` = trials summed over seeds, ``rmse_after`` / ``median_hz`` = means over seeds with their std
    in ``rmse_after_std`` / ``median_hz_std``. A (controller, kick) must be present for every seed of
    ``runs``; a missing one raises ValueError (a partial pool would mix seeds silently).
    """
    if not runs:
        raise ValueError("no training seeds to merge")
    cells: dict[tuple[str, float], dict[int, dict[str, Any]]] = defaultdict(dict)
    for seed, rows in runs.items():
        for r in rows:
            cells[(r["controller"], float(r["kick"]))][seed] = r
    seeds = sorted(runs)
    out = []
    for (name, kick), per in cells.items():
        if sorted(per) != seeds:
            raise ValueError(f"{name} at kick {kick}: rows for training seeds {sorted(per)}, expected {seeds}")
        rs = [per[s] for s in seeds]
        surv = [float(r["survival"]) for r in rs]
        rmse = [float(r["rmse_after"]) for r in rs]
        hz = [float(r["median_hz"]) for r in rs]
        row = {k: v for k, v in rs[0].items() if k not in ("survival_seeds", "survival_std")}
        row.update(survival=sum(surv) / len(surv), survival_std=_std(surv), survival_training_seeds=surv,
                   training_seeds=seeds, n=sum(int(r["n"]) for r in rs),
                   rmse_after=sum(rmse) / len(rmse), rmse_after_std=_std(rmse),
                   median_hz=sum(hz) / len(hz), median_hz_std=_std(hz))
        out.append(row)
    return out


def kstep_errors(kstep: list[dict[str, Any]], k: int, key: str = "state_err") -> dict[tuple[str, int], float]:
    """``(variant, seed) -> key`` at horizon ``k`` from ``loco eval-dynamics``'s k-step rows
    (``eval.json``'s ``kstep`` list or ``kstep.csv``: variant, seed, k, state_err, ...)."""
    out = {(str(r["variant"]), int(float(r["seed"]))): float(r[key]) for r in kstep if int(float(r["k"])) == k}
    if not out:
        raise ValueError(f"no k-step rows at k = {k}")
    return out


def _spearman(err: list[float], surv: list[float]) -> tuple[float, float]:
    from scipy.stats import spearmanr

    if len(err) < 3 or len(set(surv)) < 2 or len(set(err)) < 2:
        return float("nan"), float("nan")
    res = spearmanr(err, surv)
    return float(res.statistic), float(res.pvalue)


def rank_correlation_points(runs: dict[int, list[dict[str, Any]]],
                            errors: dict[tuple[str, int], float]) -> dict[str, Any]:
    """Spearman ρ over (variant, training seed) points between the seed's mean survival over its kicks
    (``runs[seed]``'s rows of that variant) and that seed's open-loop error ``errors[(variant, seed)]``.

    Also the variant-level ρ: survival and error each averaged over the seeds first. Points without an
    error entry or without rows are left out; ρ is NaN with fewer than 3 points or constant inputs.
    """
    points = []
    for seed, rows in sorted(runs.items()):
        for name, rs in _by_controller(rows).items():
            if (name, seed) in errors:
                points.append({"variant": name, "seed": seed, "error": float(errors[(name, seed)]),
                               "mean_survival": sum(r["survival"] for r in rs) / len(rs)})
    rho, p = _spearman([q["error"] for q in points], [q["mean_survival"] for q in points])
    by_var: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for q in points:
        by_var[q["variant"]].append(q)
    names = list(by_var)
    v_err = [sum(q["error"] for q in by_var[n]) / len(by_var[n]) for n in names]
    v_surv = [sum(q["mean_survival"] for q in by_var[n]) / len(by_var[n]) for n in names]
    v_rho, v_p = _spearman(v_err, v_surv)
    return {"points": points, "spearman_rho": rho, "p_value": p, "n": len(points),
            "variants": {"variants": names, "error": v_err, "mean_survival": v_surv,
                         "spearman_rho": v_rho, "p_value": v_p, "n": len(names)}}


def pool_eval_sets(*row_lists: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows of one checkpoint set evaluated on disjoint eval seed groups (``eval-push --seed`` apart by
    ≥ 1000·``--seeds``), pooled per (controller, kick) as if one run had all the groups:
    ``survival`` n-weighted, ``survival_seeds`` concatenated and ``survival_std`` their std, ``n`` summed.
    ``rmse_after`` is the trial-weighted RMS of the sets' values and ``median_hz`` the trial-weighted mean
    of their medians (the trials' own samples are not in the rows). A cell missing from a set raises ValueError.
    """
    cells: dict[tuple[str, float], list[dict[str, Any]]] = defaultdict(list)
    for rows in row_lists:
        for r in rows:
            cells[(r["controller"], float(r["kick"]))].append(r)
    out = []
    for (name, kick), rs in cells.items():
        if len(rs) != len(row_lists):
            raise ValueError(f"{name} at kick {kick}: in {len(rs)} of {len(row_lists)} eval sets")
        n = [int(r["n"]) for r in rs]
        tot = sum(n)
        groups = [g for r in rs for g in r.get("survival_seeds", [r["survival"]])]
        row = dict(rs[0])
        row.update(survival=sum(r["survival"] * k for r, k in zip(rs, n, strict=True)) / tot, n=tot,
                   survival_seeds=groups, survival_std=_std(groups),
                   rmse_after=math.sqrt(sum(r["rmse_after"] ** 2 * k for r, k in zip(rs, n, strict=True)) / tot),
                   median_hz=sum(r["median_hz"] * k for r, k in zip(rs, n, strict=True)) / tot,
                   eval_sets=len(rs))
        out.append(row)
    return out
