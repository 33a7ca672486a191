"""PPO expert: one real TorchRL iteration, normaliser maths, checkpoint round trip, the shipped expert."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from learners.ppo.checkpoint import OLD_FORMAT, ActorSpec, convert, find_expert, save_expert
from learners.ppo.config import TrainConfig, expert_obs_config
from learners.ppo.evaluate import command_sweep, run_episodes, run_sweep, summarise
from learners.ppo.networks import Actor, RunningNorm, scripted_action
from learners.ppo.policy import DEFAULT_EXPERT, load_actor
from learners.ppo.train import Trainer
from learners.store import CheckpointError, load_checkpoint, shipped_root
from pipeline.errors import UserError
from pipeline.provenance import sha256_file, to_jsonable
from pipeline.sim.config import ObsConfig
from pipeline.sim.policies import ScriptedTrot

TINY = dict(envs=3, steps_per_env=8, actor_hidden=(32, 16), critic_hidden=(32, 16), progress=False)


def tiny_config(tmp_path: Path, **kw: object) -> TrainConfig:
    return TrainConfig(out=tmp_path / "ckpts", **{**TINY, **kw})  # type: ignore[arg-type]


def test_running_norm_matches_pooled_statistics() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(2.0, 3.0, (50, 4)), rng.normal(-1.0, 0.5, (30, 4))
    norm = RunningNorm(4)
    norm.update(torch.as_tensor(a, dtype=torch.float32))
    norm.update(torch.as_tensor(b, dtype=torch.float32))
    pooled = np.concatenate([a, b])
    np.testing.assert_allclose(norm.mean.numpy(), pooled.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), pooled.var(0), rtol=1e-4)
    assert float(norm.count) == 80
    x = torch.tensor([[100.0, 0.0, 0.0, 0.0]])
    assert float(norm(x)[0, 0]) == pytest.approx(5.0)  # clipped


def test_residual_actor_starts_at_the_scripted_trot() -> None:
    obs_cfg = expert_obs_config()
    actor = Actor(obs_cfg.dim, (16,), residual=True, init_std=0.3)
    torch.nn.init.zeros_(actor.net[-1].weight)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(5, obs_cfg.dim))
    angle = rng.uniform(0, 2 * np.pi, 5)
    obs[:, -2], obs[:, -1] = np.sin(angle), np.cos(angle)
    loc, scale = actor(torch.as_tensor(obs, dtype=torch.float32))
    np.testing.assert_allclose(loc.detach().numpy(), scripted_action(obs), atol=1e-5)
    np.testing.assert_allclose(scale.detach().numpy(), 0.3, rtol=1e-5)
    # the base is the scripted trot at the same phase and command
    trot = ScriptedTrot(5, 0.02)
    trot.phase = angle / (2 * np.pi)
    np.testing.assert_allclose(scripted_action(obs), trot(obs), atol=1e-9)


def test_one_ppo_iteration_end_to_end(tmp_path: Path) -> None:
    trainer = Trainer(tiny_config(tmp_path))
    before = {k: v.clone() for k, v in trainer.actor.state_dict().items()}
    critic_before = [p.clone() for p in trainer.critic.parameters()]
    batch = next(iter(trainer.collector))
    assert batch.shape == (3, 8)
    row = trainer.step(batch)
    trainer.collector.shutdown()
    for key in ("loss_objective", "loss_critic", "loss_entropy", "kl", "lr", "std"):
        assert np.isfinite(row[key]), key
    after = trainer.actor.state_dict()
    assert not torch.equal(before["net.0.weight"], after["net.0.weight"])
    assert not torch.equal(before["obs_norm.mean"], after["obs_norm.mean"])  # normaliser updated
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, trainer.critic.parameters()))
    assert "advantage" in batch and "value_target" in batch


def test_train_writes_checkpoint_and_resumes(tmp_path: Path) -> None:
    cfg = tiny_config(tmp_path, total_steps=48, save_every=1, eval_every=1000)
    trainer = Trainer(cfg)
    assert trainer.run() == tmp_path / "ckpts" / "expert" / "2"
    out = tmp_path / "ckpts" / "expert"
    assert {"latest", "metrics.csv", "curve.png", "train_state.pt", "2"} <= {p.name for p in out.iterdir()}
    assert not (out / "1").exists()  # untagged versions are pruned
    assert trainer.iteration == 2
    resumed = Trainer(dataclasses.replace(cfg, total_steps=96, resume=True))
    assert resumed.iteration == 2 and resumed.samples == 48
    torch.testing.assert_close(resumed.actor.state_dict(), trainer.actor.state_dict(), rtol=0, atol=0)
    resumed.run()
    assert resumed.iteration == 4
    assert load_actor(out).manifest.samples == 96 and load_actor(out).manifest.version == 4
    assert load_actor(tmp_path / "ckpts").path == out / "4"  # a store root finds its expert/
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 4


def _spec() -> ActorSpec:
    obs_cfg = ObsConfig(base_ang_vel=True, gait_phase=True)
    return ActorSpec(obs_cfg.dim, (32, 16), True, 0.3, obs_cfg)


def _actor(spec: ActorSpec) -> Actor:
    actor = Actor(spec.obs_dim, spec.hidden, spec.residual, spec.init_std)
    for p in actor.parameters():
        p.data.normal_()
    actor.obs_norm.update(torch.randn(64, spec.obs_dim) * 3 + 1)
    return actor


def _saved(tmp_path: Path) -> tuple[Actor, Path]:
    spec = _spec()
    actor = _actor(spec)
    path = save_expert(tmp_path / "ckpt", actor, spec, version=7, config={"a": [1, 2]}, samples=123,
                       wall_time_s=4.5, metrics={"lin_vel_rmse": 0.1})
    return actor, path


def test_checkpoint_round_trip_is_exact(tmp_path: Path) -> None:
    actor, path = _saved(tmp_path)
    assert path == tmp_path / "ckpt" / "expert" / "7"
    assert (tmp_path / "ckpt" / "expert" / "latest").read_text().strip() == "7"  # the store's text file
    raw = torch.load(path / "weights.pt", weights_only=True)  # the store's format: plain tensors and builtins
    assert set(raw) == {"state_dict", "config"} and raw["config"]["variant"] == "expert"
    expert = load_actor(path)
    torch.testing.assert_close(expert.actor.state_dict(), actor.state_dict(), rtol=0, atol=0)
    assert expert.obs_config == ObsConfig(base_ang_vel=True, gait_phase=True)
    assert expert.manifest.version == 7 and expert.manifest.samples == 123 and expert.manifest.variant == "expert"
    assert expert.manifest.sha256 == sha256_file(path / "weights.pt")
    obs = np.random.default_rng(0).normal(size=(4, expert.obs_dim))
    with torch.no_grad():
        want = actor.mean_action(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    np.testing.assert_array_equal(expert(obs), want.astype(np.float64))
    assert expert(obs).shape == (4, 12)
    # a store variant like every other: the generic loader rebuilds the same actor
    generic = load_checkpoint(tmp_path / "ckpt" / "expert").build()
    torch.testing.assert_close(generic.state_dict(), actor.state_dict(), rtol=0, atol=0)


def test_checkpoint_with_modified_weights_is_refused(tmp_path: Path) -> None:
    _, path = _saved(tmp_path)
    data = bytearray((path / "weights.pt").read_bytes())
    data[-100] ^= 0xFF
    (path / "weights.pt").write_bytes(bytes(data))
    with pytest.raises(UserError, match="sha256"):
        load_actor(path)
    with pytest.raises(UserError, match="no expert checkpoint"):
        load_actor(tmp_path / "missing")


def _old_layout(directory: Path, actor: Actor, spec: ActorSpec, version: int) -> None:
    """The pre-store layout, written as the old ``save_checkpoint`` wrote it (``latest/actor.pt``)."""
    from schemas.manifest import CheckpointManifest

    d = directory / "latest"
    d.mkdir(parents=True)
    torch.save({"format": OLD_FORMAT, "actor": actor.state_dict(), "obs_dim": spec.obs_dim, "hidden": list(spec.hidden),
                "residual": spec.residual, "init_std": spec.init_std, "obs_config": to_jsonable(spec.obs)},
               d / "actor.pt")
    m = CheckpointManifest(variant="ppo_expert", version=version, created_unix_ns=5, git_rev="abc123",
                           config={"envs": 96}, data_hash="online-ppo", samples=4096, wall_time_s=12.5,
                           metrics={"eval_lin_vel_rmse": 0.076}, weights_file="actor.pt",
                           sha256=sha256_file(d / "actor.pt"))
    (d / "manifest.json").write_text(m.to_json())
    (directory / "metrics.csv").write_text("iteration\n1\n")


def test_old_layout_is_refused_with_the_command_and_converts_in_place(tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    spec = _spec()
    actor = _actor(spec)
    old = tmp_path / "checkpoints" / "expert"
    _old_layout(old, actor, spec, version=1800)
    with pytest.raises(CheckpointError, match=f"loco convert-expert {old} --out {old.parent}"):
        load_actor(old)
    with pytest.raises(CheckpointError, match="convert-expert"):
        find_expert(None, roots=[old.parent])  # the search path refuses it too, never skips it
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "convert-expert", str(old), "--out", str(old.parent)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.splitlines()[-1])["tags"] == {"latest": 1800}
    expert = load_actor(old)
    torch.testing.assert_close(expert.actor.state_dict(), actor.state_dict(), rtol=0, atol=0)
    m = expert.manifest
    assert (m.variant, m.version, m.samples, m.wall_time_s, m.git_rev) == ("expert", 1800, 4096, 12.5, "abc123")
    assert m.metrics == {"eval_lin_vel_rmse": 0.076} and m.config["envs"] == 96
    assert m.config["converted_from"]["format"] == OLD_FORMAT
    assert (old / "1800" / "metrics.csv").is_file()
    with pytest.raises(UserError, match="no old-layout"):
        convert(tmp_path / "nothing-here", tmp_path / "x")


def test_shipped_expert_is_package_data_found_from_any_directory(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert shipped_root() / "expert" == DEFAULT_EXPERT and DEFAULT_EXPERT.is_absolute()
    assert find_expert() == DEFAULT_EXPERT / (DEFAULT_EXPERT / "latest").read_text().strip()
    assert find_expert(None, roots=[tmp_path / "no-such-root"]) == find_expert()
    # a root holding its own expert wins over the shipped one
    spec = _spec()
    save_expert(tmp_path / "mine", _actor(spec), spec, version=3, config={}, samples=1, wall_time_s=0.0, metrics={})
    assert find_expert(None, roots=[tmp_path / "mine"]) == tmp_path / "mine" / "expert" / "3"


def test_command_sweep_is_stratified() -> None:
    c = command_sweep(10, seed=3)
    assert c.shape == (10, 3)
    for col, (lo, hi) in zip(c.T, ((-0.5, 1.0), (-0.3, 0.3), (-1.0, 1.0))):
        strata = np.floor((col - lo) / (hi - lo) * 10).astype(int)
        assert sorted(strata) == list(range(10))


def test_summarise_pools_hand_computed_sums() -> None:
    per = {
        "lin_sq": np.array([0.04, 0.0]), "yaw_sq": np.array([0.0, 0.36]), "counted": np.array([1.0, 3.0]),
        "fell": np.array([False, True]), "episode_s": np.array([10.0, 4.0]),
        "torque": np.array([6.0, 2.0]), "torque_n": np.array([2.0, 2.0]),
    }
    m = summarise(per)
    assert m["lin_vel_rmse"] == pytest.approx(0.1)
    assert m["yaw_rate_rmse"] == pytest.approx(0.3)
    assert m["fall_rate"] == 0.5 and m["mean_episode_s"] == 7.0 and m["mean_abs_torque"] == 2.0


def test_scripted_sweep_runs_and_stands(tmp_path: Path) -> None:
    m = run_sweep(scripted_action, expert_obs_config(), np.zeros((2, 3)), seconds=1.0, settle_s=0.5)
    assert m["fall_rate"] == 0.0 and m["lin_vel_rmse"] < 0.3 and m["mean_abs_torque"] > 0


def test_shipped_expert_walks_at_half_a_metre_per_second() -> None:
    expert = load_actor()
    assert expert.manifest.metrics["eval_lin_vel_rmse"] == pytest.approx(0.076, abs=5e-4)  # README's figure
    commands = np.tile([0.5, 0.0, 0.0], (4, 1))
    per = run_episodes(expert, expert.obs_config, commands, seconds=5.0, settle_s=1.0, seed=5)
    m = summarise(per)
    assert m["fall_rate"] == 0.0, m
    assert np.all(np.abs(per["mean_vel"][:, 0] - 0.5) <= 0.2), per["mean_vel"]
    assert m["lin_vel_rmse"] <= 0.2, m


def test_eval_expert_finds_the_shipped_expert_from_a_scratch_directory(tmp_path: Path) -> None:
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2]), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "eval-expert", "--episodes", "1", "--seconds", "0.4",
                          "--settle-s", "0.2", "--no-table"], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    record = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(record["checkpoint"]) == DEFAULT_EXPERT / "1800" and record["samples"] == 4147200
