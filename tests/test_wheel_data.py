"""The shipped expert is package data: a wheel carries it and the default finds it once installed."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_ships_the_expert_and_the_default_finds_it_installed(tmp_path: Path) -> None:
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(tmp_path / "dist"), str(REPO)], capture_output=True, text=True, timeout=600,
                           cwd=tmp_path)
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "dist").glob("loco-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"learners/ppo/data/expert/latest", "learners/ppo/data/expert/1800/weights.pt",
            "learners/ppo/data/expert/1800/manifest.json"} <= names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = ("import learners.ppo.policy as p; e = p.load_actor(); "
            "print(e.path, e.manifest.version, p.__file__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                         env=env)
    assert out.returncode == 0, out.stderr
    path, version, module = out.stdout.split()
    assert version == "1800" and Path(path).is_relative_to(site) and Path(module).is_relative_to(site)
