"""`loco demo --scale smoke` end to end: archive, checkpoints, report with figures, .rrd traces."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

from apps.demo import PLAN_VARIANTS
from pipeline.rerun_robot import read_entities


def test_smoke_demo_end_to_end(tmp_path: Path) -> None:
    env = {"HOME": str(tmp_path), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "demo", "--scale", "smoke", "--out",
                           str(tmp_path / "runs"), "--run-id", "smoke"], capture_output=True, text=True, timeout=900,
                          env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    run = tmp_path / "runs" / "smoke"
    summary = json.loads((run / "demo.json").read_text())
    # the archive: `loco info` counts agree with the recorder's manifest and with what collectors published
    info = subprocess.run([sys.executable, "-m", "pipeline.cli", "info", str(run), "--json"], capture_output=True,
                          text=True, timeout=120)
    assert info.returncode == 0, info.stderr
    stats = json.loads(info.stdout)
    manifest = json.loads((run / "manifest.json").read_text())
    assert stats["totals"]["transitions"] == sum(c["transitions"] for c in manifest["collectors"].values()) == 2400
    assert stats["totals"]["missing"] == 0
    for cid, account in manifest["collectors"].items():
        assert stats["collectors"][cid]["transitions"] == account["transitions"] == 1200
    # checkpoints of every variant and head
    for variant in ("bnn", "lnn_fd", "lnn_diag", "lnn_id", "lnn_com", "estimator", "actuator", "dreamer"):
        assert list((run / "checkpoints" / variant).glob("*/manifest.json")), variant
    # the report: every figure a non-empty PNG, the numbers in its tables parse
    report = run / "report" / "report.md"
    text = report.read_text()
    figures = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert {"dynamics_loss.png", "prediction_error.png", "controller_hz.png", "planner_tracking.png"} <= set(figures)
    for name in figures:
        data = (report.parent / name).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5000, name
    planner_rows = [line for line in text.splitlines() if line.startswith("| lnn_fd | realtime")]
    assert planner_rows
    cells = [c.strip() for c in planner_rows[0].strip("|").split("|")]
    # rmse_lin_vel_xy, rmse_yaw_rate, fall_rate, return_mean, median/p25/p75/min/max Hz: all finite numbers;
    # everything but the return (penalties and falls can make it negative) is >= 0
    values = [float(c) for c in cells[3:]]
    assert len(values) == 9 and all(math.isfinite(v) for v in values)
    assert all(v >= 0 for i, v in enumerate(values) if i != 3)
    # the traces open with Rerun's own reader and hold the robot, plan and plots
    assert len(summary["traces"]) == len(PLAN_VARIANTS)
    entities = read_entities(run / "plan" / "lnn_fd.rrd")
    assert {"world/robot/trunk", "world/floor", "world/trail", "plots/hz"} <= entities
    assert any(e.startswith("plots/velocity/") for e in entities)
