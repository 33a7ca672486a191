"""`loco view`: MCAP -> .rrd with one entity tree per collector and episode, read back by Rerun."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from pipeline.rerun_robot import read_entities
from pipeline.view import ViewConfig, _episodes
from tests.pipeline.go1_archive import write_go1_run


def test_view_saves_rrd_with_robot_and_plots(tmp_path: Path) -> None:
    run = tmp_path / "runs" / "go1"
    write_go1_run(run, envs=2, batches=2, steps=20, episode_s=0.5)
    out = tmp_path / "view.rrd"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "view", str(run), "--save", str(out)],
                          capture_output=True, text=True, timeout=120, env={"HOME": str(tmp_path), "PATH": "/usr/bin"})
    assert proc.returncode == 0, proc.stderr
    entities = read_entities(out)
    episode_roots = {e.split("/")[2] for e in entities if e.startswith("collectors/c0/")}
    assert len(episode_roots) >= 2
    root = sorted(e for e in entities if e.startswith("collectors/c0/episode_"))[0].split("/robot")[0]
    root = "/".join(root.split("/")[:3])
    assert f"{root}/robot/trunk" in entities
    assert f"{root}/trail" in entities
    plots = root.replace("collectors/", "plots/")
    assert f"{plots}/velocity/cmd_vx" in entities and f"{plots}/velocity/actual_vx" in entities
    assert f"{plots}/reward" in entities and f"{plots}/joints/FL_hip_joint" in entities
    assert "world/floor" in entities


def test_episode_selection_longest_first() -> None:
    cols = {"collector_id": np.array(["a", "a", "a", "b"]), "episode_id": np.array([1, 1, 2, 1]),
            "step": np.array([1, 0, 0, 0])}
    eps = _episodes(cols, ViewConfig(path=Path("x"), max_episodes=2))
    assert eps[0][:2] == ("a", 1) and list(eps[0][2]) == [1, 0]
    assert len(eps) == 2


def test_missing_path_and_truncated_file_are_one_line_errors(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "view", str(tmp_path / "nope"), "--save",
                           str(tmp_path / "o.rrd")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 10)
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "view", str(junk), "--save", str(tmp_path / "o.rrd")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
