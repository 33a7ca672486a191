"""Pool disjoint paired eval sets of ``loco eval-push`` (different ``--seed``) into one paired table.

Trial i of set j becomes trial ``j * 100000 + i`` so the sets never collide; McNemar p and the
Clopper–Pearson interval are then computed over the pooled trials each pair of controllers shares.

    python docs/results/p22/pool.py /work/runs/p22/oracle/eval /work/runs/p22/eval_s1000 --out docs/results/p22/pooled
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from planners.push_eval import read_trials, summarise_records
from planners.push_report import paired_table


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sets", type=Path, nargs="+", help="eval-push output dirs (push_trials.jsonl each)")
    ap.add_argument("--controllers", nargs="*", default=None, help="keep only these rows")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    records = []
    for j, d in enumerate(args.sets):
        for r in read_trials(d / "push_trials.jsonl"):
            if args.controllers is None or r["controller"] in args.controllers:
                records.append({**r, "trial": j * 100000 + int(r["trial"]), "set": str(d)})
    # keep a controller only where it ran in every set
    present = [{r["controller"] for r in records if r["set"] == str(d)} for d in args.sets]
    common = set.intersection(*present)
    records = [r for r in records if r["controller"] in common]
    rows = sorted(summarise_records(records), key=lambda r: r["controller"])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "push.json").write_text(json.dumps(rows, indent=1))
    table = paired_table(rows)
    (args.out / "push_table.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
