"""``loco bench <name>``: benchmarks that print one JSON object per line.

Each benchmark measures its baseline in the same run and reports the ratio, because these
machines are noisy. Names map lazily to the module that implements them.
"""

from __future__ import annotations

import importlib
import sys

BENCHES: dict[str, str] = {
    "sim": "pipeline.sim.bench:main",
    "pipeline": "apps.bench_pipeline:main",
    "load": "apps.bench_load:main",
    "ppo": "learners.ppo.bench:main",
    "dynamics": "learners.models.bench:main",
    "planner": "planners.bench:main",
}


def main(argv: list[str]) -> int:
    """Dispatch to ``loco bench <name> [options]``."""
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: loco bench {" + ",".join(BENCHES) + "} [options]\n\nPrints JSON lines.")
        return 0
    name = argv[0]
    if name not in BENCHES:
        print(f"loco bench: unknown benchmark {name!r}; choose from {', '.join(BENCHES)}", file=sys.stderr)
        return 2
    module_name, func = BENCHES[name].split(":")
    return int(getattr(importlib.import_module(module_name), func)(argv[1:]) or 0)
