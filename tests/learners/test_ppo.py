"""PPO expert: one real TorchRL iteration, normaliser maths, checkpoint round trip, the shipped expert."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from learners.ppo.checkpoint import ActorSpec, save_checkpoint
from learners.ppo.config import TrainConfig, expert_obs_config
from learners.ppo.evaluate import command_sweep, run_episodes, run_sweep, summarise
from learners.ppo.networks import Actor, RunningNorm, scripted_action
from learners.ppo.policy import DEFAULT_EXPERT, load_actor
from learners.ppo.train import Trainer
from pipeline.errors import UserError
from pipeline.provenance import sha256_file
from pipeline.sim.config import ObsConfig
from pipeline.sim.policies import ScriptedTrot

TINY = dict(envs=3, steps_per_env=8, actor_hidden=(32, 16), critic_hidden=(32, 16), progress=False)


def tiny_config(tmp_path: Path, **kw: object) -> TrainConfig:
    return TrainConfig(out=tmp_path / "expert", **{**TINY, **kw})  # type: ignore[arg-type]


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
    trainer.run()
    out = tmp_path / "expert"
    assert {"latest", "metrics.csv", "curve.png", "train_state.pt"} <= {p.name for p in out.iterdir()}
    assert trainer.iteration == 2
    resumed = Trainer(dataclasses.replace(cfg, total_steps=96, resume=True))
    assert resumed.iteration == 2 and resumed.samples == 48
    torch.testing.assert_close(resumed.actor.state_dict(), trainer.actor.state_dict(), rtol=0, atol=0)
    resumed.run()
    assert resumed.iteration == 4
    assert load_actor(out / "latest").manifest.samples == 96
    assert len((out / "metrics.csv").read_text().splitlines()) == 1 + 4


def _saved(tmp_path: Path) -> tuple[Actor, Path]:
    obs_cfg = ObsConfig(base_ang_vel=True, gait_phase=True)
    spec = ActorSpec(obs_cfg.dim, (32, 16), True, 0.3, obs_cfg)
    actor = Actor(spec.obs_dim, spec.hidden, spec.residual, spec.init_std)
    for p in actor.parameters():
        p.data.normal_()
    actor.obs_norm.update(torch.randn(64, spec.obs_dim) * 3 + 1)
    path = tmp_path / "ckpt"
    save_checkpoint(path, actor.state_dict(), spec, version=7, config={"a": [1, 2]}, samples=123,
                    wall_time_s=4.5, metrics={"lin_vel_rmse": 0.1})
    return actor, path


def test_checkpoint_round_trip_is_exact(tmp_path: Path) -> None:
    actor, path = _saved(tmp_path)
    raw = torch.load(path / "actor.pt", weights_only=True)  # plain tensors and builtins only
    assert raw["format"] == "loco.ppo_expert.v1"
    expert = load_actor(path)
    torch.testing.assert_close(expert.actor.state_dict(), actor.state_dict(), rtol=0, atol=0)
    assert expert.obs_config == ObsConfig(base_ang_vel=True, gait_phase=True)
    assert expert.manifest.version == 7 and expert.manifest.samples == 123
    assert expert.manifest.sha256 == sha256_file(path / "actor.pt")
    obs = np.random.default_rng(0).normal(size=(4, expert.obs_dim))
    with torch.no_grad():
        want = actor.mean_action(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    np.testing.assert_array_equal(expert(obs), want.astype(np.float64))
    assert expert(obs).shape == (4, 12)


def test_checkpoint_with_modified_weights_is_refused(tmp_path: Path) -> None:
    _, path = _saved(tmp_path)
    data = bytearray((path / "actor.pt").read_bytes())
    data[-100] ^= 0xFF
    (path / "actor.pt").write_bytes(bytes(data))
    with pytest.raises(UserError, match="sha256"):
        load_actor(path)
    with pytest.raises(UserError, match="no expert checkpoint"):
        load_actor(tmp_path / "missing")


def test_default_expert_path_does_not_depend_on_cwd() -> None:
    assert DEFAULT_EXPERT.is_absolute()
    repo = Path(__file__).resolve().parents[2]
    assert repo / "checkpoints" / "expert" / "latest" == DEFAULT_EXPERT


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
    if not (DEFAULT_EXPERT / "manifest.json").is_file():
        pytest.skip(f"no shipped expert at {DEFAULT_EXPERT} (train one with `loco train-expert`)")
    expert = load_actor(DEFAULT_EXPERT)
    commands = np.tile([0.5, 0.0, 0.0], (4, 1))
    per = run_episodes(expert, expert.obs_config, commands, seconds=5.0, settle_s=1.0, seed=5)
    m = summarise(per)
    assert m["fall_rate"] == 0.0, m
    assert np.all(np.abs(per["mean_vel"][:, 0] - 0.5) <= 0.2), per["mean_vel"]
    assert m["lin_vel_rmse"] <= 0.2, m
