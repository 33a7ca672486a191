"""Export throughput, this branch against main's code on the same run in the same session.

Usage: python docs/results/issue23i/bench_export.py BRANCH_ROOT MAIN_ROOT [ROWS_BATCHES]
Prints one JSON line per (code, format): rows/s mean and std over 3 repeats, and the ratio to main's
same format (and to the same code's Parquet export, the baseline every format shares).
"""
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r'''
import json, statistics, sys, time
from pathlib import Path
from pipeline.archive.export import export_parquet
from pipeline.archive.foxglove import export_foxglove
from pipeline.archive.lerobot import export_lerobot
root, rows = Path(sys.argv[1]), int(sys.argv[2])
out = {}
for name, fn in (("parquet", export_parquet), ("lerobot", export_lerobot), ("foxglove", export_foxglove)):
    times = []
    for i in range(3):
        target = root / f"{sys.argv[3]}-{name}{i}" / ("x.mcap" if name == "foxglove" else "")
        t0 = time.perf_counter()
        fn(root / "run-1", target)
        times.append(time.perf_counter() - t0)
    out[name] = [rows / t for t in times]
print(json.dumps(out))
'''


def main() -> None:
    branch, main_root = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
    batches = int(sys.argv[3]) if len(sys.argv) > 3 else 20
    root = Path(tempfile.mkdtemp(prefix="bexp23-"))
    make = ("from pipeline.archive.synthetic import write_synthetic_run; import sys; "
            f"w, _ = write_synthetic_run(sys.argv[1] + '/run-1', 'run-1', batches={batches}, envs=8, steps=64, "
            "episode_len=500); print(w.transitions)")
    py = branch / ".venv" / "bin" / "python"
    rows = int(subprocess.run([str(py), "-c", make, str(root)], env={"PYTHONPATH": str(branch)}, check=True,
                              capture_output=True, text=True).stdout.split()[-1])
    results = {}
    for label, code in (("main", main_root), ("branch", branch)):
        proc = subprocess.run([str(py), "-c", CHILD, str(root), str(rows), label], env={"PYTHONPATH": str(code)},
                              check=True, capture_output=True, text=True)
        results[label] = json.loads(proc.stdout.strip().splitlines()[-1])
    for label in ("main", "branch"):
        for fmt, rates in results[label].items():
            mean = statistics.mean(rates)
            print(json.dumps({
                "code": label, "format": fmt, "rows": rows, "rows_per_s_mean": round(mean),
                "rows_per_s_std": round(statistics.pstdev(rates)),
                "ratio_to_main_same_format": round(mean / statistics.mean(results["main"][fmt]), 3),
                "ratio_to_own_parquet": round(mean / statistics.mean(results[label]["parquet"]), 3),
            }))


if __name__ == "__main__":
    main()
