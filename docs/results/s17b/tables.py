"""Markdown tables (mean ± std over seeds) from the issue-17 (second session) eval.json files.

    python docs/results/s17b/tables.py TITLE=docs/results/s17b/eval.json [TITLE=...] > tables.md
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

VARIANTS = ("bnn", "bnn_obs", "bnn_si", "lnn_fd", "lnn_diag", "lnn_contact", "lnn_id", "lnn_com")


def fmt(ms: dict | None, digits: int = 3) -> str:
    if not ms or not math.isfinite(ms.get("mean", float("nan"))):
        return "n/a"
    m, s = ms["mean"], ms["std"]
    return f"{m:.{digits}g} ± {s:.2g}"


def tables(path: Path, title: str) -> str:
    d = json.loads(path.read_text())
    s = d["summary"]
    out = [f"## {title}", "", f"`{path}`: train {d['train_transitions']}, test {d['test_transitions']} transitions "
           f"({d['test_episodes']} episodes), {d['windows']} windows.", ""]
    vs = [v for v in VARIANTS if f"{v}/k1" in s["kstep"]]
    ks = sorted({int(k.split("/k")[1]) for k in s["kstep"]})
    for metric, name in (("state_err", "normalised state error"),
                         ("obs_err", "normalised observation error (dynamic observation columns, all models)"),
                         ("base_pos_err", "base position error (m)"), ("joint_rmse", "joint angle RMSE (rad)"),
                         ("diverged", "share of diverged windows")):
        out += [f"k-step {name}, mean ± std over seeds:", "", "| variant | " + " | ".join(f"k={k}" for k in ks) + " |",
                "|---|" + "---|" * len(ks)]
        for v in vs:
            out.append(f"| {v} | " + " | ".join(fmt(s["kstep"].get(f"{v}/k{k}", {}).get(metric)) for k in ks) + " |")
        out.append("")
    if s["physics"]:
        keys = ["mass_rel_frob", "mass_rel_frob_joints", "prior_rel_frob", "prior_rel_frob_joints",
                "ood_crouched_mass_rel_frob",
                "ood_crouched_mass_rel_frob_joints", "ood_leg_lifted_mass_rel_frob",
                "ood_leg_lifted_mass_rel_frob_joints", "ood_large_roll_mass_rel_frob",
                "ood_large_roll_mass_rel_frob_joints", "energy_residual_rms", "true_energy_residual_rms"]
        out += ["Physics (M(q) relative Frobenius error vs MuJoCo, whole / joint block; energy residual J):", "",
                "| variant | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
        for v, row in s["physics"].items():
            out.append(f"| {v} | " + " | ".join(fmt(row.get(k)) for k in keys) + " |")
        pr = next(iter(s["physics"].values()))
        prior = [k.replace("mass", "prior") for k in keys if k.startswith("ood")]
        out += ["", "Prior M0 (nominal pose) at the same OOD states: "
                + ", ".join(f"{k} {fmt(pr.get(k))}" for k in prior), ""]
    if s["sample_efficiency"]:
        ns = sorted({int(k.split("/")[1]) for k in s["sample_efficiency"]})
        for metric in ("test_one_step_err", "state_err_k", "test_one_step_obs_err", "obs_err_k"):
            out += [f"Sample efficiency, {metric} (equal gradient steps at every size), mean ± std:", "",
                    "| variant | " + " | ".join(str(n) for n in ns) + " |", "|---|" + "---|" * len(ns)]
            for v in [v for v in VARIANTS if any(k.startswith(f"{v}/") for k in s["sample_efficiency"])]:
                out.append(f"| {v} | " + " | ".join(fmt(s["sample_efficiency"].get(f"{v}/{n}", {}).get(metric))
                                                   for n in ns) + " |")
            out.append("")
    if d.get("exact_structure"):
        out += ["Exact MuJoCo M, c, g with F = 0 (R², pooled over normalised coordinates):", "",
                "```", json.dumps(d["exact_structure"], indent=1), "```", ""]
    out += ["Claims:", "", "```", json.dumps(d["claims"], indent=1), "```", ""]
    return "\n".join(out)


if __name__ == "__main__":
    print("\n\n".join(tables(Path(a.split("=", 1)[1]), a.split("=", 1)[0]) for a in sys.argv[1:]))
