"""Publish the issue-15 seeds study (/work/shared_runs/p15s/eval) into docs/results/p15s/.

    python docs/results/p15s/publish.py EVAL_DIR [EVAL_DIR2 ...]

Further eval dirs hold the same checkpoints evaluated on other eval seed groups (``eval-push --seed``)
or at other kicks; per (controller, kick) the rows of every dir that has the cell (for every training
seed) are pooled (:func:`planners.push_report.pool_eval_sets`). The first dir holds the dynamics and
nominal results.

Reads ``shared/push.json`` (expert, policy, oracle: no learned dynamics, evaluated once),
``seed<k>/push.json`` (the learned variants with training seed k's checkpoints), ``dynamics/eval.json``
(``loco eval-dynamics`` over the same checkpoints) and ``plan_s<k>.jsonl`` (nominal tracking), and writes
push.json (shared rows + rows pooled over training seeds), push_per_seed.json, push_table.md,
push_survival.png, kstep.csv, kstep_table.md, rank_correlation.json and nominal.md / nominal.json.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from planners.push_report import (
    kstep_errors,
    load_rows,
    markdown_table,
    merge_training_seeds,
    pool_eval_sets,
    rank_correlation_points,
    survival_figure,
)

HERE = Path(__file__).resolve().parent
KS = (1, 10, 25)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _common(row_lists: list[list[dict]]) -> list[list[dict]]:
    """Each list cut to the (controller, kick) cells every list has (a run still going leaves some out)."""
    keep = set.intersection(*({(r["controller"], r["kick"]) for r in rows} for rows in row_lists))
    return [[r for r in rows if (r["controller"], r["kick"]) in keep] for rows in row_lists]


def _cells(rows: list[dict]) -> set[tuple[str, float]]:
    return {(r["controller"], r["kick"]) for r in rows}


def _read(e: Path, sub: str) -> list[dict]:
    return load_rows(e / sub / "push.json") if (e / sub / "push.json").is_file() else []


def _scatter(rank: dict, path: Path) -> None:
    """Mean survival (over the kicks) against 25-step open-loop error, one point per (variant, training seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for v in dict.fromkeys(q["variant"] for q in rank["points"]):
        qs = [q for q in rank["points"] if q["variant"] == v]
        ax.scatter([q["error"] for q in qs], [q["mean_survival"] for q in qs], label=v)
    ax.set_xscale("log")
    ax.set_xlabel("25-step normalised open-loop state error")
    ax.set_ylabel(f"survival, mean over kicks {rank['kicks']}")
    ax.set_title(f"Spearman ρ = {rank['spearman_rho']:.2f} (p = {rank['p_value']:.2f}, n = {rank['n']}); "
                 f"variants ρ = {rank['variants']['spearman_rho']:.2f}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def main(evs: list[Path]) -> None:
    ev = evs[0]
    seeds = sorted(int(p.parent.name[4:]) for p in ev.glob("seed*/push.json"))
    sets = {e: [_read(e, f"seed{k}") for k in seeds] for e in evs}
    # a cell counts in an eval set only when every training seed has it there (same kicks for every seed)
    held = {e: set.intersection(*(_cells(rows) for rows in per)) for e, per in sets.items()}
    runs = {}
    for i, k in enumerate(seeds):
        runs[k] = []
        for cell in sorted(set.union(*held.values())):
            parts = [[r for r in sets[e][i] if (r["controller"], r["kick"]) == cell] for e in evs if cell in held[e]]
            runs[k] += pool_eval_sets(*parts)
    shared = []  # per (controller, kick): every eval set that has it
    for cell in sorted({c for e in evs for c in _cells(_read(e, "shared"))}):
        sets = [[r for r in _read(e, "shared") if (r["controller"], r["kick"]) == cell] for e in evs]
        shared += pool_eval_sets(*[x for x in sets if x])
    pooled = merge_training_seeds(runs)
    rows = shared + sorted(pooled, key=lambda r: (r["controller"], r["kick"]))
    _write(HERE / "push.json", json.dumps(rows, indent=1))
    per_seed = [{**r, "training_seed": k} for k, rs in runs.items() for r in rs]
    _write(HERE / "push_per_seed.json", json.dumps(per_seed, indent=1))
    _write(HERE / "push_table.md", markdown_table(rows) + "\n")
    survival_figure(rows, HERE / "push_survival.png",
                    title=f"survival after a kick (learned: ± over {len(seeds)} training seeds)")

    dyn = json.loads((ev / "dynamics" / "eval.json").read_text())
    kstep = dyn["kstep"]
    with open(HERE / ".kstep.csv.tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(kstep[0]))
        w.writeheader()
        w.writerows(kstep)
    (HERE / ".kstep.csv.tmp").replace(HERE / "kstep.csv")
    variants = list(dict.fromkeys(r["variant"] for r in kstep))
    lines = ["| variant | " + " | ".join(f"k = {k}" for k in KS) + " |", "|---|" + "---|" * len(KS)]
    for v in variants:
        cells = []
        for k in KS:
            xs = [r["state_err"] for r in kstep if r["variant"] == v and int(r["k"]) == k]
            cells.append(f"{np.mean(xs):.3g} ± {np.std(xs):.2g} ({len(xs)})")
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    _write(HERE / "kstep_table.md", "Normalised open-loop state error, mean ± std over training seeds (n seeds)\n\n"
           + "\n".join(lines) + "\n")

    kicks = sorted({r["kick"] for rs in runs.values() for r in rs})
    rank = {}
    for k in KS:
        err = kstep_errors(kstep, k)
        rank[f"k{k}"] = {"kicks": kicks, **rank_correlation_points(runs, err)}
        for kick in kicks:
            one = {s: [r for r in rs if r["kick"] == kick] for s, rs in runs.items()}
            rank[f"k{k}_kick{kick}"] = {"kicks": [kick], **rank_correlation_points(one, err)}
    _write(HERE / "rank_correlation.json", json.dumps(rank, indent=1))
    _scatter(rank["k25"], HERE / "rank_k25.png")

    nominal = []
    for p in sorted(ev.glob("plan_s*.jsonl")):
        for line in p.read_text().splitlines():
            if line.startswith("{"):
                r = json.loads(line)
                if "rmse_lin_vel_xy" in r:
                    nominal.append({"training_seed": int(p.stem[6:]), **r})
    _write(HERE / "nominal.json", json.dumps(nominal, indent=1))
    out = ["| controller | lin. RMSE (m/s) | yaw RMSE (rad/s) | falls | lin. vs π_θ | yaw vs π_θ | median Hz | seeds |",
           "|---|---|---|---|---|---|---|---|"]
    for v in dict.fromkeys(r["variant"] for r in nominal):
        rs = [r for r in nominal if r["variant"] == v]
        rel_lin, rel_yaw = [], []
        for r in rs:
            base = [b for b in nominal if b["variant"] == "policy" and b["training_seed"] == r["training_seed"]]
            if base:
                rel_lin.append(r["rmse_lin_vel_xy"] / base[0]["rmse_lin_vel_xy"] - 1)
                rel_yaw.append(r["rmse_yaw_rate"] / base[0]["rmse_yaw_rate"] - 1)
        lin = [r["rmse_lin_vel_xy"] for r in rs]
        yaw = [r["rmse_yaw_rate"] for r in rs]
        falls = sum(round(r["fall_rate"] * r["episodes"]) for r in rs)
        n_ep = sum(r["episodes"] for r in rs)
        out.append(f"| {v} | {np.mean(lin):.3f} ± {np.std(lin):.3f} | {np.mean(yaw):.3f} ± {np.std(yaw):.3f} | "
                   f"{falls}/{n_ep} | {100 * np.mean(rel_lin):+.0f} ± {100 * np.std(rel_lin):.0f} % | "
                   f"{100 * np.mean(rel_yaw):+.0f} ± {100 * np.std(rel_yaw):.0f} % | "
                   f"{np.median([r['median_hz'] for r in rs]):.0f} | {sorted(r['training_seed'] for r in rs)} |")
    _write(HERE / "nominal.md", "Nominal tracking (`loco plan --preset realtime --episodes 3 --seconds 10`), "
           "mean ± std over training seeds; 'vs π_θ' pairs each seed with the π_θ run of the same call\n\n"
           + "\n".join(out) + "\n")
    print(json.dumps({k: {"rho": v["spearman_rho"], "p": v["p_value"], "n": v["n"],
                          "variant_rho": v["variants"]["spearman_rho"], "variant_p": v["variants"]["p_value"]}
                      for k, v in rank.items()}, indent=1))


if __name__ == "__main__":
    main([Path(a) for a in sys.argv[1:]] or [Path("/work/shared_runs/p15s/eval")])
