"""Export throughput: parquet vs foxglove vs lerobot on one synthetic run (3 repeats)."""
import json
import statistics
import tempfile
import time
from pathlib import Path

from pipeline.archive.export import export_parquet
from pipeline.archive.foxglove import export_foxglove
from pipeline.archive.lerobot import export_lerobot
from pipeline.archive.synthetic import write_synthetic_run

root = Path(tempfile.mkdtemp(prefix="bexp-", dir=None))
written, _ = write_synthetic_run(root / "run-1", "run-1", batches=40, envs=8, steps=64, episode_len=500)
rows = written.transitions
out = {"rows": rows}
for name, fn in (("parquet", export_parquet), ("foxglove", export_foxglove), ("lerobot", export_lerobot)):
    times = []
    for i in range(3):
        t0 = time.perf_counter()
        fn(root / "run-1", root / f"{name}{i}" / ("x.mcap" if name == "foxglove" else ""))
        times.append(time.perf_counter() - t0)
    rates = [rows / t for t in times]
    out[name] = {"rows_per_s_mean": statistics.mean(rates), "rows_per_s_std": statistics.pstdev(rates), "s": times}
print(json.dumps(out))
