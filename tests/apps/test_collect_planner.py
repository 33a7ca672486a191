"""``loco launch --policy planner`` / ``loco collect-planner``: the planner's own closed loop, recorded.

Real router, recorder and collector processes on loopback, a real MCAP archive, the real planner
(MPPI over an untrained bnn with untrained dreamer heads and estimator, sha256-verified checkpoints).
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from apps import collect_planner
from tests.apps.test_launch import _loco
from tests.pipeline.test_recorder_harness import mcap_seqs, read_manifest


def make_store(root: Path) -> Path:
    """A checkpoint root with untrained bnn, actuator, dreamer and estimator checkpoints."""
    from learners.heads import ActuatorNet, DreamerHeads, StateEstimator
    from learners.registry import config_to_dict, default_config
    from learners.store import save_checkpoint
    from planners.loading import random_dynamics

    save_checkpoint(root, "bnn", random_dynamics("bnn"), config_to_dict(default_config("bnn")))
    save_checkpoint(root, "actuator", ActuatorNet(), {})
    save_checkpoint(root, "dreamer", DreamerHeads(), {})
    save_checkpoint(root, "estimator", StateEstimator(), {})
    return root


def _planner_rows_replayed(root: Path, seed: int, envs: int) -> np.ndarray:
    """The first step's actions (envs, 12) as a fresh planner computes them for the collector's env."""
    from collectors.main import CollectConfig, collector_env_config
    from pipeline.sim.env import Go1BatchEnv
    from planners.collect import PlannerPolicyConfig, load_planner_policy

    policy = load_planner_policy(PlannerPolicyConfig(checkpoints=root, variant="bnn", preset="test"), seed=seed)
    env = Go1BatchEnv(collector_env_config(CollectConfig(envs=envs, seed=seed, episode_s=1.0, push="kick",
                                                         push_interval_s=0.5), policy.obs_config))
    policy.bind(env)
    obs = env.reset()
    policy.reset()
    return policy(obs)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_launch_policy_planner_records_the_planners_closed_loop_and_stops_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    from pipeline.archive.reader import open_run
    from schemas import FIELD_NAMES

    root = make_store(tmp_path / "ckpt")
    run_dir = tmp_path / "runs" / "P1"
    proc = _loco("launch", "--run-id", "P1", "--out", str(tmp_path / "runs"), "--collectors", "1", "--envs", "2",
                 "--batch", "8", "--policy", "planner", "--checkpoints", str(root), "--variant", "bnn", "--preset",
                 "test", "--push", "kick", "--push-interval-s", "0.5", "--episode-s", "1", "--seed", "3", cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            manifest = read_manifest(run_dir)
            accounts = manifest.collectors.values() if manifest else ()
            if len(accounts) == 1 and all(a.received >= 3 for a in accounts):
                break
            time.sleep(0.2)
        else:
            pytest.fail("no data from the planner collector")
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            import os

            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["stopped"] == ["c0"] and summary["missing"] == 0 and summary["lost"] == []
    manifest = read_manifest(run_dir)
    assert manifest is not None and manifest.finished
    assert sorted(mcap_seqs(run_dir)["c0"]) == list(range(manifest.collectors["c0"].last_seq + 1))
    collector = json.loads((run_dir / "logs" / "c0.out").read_text().strip().splitlines()[-1])
    assert collector["reason"] == "signal" and collector["acked"] and collector["planner_median_hz"] > 0

    run = open_run(run_dir)
    headers = [h for h, _ in run.iter_batches()]
    assert {h.policy_id for h in headers} == {"planner:bnn/0+dreamer/0+test"}
    start = next(e for e in run.iter_events() if e.kind == "start")
    assert start.data["policy_id"] == "planner:bnn/0+dreamer/0+test"
    cols = run.read_columns(list(FIELD_NAMES))
    assert set(cols) == set(FIELD_NAMES)  # the archive schema, column for column
    n = len(cols["step"])
    assert n == summary["transitions"] == collector["transitions"] > 0
    np.testing.assert_array_equal(cols["policy_action"], cols["action"])  # no --noise: applied = planned
    # policy_action is the planner's own output: a fresh planner on the same env reproduces step 0
    first = [int(np.flatnonzero(mine & (cols["episode_id"] == cols["episode_id"][mine].min()) & (cols["step"] == 0))[0])
             for mine in (cols["env_id"] == e for e in (0, 1))]
    np.testing.assert_allclose(cols["policy_action"][first], _planner_rows_replayed(root, 3, 2), atol=1e-5)
    # and the learners read it like expert data
    from learners.dataset import OfflineDataset

    assert len(OfflineDataset.from_archive(run_dir)) == n


def test_noise_goes_to_the_executed_action_and_the_planner_is_told(tmp_path: Path) -> None:
    root = make_store(tmp_path / "ckpt")
    cfg = collect_planner.CollectPlannerConfig(
        collect=collect_planner.CollectConfig(envs=2, noise=0.3, seed=1),
        planner=collect_planner.PlannerPolicyConfig(checkpoints=root, variant="bnn", preset="test"))
    policy = collect_planner.planner_collector_policy(cfg)
    assert policy.policy_id == "planner:bnn/0+dreamer/0+test+noise0.3"
    from collectors.main import collector_env_config
    from pipeline.sim.env import Go1BatchEnv

    env = Go1BatchEnv(collector_env_config(cfg.collect, policy.info.obs_config))
    policy.bind(env)
    obs = env.reset()
    policy.reset()
    told: list[np.ndarray] = []
    base = policy.base
    real = base.executed
    base.executed = lambda a: (told.append(np.array(a)), real(a))  # type: ignore[method-assign]
    action, clean = policy.act(obs)
    assert not np.allclose(action, clean) and np.allclose(told[0], action)  # the controllers saw the noisy action
    ctrl = base.controllers[1]
    assert ctrl.err_hist is not None and ctrl.index == 1
    base.close()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--variant", "expert"], "unknown planner variant 'expert'"),
        (["--checkpoint", "x"], "--checkpoint names an expert"),
        (["--policy", "expert"], "--policy is `loco collect`'s"),
        (["--checkpoints", "nowhere"], "no checkpoint directory at nowhere"),
        (["--preset", "fast"], "invalid choice 'fast'"),
    ],
)
def test_bad_planner_arguments_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                                           message: str) -> None:
    assert collect_planner.main(["--run-id", "B1", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_missing_dreamer_or_a_stale_checkpoint_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    from learners.store import save_checkpoint
    from planners.loading import random_dynamics

    root = make_store(tmp_path / "ck")
    shutil.rmtree(root / "dreamer")
    assert collect_planner.main(["--checkpoints", str(root), "--variant", "bnn"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no dreamer checkpoint" in err[0], err
    save_checkpoint(tmp_path / "old", "bnn", random_dynamics("bnn"), {})  # sizes of another model config
    assert collect_planner.main(["--checkpoints", str(tmp_path / "old"), "--variant", "bnn"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not load into this code's bnn planner" in err[0], err


def test_launch_policy_planner_refuses_missing_checkpoints_before_starting_anything(tmp_path: Path) -> None:
    proc = _loco("launch", "--run-id", "V3", "--out", str(tmp_path / "runs"), "--policy", "planner",
                 "--checkpoints", str(tmp_path / "nowhere"), "--variant", "bnn", "--no-progress", cwd=tmp_path)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and "no checkpoint directory" in err, err
    assert not (tmp_path / "runs").exists()
