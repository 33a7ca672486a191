"""``loco demo``: the pipeline at demo scale.

At this stage of the project: the scripted trot on several robots for a few seconds with a
summary, and the simulation benchmark. Later stages extend it to the whole pipeline.
"""

from __future__ import annotations

import json

from pipeline.cliutil import entry_point
from pipeline.sim.bench import SimBenchConfig
from pipeline.sim.bench import run as bench_sim
from pipeline.sim.cli import SimConfig, simulate


@entry_point("loco demo")
def main(argv: list[str]) -> int:
    """Run the demo and print what it measured."""
    summary = simulate(SimConfig(envs=8, seconds=5.0, vx=0.5))
    print("scripted trot:", json.dumps(summary))
    print("sim bench:", json.dumps(bench_sim(SimBenchConfig(envs=64, steps=50, rounds=2))))
    return 0
