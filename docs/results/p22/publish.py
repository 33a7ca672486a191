"""Publish run p22: push.json, push_trials.jsonl, the paired table and the figure from an eval-push output dir.

    python docs/results/p22/publish.py /work/shared_runs/p22/eval/oracle docs/results/p22
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from planners.push_eval import read_trials, summarise_records
from planners.push_report import paired_table


def figure(rows: list[dict], path: Path) -> None:
    """Survival per controller with its Clopper–Pearson 95 % interval; rescued / lost vs the expert on top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(rows, key=lambda r: (r["controller"] != "expert", r["controller"] != "policy", r["survival"]))
    fig, ax = plt.subplots(figsize=(8.0, 4.2))
    x = range(len(rows))
    surv = [r["survival"] for r in rows]
    lo = [r["survival"] - r["survival_ci95"][0] for r in rows]
    hi = [r["survival_ci95"][1] - r["survival"] for r in rows]
    colors = ["tab:gray" if r["controller"] in ("expert", "policy") else
              "tab:blue" if r["controller"].startswith("oracle") else "tab:green" for r in rows]
    ax.bar(x, surv, yerr=[lo, hi], capsize=4, color=colors)
    for i, r in enumerate(rows):
        c = r.get("vs_expert")
        if c:
            ax.text(i, min(1.02, r["survival_ci95"][1] + 0.02), f"+{c['rescued']}/−{c['lost']}\np {c['mcnemar_p']:.2g}",
                    ha="center", va="bottom", fontsize=7)
    ax.set_xticks(list(x), [f"{r['controller']} (n {r['n']})" for r in rows], rotation=25, ha="right", fontsize=8)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel(f"survival of a {rows[0]['kick']:.1f} m/s kick")
    ax.set_title("paired kicks (identical kicked states): survival, 95 % CI, rescued/lost vs expert", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(src: Path, dst: Path) -> None:
    records = read_trials(src / "push_trials.jsonl")
    rows = sorted(summarise_records(records), key=lambda r: r["controller"])
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "push_trials.jsonl", dst / "push_trials.jsonl")
    (dst / "push.json").write_text(json.dumps(rows, indent=1))
    (dst / "push_table.md").write_text(paired_table(rows) + "\n")
    figure(rows, dst / "push_paired.png")
    print(paired_table(rows))


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
