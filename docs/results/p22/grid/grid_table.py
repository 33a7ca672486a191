"""The p22 grid as one paired table: every (variant, training seed) planner arm beside the expert and π_θ.

Each grid cell ran in its own ``eval-push --out`` folder (``grid/s<SEED>/eval[10].<VARIANT>``) on the same
paired kicks as ``grid/base/eval[10]`` (the expert and π_θ; trial i is the same kicked state everywhere, checked
here by ``state_sha``). The cells' controllers are renamed ``<variant>:s<SEED>`` and summarised together, so
each row's rescued / lost and exact McNemar p are against the expert and π_θ on the trials both ran.

    python docs/results/p22/grid/grid_table.py /work/runs/p22/grid --kick 0.8 --out docs/results/p22/grid
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from planners.push_eval import read_trials, summarise_records
from planners.push_report import paired_table


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("grid", type=Path, help="the grid folder (base/eval*, s<SEED>/eval*.<VARIANT>)")
    ap.add_argument("--kick", type=float, default=0.8)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    sfx = "" if args.kick == 0.8 else "10"
    records = [r for r in read_trials(args.grid / f"base/eval{sfx}/push_trials.jsonl") if r["kick"] == args.kick]
    for path in sorted(args.grid.glob(f"s*/eval{sfx}.*/push_trials.jsonl")):
        seed = int(re.fullmatch(r"s(\d+)", path.parent.parent.name).group(1))
        for r in read_trials(path):
            if r["kick"] == args.kick:
                records.append({**r, "controller": r["controller"].split(":")[0] + f":s{seed}"})
    shas: dict[int, set[str]] = {}
    for r in records:
        shas.setdefault(int(r["trial"]), set()).add(r["state_sha"])
    bad = sorted(t for t, s in shas.items() if len(s) > 1)
    if bad:
        raise SystemExit(f"trials {bad} differ in their kicked state across controllers: not paired")
    rows = sorted(summarise_records(records), key=lambda r: r["controller"])
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"push_{args.kick:g}"
    (args.out / f"{name}.json").write_text(json.dumps(rows, indent=1))
    table = paired_table(rows)
    (args.out / f"{name}_table.md").write_text(table + "\n")
    print(table)
    print(f"{len(shas)} paired kicked states, one state_sha each")


if __name__ == "__main__":
    main()
