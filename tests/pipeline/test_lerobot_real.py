"""The real LeRobot (0.7.x, its own Python >= 3.12 venv) loads ``loco export --format lerobot``.

LeRobot >= 0.5 needs Python >= 3.12 and brings torch with it, so it lives in a separate venv: ``make
interop-venv`` creates ``.venv-interop`` (LeRobot 0.7.1 and lerobot-doctor 0.2.0, as the ``interop``
extra pins them), or point ``LOCO_INTEROP_PYTHON`` at a Python that has them. Without one, these tests
are skipped with that command in the reason (``pytest -ra`` lists it). The export runs here, in loco's
venv; ``tests/pipeline/lerobot_check.py`` runs there and reports what LeRobot sees. Marked slow (LeRobot's
import alone takes tens of seconds): ``make test-interop`` runs them.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pipeline.archive.lerobot import FPS, TASK, export_lerobot
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run

ROOT = Path(__file__).resolve().parents[2]
CHECK = Path(__file__).with_name("lerobot_check.py")
pytestmark = pytest.mark.slow


def _interop_python() -> Path:
    configured = os.environ.get("LOCO_INTEROP_PYTHON")
    python = Path(configured) if configured else ROOT / ".venv-interop" / "bin" / "python"
    if not python.is_file():
        pytest.skip(f"no LeRobot venv at {python}: run `make interop-venv` (Python 3.12, LeRobot 0.7.1, about "
                    "6 GB with torch) or set LOCO_INTEROP_PYTHON")
    return python


def _run(python: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "PYTHONPATH": "",
           "HF_HOME": os.environ.get("LOCO_INTEROP_HF_HOME", str(Path(args[-1]).parent / "hf-home"))}
    return subprocess.run([str(python), *args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, np.ndarray]]:
    python = _interop_python()
    root = tmp_path_factory.mktemp("lerobot")
    write_synthetic_run(root / "run", "run", collectors=("c0", "c1"), batches=8, envs=2, steps=10, episode_len=30,
                        skip={"c1": [4]})  # c1 lost a batch: the episode around it is split there
    result = export_lerobot(root / "run", root / "export")
    assert result["split_at_gaps"] >= 1
    cols = open_run(root / "run").read_columns(["collector_id", "episode_id", "step", "qpos", "action"])
    return python, Path(result["out"]), cols


def test_real_lerobot_loads_iterates_batches_and_windows(exported: tuple[Path, Path, dict[str, np.ndarray]]) -> None:
    python, out, cols = exported
    proc = _run(python, str(CHECK), str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    info = json.loads((out / "meta" / "info.json").read_text())
    assert seen["lerobot"].startswith("0.7.") and seen["codebase_version"] == "v3.0"
    assert seen["fps"] == FPS == 50 and seen["robot_type"] == "unitree_go1" and seen["tasks"] == [TASK]
    n = len(cols["step"])
    assert seen["num_frames"] == seen["len"] == n == info["total_frames"]
    assert seen["num_episodes"] == info["total_episodes"] and sum(seen["episode_lengths"]) == n
    for name, feat in info["features"].items():
        assert seen["shapes"][name] == feat["shape"] and seen["names"][name] == feat["names"], name
    assert seen["item0"]["observation.qpos"] == [19] and seen["item0"]["action"] == [12]
    assert seen["item0_task"] == TASK and seen["item0"]["next.reward"] == []
    # the first and last frames LeRobot hands out are the run's: c0's first episode, step 0; the last row
    first = (cols["collector_id"].astype(str) == "c0") & (cols["episode_id"] == 0) & (cols["step"] == 0)
    np.testing.assert_allclose(seen["item0_qpos"], cols["qpos"][first][0], rtol=1e-6)
    assert seen["last_index"] == n - 1
    assert seen["batch"]["observation.qpos"] == [8, 19] and seen["batch"]["action"] == [8, 12]
    assert seen["batch"]["next.reward"] == [8] and seen["batch_index"] == list(range(8))
    # delta_timestamps: qpos at t-2, t-1, t and action at t..t+3 frames, padded at the episode's ends
    ep0 = seen["episode_lengths"][0]
    qpos0 = cols["qpos"][(cols["collector_id"].astype(str) == "c0") & (cols["episode_id"] == 0)]
    act0 = cols["action"][(cols["collector_id"].astype(str) == "c0") & (cols["episode_id"] == 0)]
    for w in seen["windows"]:
        i = w["i"]
        assert w["qpos_shape"] == [3, 19] and w["action_shape"] == [4, 12]
        assert w["qpos_pad"] == [i - 2 < 0, i - 1 < 0, False]
        assert w["action_pad"] == [i + d >= ep0 for d in range(4)]
        want_q = qpos0[np.clip([i - 2, i - 1, i], 0, ep0 - 1)]
        want_a = act0[np.clip([i, i + 1, i + 2, i + 3], 0, ep0 - 1)]
        np.testing.assert_allclose(w["qpos"], want_q, rtol=1e-6)
        np.testing.assert_allclose(w["action"], want_a, rtol=1e-6)
    assert seen["window_batch"]["observation.qpos"] == [4, 3, 19] and seen["window_batch"]["action"] == [4, 4, 12]
    assert seen["window_batch"]["action_is_pad"] == [4, 4]


def test_lerobot_doctor_finds_no_fail(exported: tuple[Path, Path, dict[str, np.ndarray]]) -> None:
    python, out, _ = exported
    doctor = python.with_name("lerobot-doctor")
    if not doctor.is_file():
        pytest.skip(f"no lerobot-doctor beside {python}: run `make interop-venv`")
    proc = _run(python, str(doctor), "check", "--json", str(out))
    report = json.loads(proc.stdout[proc.stdout.index("{"):])
    statuses = {c["name"]: c["severity"] for c in report["checks"]}
    assert report["codebase_version"] == "v3.0" and report["overall_severity"] in ("PASS", "WARN"), statuses
    assert "FAIL" not in statuses.values(), statuses
    for name in ("Metadata & Format Compliance", "Temporal Consistency", "Feature Consistency"):
        assert statuses[name] == "PASS", (name, report)
