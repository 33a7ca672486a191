"""Collect the p15p results into docs/results/p15p: push rows, tables, figure, summary.

Usage (repository root, ``PYTHONPATH=$PWD``): ``python docs/results/p15p/publish.py /work/shared_runs/p15p``.
Reads ``<runs>/eval_*/push.json`` (``loco eval-push``), ``<runs>/value_eval_seeds.json``
(``value_eval.py``) and the planner collection's summary (``planA/logs/c0.out``); writes
``push.json``, ``push_table.md``, ``push_survival.png``, ``value_eval.json``, ``value_table.md``,
``summary.json`` and ``collect_planA.json`` next to this script.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from planners.push_report import markdown_table, survival_figure

HERE = Path(__file__).resolve().parent


def condition(controller: str) -> tuple[str, str, int]:
    """``bnn:retrained_s1`` -> (``bnn``, ``retrained``, 1); ``bnn:old`` -> (``bnn``, ``old``, 0)."""
    name, _, label = controller.partition(":")
    data, _, seed = label.partition("_s")
    return name, data, int(seed or 0)


def main(runs: Path) -> None:
    rows = []
    for path in sorted(runs.glob("eval_*/push.json")):
        tag = path.parent.name[len("eval_"):]
        for r in json.loads(path.read_text()):
            if r["controller"] == "policy":
                r = {**r, "controller": f"policy:{tag}"}
            rows.append(r)
    rows.sort(key=lambda r: (r["controller"], r["kick"]))
    (HERE / "push.json").write_text(json.dumps(rows, indent=1))
    (HERE / "push_table.md").write_text(markdown_table(rows) + "\n")

    groups: dict[tuple[str, str, float], list[dict]] = defaultdict(list)
    for r in rows:
        name, data, _ = condition(r["controller"])
        groups[(name, data, r["kick"])].append(r)
    summary = []
    for (name, data, kick), rs in sorted(groups.items()):
        surv = [r["survival"] for r in rs]
        summary.append({
            "controller": name, "dreamer": {"old": "pushA", "retrained": "pushA+planA"}.get(data, data), "kick": kick,
            "training_seeds": len(rs), "survival_mean": float(np.mean(surv)), "survival_std_training_seeds":
            float(np.std(surv)), "survival_per_training_seed": surv, "n_trials": int(sum(r["n"] for r in rs)),
            "rmse_after_mean": float(np.mean([r["rmse_after"] for r in rs])),
            "median_hz_mean": float(np.mean([r["median_hz"] for r in rs])),
        })
    fig_rows = [{"controller": f"{s['controller']} ({s['dreamer']} dreamer)", "kick": s["kick"],
                 "survival": s["survival_mean"], "survival_std": s["survival_std_training_seeds"], "n": s["n_trials"],
                 "rmse_after": s["rmse_after_mean"], "median_hz": s["median_hz_mean"]} for s in summary]
    survival_figure(fig_rows, HERE / "push_survival.png",
                    title="bnn realtime: dreamer on pushA vs pushA + planA (3 training seeds)")
    (HERE / "summary.json").write_text(json.dumps(summary, indent=1))

    value = json.loads((runs / "value_eval_seeds.json").read_text())
    (HERE / "value_eval.json").write_text(json.dumps(value, indent=1))
    agg: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for v in value:
        agg[(v["model"].split(":")[0], v["source"])].append(v)
    lines = ["| dreamer trained on | held-out source | episodes | value NMSE | value corr | reward NMSE | policy MSE |",
             "|---|---|---|---|---|---|---|"]
    for (model, src), vs in sorted(agg.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        def ms(key: str, vs: list[dict] = vs) -> str:
            x = np.array([v[key] for v in vs])
            return f"{x.mean():.3f} ± {x.std():.3f}"
        lines.append(f"| {model} | {src} | {vs[0]['episodes']} | {ms('value_nmse')} | {ms('value_corr')} | "
                     f"{ms('reward_nmse')} | {ms('policy_mse')} |")
    (HERE / "value_table.md").write_text("\n".join(lines) + "\n\n(mean ± std over 3 training seeds)\n")
    collector = json.loads((runs / "planA" / "logs" / "c0.out").read_text().strip().splitlines()[-1])
    (HERE / "collect_planA.json").write_text(json.dumps(collector, indent=1))
    print("\n".join(lines))
    for s in summary:
        print(json.dumps({k: s[k] for k in ("controller", "dreamer", "kick", "survival_mean",
                                            "survival_std_training_seeds", "n_trials")}))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
