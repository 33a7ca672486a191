"""Markdown tables and the k-step figure of docs/results/s21 from an ``eval.json`` of ``loco eval-dynamics``.

    python docs/results/s21/tables.py docs/results/s21/eval.json [--figure docs/results/s21/kstep_s21.png]
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np


def ms(xs: list[float], digits: int = 3) -> str:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    if not xs:
        return "–"
    return f"{np.mean(xs):.{digits}f} ± {np.std(xs):.{digits}f}" if len(xs) > 1 else f"{xs[0]:.{digits}f}"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("eval_json", type=Path)
    p.add_argument("--figure", type=Path, default=None)
    a = p.parse_args()
    ev = json.loads(a.eval_json.read_text())
    rows = ev["kstep"]
    by: dict[str, dict[int, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        by[r["model"]][int(r["k"])].append(r)
    ks = sorted({int(r["k"]) for r in rows})
    order = sorted(by, key=lambda m: (m.split("#")[0].split("@")[0].endswith(("_act", "_act1", "_act_pin")), m))
    print(f"windows {ev['windows']} from {ev['window_episodes']} test episodes; train {ev['train_transitions']}\n")
    print("state_err_mean (capped mean over all windows), mean ± std over seeds\n")
    print("| model | seeds | " + " | ".join(f"k={k}" for k in ks) + " |")
    print("|---|---|" + "---|" * len(ks))
    for m in order:
        n = len(by[m][ks[0]])
        print(f"| {m} | {n} | " + " | ".join(ms([r["state_err_mean"] for r in by[m][k]]) for k in ks) + " |")
    print("\nmedian (capped) / diverged share, mean over seeds\n")
    long = [k for k in ks if k >= 25]
    print("| model | " + " | ".join(f"k={k} median | k={k} diverged" for k in long) + " |")
    print("|---|" + "---|---|" * len(long))
    for m in order:
        cells = []
        for k in long:
            cells.append(f"{np.mean([r['state_err_median'] for r in by[m][k]]):.3f}")
            cells.append(f"{100 * np.mean([r['diverged'] for r in by[m][k]]):.1f} %")
        print(f"| {m} | " + " | ".join(cells) + " |")
    paired = ev.get("paired", [])
    if paired:
        print("\npaired a − b of the capped per-window state_err (mean over seeds), 95 % CI of an episode bootstrap\n")
        print("| a | b | k | a | b | a − b [95 % CI] | a / b − 1 [95 % CI] |")
        print("|---|---|---|---|---|---|---|")
        for r in paired:
            if r["k"] < 25:
                continue
            print(f"| {r['a']} | {r['b']} | {r['k']} | {r['mean_a']:.3f} | {r['mean_b']:.3f} | {r['diff']:+.3f} "
                  f"[{r['diff_lo']:+.3f}, {r['diff_hi']:+.3f}] | {100 * r['rel']:+.1f} % "
                  f"[{100 * r['rel_lo']:+.1f}, {100 * r['rel_hi']:+.1f}] |")
    phys = ev.get("physics", [])
    if phys:
        print("\nmass matrix relative Frobenius error (whole / joint block), mean over seeds\n")
        print("| model | test | crouched | leg lifted | 0.5 rad roll | SPD share |")
        print("|---|---|---|---|---|---|")
        pm: dict[str, list[dict]] = defaultdict(list)
        for r in phys:
            pm[r["model"]].append(r)
        for m, rs in sorted(pm.items()):
            def f(key: str, rs: list[dict] = rs) -> str:
                return f"{np.mean([r[key] for r in rs]):.3f}"
            cells = [f"{ms([r['mass_rel_frob'] for r in rs])} / {f('mass_rel_frob_joints')}"]
            for pose in ("crouched", "leg_lifted", "large_roll"):
                cells.append(f"{f(f'ood_{pose}_mass_rel_frob')} / {f(f'ood_{pose}_mass_rel_frob_joints')}")
            cells.append(f("spd_fraction"))
            print(f"| {m} | " + " | ".join(cells) + " |")
    se = ev.get("sample_efficiency", [])
    if se:
        print("\nsample efficiency: state_err_mean at k = 25 (capped) / one-step test error, mean ± std over seeds\n")
        ns = sorted({r["n_train"] for r in se})
        print("| variant | " + " | ".join(str(n) for n in ns) + " |")
        print("|---|" + "---|" * len(ns))
        for v in sorted({r["variant"] for r in se}):
            cells = []
            for n in ns:
                rs = [r for r in se if r["variant"] == v and r["n_train"] == n]
                cells.append(f"{ms([r['state_err_k'] for r in rs])} / {ms([r['test_one_step_err'] for r in rs], 4)} "
                             f"({len(rs)})" if rs else "–")
            print(f"| {v} | " + " | ".join(cells) + " |")
    print("\nclaims\n")
    print("```json\n" + json.dumps(ev.get("claims", {}), indent=1, default=float) + "\n```")
    if a.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        for i, m in enumerate(order):
            y = [np.mean([r["state_err_mean"] for r in by[m][k]]) for k in ks]
            e = [np.std([r["state_err_mean"] for r in by[m][k]]) for k in ks]
            style = "--" if "@actuator" in m else "-"
            ax.errorbar(ks, y, yerr=e, fmt="o" + style, color=f"C{i % 10}", label=m, capsize=2, ms=3)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("k (20 ms steps)")
        ax.set_ylabel("state_err, capped mean over all windows")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(a.figure, dpi=120)


if __name__ == "__main__":
    main()
