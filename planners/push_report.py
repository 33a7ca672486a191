"""Figures and a markdown table of ``loco eval-push`` rows (``push.json`` / ``command.json``).

:func:`survival_figure` draws survival against disturbance magnitude, one curve per controller,
with the spread over seed groups as error bars; :func:`markdown_table` gives the same rows as a table
(survival mean ± std over seed groups, n, RMSE after, median Hz). ``loco report`` can call both.
"""

from __future__ import annotations

import json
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
    """One line per (controller, kick): survival (mean ± std over seed groups), n, RMSE after, median Hz."""
    lines = ["| controller | kick (m/s) | survival | n | lin. RMSE after (m/s) | median Hz |",
             "|---|---|---|---|---|---|"]
    for name, rs in _by_controller(rows).items():
        for r in rs:
            lines.append(f"| {name} | {r['kick']:.2f} | {r['survival']:.2f} ± {r.get('survival_std', 0.0):.2f} | "
                         f"{r['n']} | {r['rmse_after']:.3f} | {r['median_hz']:.0f} |")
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
