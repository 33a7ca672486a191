"""``loco plan``: records, Rerun traces, sha256 refusal, and checkpoints fetched over Zenoh."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from learners.heads import ActuatorNet, DreamerHeads, StateEstimator
from learners.store import CheckpointError, save_checkpoint
from pipeline.bus import BusConfig, free_port, open_session, tcp_endpoint
from planners import service
from planners.loading import LocalSource, ZenohSource, load_components, random_dynamics
from planners.rerun_trace import read_entities

REPO = Path(__file__).resolve().parents[2]
RECORD_FIELDS = {"variant", "preset", "weights", "rmse_lin_vel_xy", "rmse_yaw_rate", "fall_rate", "return_mean",
                 "median_hz", "p25_hz", "p75_hz", "min_hz", "max_hz"}


def make_store(root: Path) -> Path:
    """A checkpoint root with (untrained) lnn_fd, bnn, actuator and dreamer checkpoints."""
    save_checkpoint(root, "lnn_fd", random_dynamics("lnn_fd"), {"q_feature_index": [2, 3, 4, *range(6, 18)]})
    save_checkpoint(root, "bnn", random_dynamics("bnn"), {})
    save_checkpoint(root, "actuator", ActuatorNet(), {})
    save_checkpoint(root, "dreamer", DreamerHeads(), {})
    save_checkpoint(root, "estimator", StateEstimator(), {})
    return root


def corrupt(root: Path, variant: str) -> None:
    weights = root / variant / "0" / "weights.pt"
    data = bytearray(weights.read_bytes())
    data[-10] ^= 0xFF
    weights.write_bytes(bytes(data))


def test_oracle_episode_writes_record_and_rrd(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rrd, out = tmp_path / "plan.rrd", tmp_path / "out"
    code = service.main(["--variant", "oracle", "--preset", "test", "--seconds", "0.2", "--rrd", str(rrd),
                         "--out", str(out), "--checkpoints", str(tmp_path / "none")])
    assert code == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(record) >= RECORD_FIELDS and record["variant"] == "oracle" and record["steps"] == 10
    assert record["min_hz"] <= record["p25_hz"] <= record["median_hz"] <= record["p75_hz"] <= record["max_hz"]
    assert (out / "plan_oracle_test.json").is_file()
    entities = read_entities(rrd)
    for name in ("world/robot/trunk", "world/robot/FL_calf", "world/floor", "world/trail", "world/plan",
                 "world/samples", "plots/velocity/cmd_vx", "plots/velocity/actual_vx", "plots/hz",
                 "plots/prediction/height_pred", "plots/prediction/height_actual", "events"):
        assert name in entities, name
    assert any(e.startswith("world/robot/trunk/geom_") for e in entities)  # the static mesh
    assert RrdReader(str(rrd)).blueprints(), "the .rrd carries a blueprint"


def test_refuses_a_checkpoint_whose_sha256_does_not_match(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = make_store(tmp_path / "ckpt")
    corrupt(root, "lnn_fd")
    with pytest.raises(CheckpointError, match="sha256"):
        load_components("lnn_fd", LocalSource(root))
    code = service.main(["--variant", "lnn_fd", "--checkpoints", str(root), "--seconds", "0.1", "--privileged"])
    assert code == 2
    assert "sha256" in capsys.readouterr().err


def test_local_checkpoints_estimator_in_the_loop_and_follow(tmp_path: Path) -> None:
    root = make_store(tmp_path / "ckpt")
    cfg = service.PlanConfig(variant=("lnn_fd",), checkpoints=root, preset="test", seconds=0.06, follow=True)
    evaluator = service.Evaluator(cfg, "lnn_fd", LocalSource(root), trace=None)
    record = evaluator.run()
    assert record["weights"] == "trained" and not record["privileged"]
    assert record["components"]["state"].startswith("estimator estimator/0")
    assert record["components"]["warm_policy"] == "dreamer"
    assert evaluator._maybe_follow() is None  # nothing newer yet
    save_checkpoint(root, "lnn_fd", random_dynamics("lnn_fd"), {"q_feature_index": [2, 3, 4, *range(6, 18)]})
    text = evaluator._maybe_follow()
    assert text is not None and "version 1" in text
    assert evaluator.comps.origin["dynamics"].startswith("lnn_fd/1 ")


def test_policy_variant_runs_the_cloned_policy_alone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = make_store(tmp_path / "ckpt")
    record = service.Evaluator(service.PlanConfig(variant=("policy",), checkpoints=root, seconds=0.1), "policy",
                               LocalSource(root), trace=None).run()
    assert record["components"]["warm_policy"] == "dreamer" and record["components"]["dynamics"] == "none"
    assert record["steps"] == 5 and record["weights"] == "trained"
    (tmp_path / "empty").mkdir()
    assert service.main(["--variant", "policy", "--checkpoints", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no dreamer checkpoint" in err[0]


def test_missing_dynamics_checkpoint_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "ckpt").mkdir()
    assert service.main(["--variant", "lnn_diag", "--checkpoints", str(tmp_path / "ckpt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no lnn_diag checkpoint" in err[0]


@pytest.fixture
def checkpoint_server(tmp_path: Path):  # type: ignore[no-untyped-def]
    """``loco serve-checkpoints`` in its own process on a free loopback port."""
    root = make_store(tmp_path / "served")
    corrupt(root, "bnn")
    port = free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "serve-checkpoints", "--checkpoints", str(root), "--mode", "peer",
         "--listen", tcp_endpoint(port), "--connect"],
        cwd=REPO, env=env, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # "serving ..." once the queryable is declared
        assert "serving" in line, line
        yield tcp_endpoint(port)
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_fetches_checkpoints_over_zenoh(checkpoint_server: str, tmp_path: Path) -> None:
    bus = BusConfig(mode="peer", connect=(checkpoint_server,), listen=())
    cfg = service.PlanConfig(variant=("lnn_fd",), from_zenoh=True, bus=bus, preset="test", seconds=0.1,
                             privileged=True, cache_dir=tmp_path / "cache", fetch_timeout=5.0)
    deadline = time.monotonic() + 10
    while True:  # the peers may need a moment to link up
        try:
            (record,) = service.run(cfg)
            break
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)
    assert record["weights"] == "trained"
    assert record["components"]["dynamics"].startswith("lnn_fd/0 sha256:")
    assert record["components"]["actuator"].startswith("actuator/0")
    assert (tmp_path / "cache" / "lnn_fd" / "0" / "weights.pt").is_file()
    # the served bnn was corrupted: the server refuses it and the planner does not load anything
    session = open_session(bus)
    try:
        with pytest.raises(CheckpointError, match="sha256"):
            ZenohSource(session, tmp_path / "cache", timeout=5.0).resolve("bnn")
    finally:
        session.close()


def test_expert_is_found_the_same_way_as_every_store_variant(tmp_path: Path) -> None:
    """A root without an expert gets the shipped one (as launch/collect/eval-expert do); its own wins."""
    from learners.ppo.checkpoint import ActorSpec, build_actor, save_expert
    from learners.store import shipped_root
    from pipeline.sim.config import ObsConfig

    comps = load_components("expert", LocalSource(tmp_path / "empty"), want_estimator=False)
    assert comps.expert is not None and comps.origin["expert"].startswith("expert/1800 ")
    assert comps.origin["expert"].endswith("(shipped)")
    assert comps.expert.path.parent == shipped_root() / "expert"
    obs = ObsConfig(base_ang_vel=True, gait_phase=True)
    spec = ActorSpec(obs.dim, (8,), True, 0.3, obs)
    save_expert(tmp_path / "own", build_actor(spec), spec, version=2, config={}, samples=1, wall_time_s=0.0,
                metrics={})
    own = load_components("expert", LocalSource(tmp_path / "own"), want_estimator=False)
    assert own.origin["expert"].startswith("expert/2 ") and "(shipped)" not in own.origin["expert"]


def test_every_fallback_is_a_warning_and_in_the_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "ckpt"
    save_checkpoint(root, "lnn_fd", random_dynamics("lnn_fd"), {"q_feature_index": [2, 3, 4, *range(6, 18)]})
    out = tmp_path / "plan"
    assert service.main(["--variant", "lnn_fd", "bnn", "--checkpoints", str(root), "--preset", "test",
                         "--seconds", "0.06", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    err = captured.err
    for text in ("no estimator checkpoint: planning from the TRUE simulator state",
                 "no actuator checkpoint: rollouts use the PD law", "no dreamer checkpoint",
                 "MPPI warm-starts from the expert"):
        assert f"loco plan: warning: lnn_fd: {text}" in err, err
    assert "loco plan: warning: bnn skipped: no bnn checkpoint found" in err  # an absent variant is named
    records = [json.loads(line) for line in captured.out.splitlines() if line.startswith("{")]
    assert [r["variant"] for r in records] == ["lnn_fd"]
    assert len(records[0]["fallbacks"]) == 4
    detail = json.loads((out / "plan_lnn_fd_test.json").read_text())
    assert detail["record"]["fallbacks"] == records[0]["fallbacks"]
    # an explicit --privileged is what the user asked for: no warning about the state
    assert service.main(["--variant", "lnn_fd", "--checkpoints", str(root), "--preset", "test", "--seconds",
                         "0.04", "--privileged"]) == 0
    assert "TRUE simulator state" not in capsys.readouterr().err


def test_plan_takes_the_run_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "runs" / "r1"
    make_store(run / "checkpoints")
    assert service.main([str(run), "--variant", "lnn_fd", "--preset", "test", "--seconds", "0.04"]) == 0
    capsys.readouterr()
    assert (run / "plan" / "plan_lnn_fd_test.json").is_file() and (run / "plan" / "lnn_fd.rrd").is_file()
    assert service.main([str(tmp_path / "nope"), "--variant", "lnn_fd"]) == 2
    assert "not a run folder" in capsys.readouterr().err
