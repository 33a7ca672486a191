"""The README's "Five minutes with loco" sequence, line by line, at tiny scale, from a scratch directory.

The commands are read from README.md itself (so the test and the README cannot drift apart); each
gets a few tiny-scale flags appended (later flags win), ``<id>`` becomes the run id, the fixed port a
free one. The report at the end must find every section and draw every figure this sequence feeds.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.bus import free_port

REPO = Path(__file__).resolve().parents[2]
RUN_ID = "r1"

TINY: dict[str, list[str]] = {
    "launch": ["--run-id", RUN_ID, "--envs", "2", "--transitions", "600", "--episode-s", "2", "--no-progress"],
    "info": [],
    "learn": ["--steps", "12", "--eval-every", "6", "--hidden", "32", "--batch-size", "64", "--no-progress",
              "--val-fraction", "0.2", "--test-fraction", "0.3"],
    "eval-dynamics": ["--horizons", "1", "5", "25", "--max-windows", "16", "--physics-states", "8"],
    "serve-checkpoints": [],
    "plan": ["--seconds", "0.3"],
    "report": [],
    "view": ["--max-episodes", "1"],
}


def readme_sequence() -> list[str]:
    """The ``loco ...`` lines of the first bash block under "## Five minutes with loco"."""
    text = (REPO / "README.md").read_text()
    section = text.split("## Five minutes with loco", 1)[1]
    block = section.split("```bash", 1)[1].split("```", 1)[0]
    return [line.split("  #")[0].strip() for line in block.strip().splitlines() if line.strip()]


def test_readme_block_is_the_one_run_folder_sequence() -> None:
    lines = readme_sequence()
    assert [shlex.split(line)[1] for line in lines] == list(TINY)
    for line in lines[1:]:  # every stage after launch takes the run folder first
        assert shlex.split(line)[2] == "runs/<id>", line


@pytest.mark.slow
def test_readme_sequence_ends_in_a_complete_report(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    port = str(free_port())
    server = None
    logs = []
    try:
        for line in readme_sequence():
            line = line.split("&&")[0].replace("<id>", RUN_ID).replace("7450", port)
            background = line.endswith("&")
            words = shlex.split(line.rstrip("&"))
            command = words[1]
            argv = [sys.executable, "-m", "pipeline.cli", *words[1:], *TINY[command]]
            if background:
                server = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          text=True)
                time.sleep(3.0)
                assert server.poll() is None, server.communicate()
                continue
            out = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
            logs.append((command, out.stderr))
            assert out.returncode == 0, f"{line}\n{out.stderr[-3000:]}"
            assert "deprecated" not in out.stderr, out.stderr  # the README uses today's flags
            if command in ("learn", "eval-dynamics", "plan", "report"):  # stdout: only the command's JSON
                for text in out.stdout.splitlines():
                    json.loads(text)
            if command == "report":
                summary = json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=20)
    run = tmp_path / "runs" / RUN_ID
    for sub in ("checkpoints", "eval", "plan", "report"):
        assert (run / sub).is_dir(), sub
    assert not (tmp_path / "checkpoints").exists() and not (tmp_path / "eval").exists()  # nothing outside the run
    # the five-minute sequence runs no `loco eval-push` (minutes of MuJoCo per trial set): the report names
    # its push section as missing instead of drawing it empty; every section the sequence feeds is there
    assert summary["missing_sections"] == ["push"], summary
    assert set(summary["figures"]) == {"dynamics_loss.png", "prediction_error.png", "controller_hz.png",
                                       "planner_tracking.png"}, summary
    not_fed = ["sample_efficiency.png", "push_survival.png", "command_survival.png", "survival_vs_error.png"]
    assert summary["missing"] == not_fed  # not asked for in this sequence
    for name in not_fed:
        assert not (run / "report" / name).exists(), name  # no empty-axes figure
    md = (run / "report" / "report.md").read_text()
    for heading in ("## Data", "## Dynamics models", "## Planner", "### Stand-ins for missing checkpoints",
                    "## Figures"):
        assert heading in md, heading
    assert re.search(r"\| lnn_fd \| realtime \| trained \|", md), md
    assert (run / "plan" / "lnn_fd.rrd").is_file() and (run / "view.rrd").is_file()
