"""Estimator, actuator net and dreamer heads: hand-checked maths, and each one learns on sim data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learners.dataset import OfflineDataset
from learners.heads import (
    ActuatorConfig,
    discounted_returns,
    history_features,
    joint_targets,
    obs_context,
)
from learners.registry import build as build_module
from learners.registry import config_to_dict
from learners.train import TrainConfig, Trainer, make_task
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv
from tests.go1_data import columns_from_env

torch.set_num_threads(1)  # 2 shared cores: more threads only spin


@pytest.fixture(scope="module")
def ds() -> OfflineDataset:
    return OfflineDataset.from_columns(columns_from_env(num_envs=4, steps=120, episode_s=1.2, seed=5))


def _train(ds: OfflineDataset, variant: str, steps: int) -> tuple[float, float, Trainer]:
    torch.manual_seed(0)
    task = make_task(variant, ds, hidden=64)
    tr = Trainer(task, ds, TrainConfig(steps=steps, batch_size=128, lr=3e-3, eval_every=steps))
    tr.run(steps, progress=False)
    return tr.history[0]["val_loss"], tr.history[-1]["val_loss"], tr


def test_discounted_returns_by_hand() -> None:
    r = torch.tensor([1.0, 2.0, 3.0, 1.0, 1.0])
    ep = torch.tensor([0, 0, 0, 1, 1])
    term = torch.tensor([False, False, True, False, False])
    g = discounted_returns(r, ep, term, 0.5)
    np.testing.assert_allclose(g.numpy(), [1 + 0.5 * (2 + 0.5 * 3), 2 + 0.5 * 3, 3, 1 + 0.5 * 1, 1])
    boot = torch.tensor([0.0, 0.0, 100.0, 0.0, 4.0])  # terminal ends ignore the bootstrap
    g = discounted_returns(r, ep, term, 0.5, boot)
    np.testing.assert_allclose(g.numpy(), [2.75, 3.5, 3, 1 + 0.5 * 3, 1 + 0.5 * 4])


def test_fall_cost_values_the_fallen_state_at_minus_c() -> None:
    """Only a *terminated* end is worth -C; a truncated one keeps its bootstrap."""
    r = torch.tensor([1.0, 2.0, 3.0, 1.0, 1.0])
    ep = torch.tensor([0, 0, 0, 1, 1])
    term = torch.tensor([False, False, True, False, False])
    boot = torch.tensor([0.0, 0.0, 100.0, 0.0, 4.0])
    g = discounted_returns(r, ep, term, 0.5, boot, fall_cost=8.0)
    np.testing.assert_allclose(g.numpy(), [1 + 0.5 * (2 + 0.5 * (3 - 4)), 2 + 0.5 * (3 - 4), 3 - 4,
                                           1 + 0.5 * 3, 1 + 0.5 * 4])


def test_dreamer_value_targets_carry_the_fall_cost(ds: OfflineDataset) -> None:
    """``--value-fall-cost`` reaches the dreamer's config (saved with the checkpoint) and its value
    targets: rows of a terminated episode drop by gamma^k C; bad costs are refused."""
    from pipeline.errors import UserError

    cols = columns_from_env(num_envs=2, steps=60, episode_s=0.6, seed=6)
    cols["terminated"] = np.asarray(cols["terminated"]).copy()
    episode = np.asarray(cols["episode_id"])
    ends = [int(np.flatnonzero(episode == e).max()) for e in (0, 1)]
    cols["terminated"][ends] = True  # two episodes end in a fall (the sim data has none this short)
    ds = OfflineDataset.from_columns(cols)
    plain = make_task("dreamer", ds, hidden=16)
    costly = make_task("dreamer", ds, hidden=16, value_fall_cost=5.0)
    assert plain.model_cfg.value_fall_cost == 0.0 and costly.model_cfg.value_fall_cost == 5.0
    assert config_to_dict(costly.model_cfg)["value_fall_cost"] == 5.0
    term = ds.td["next", "terminated"].reshape(-1)
    ep = ds.td["episode"]
    fell = torch.isin(ep, ep[term])
    assert fell.any() and (~fell).any(), "the fixture needs falling and surviving episodes"
    diff = plain.value_target - costly.value_target
    torch.testing.assert_close(diff[~fell], torch.zeros(int((~fell).sum())))
    last = term.nonzero().squeeze(1)
    torch.testing.assert_close(diff[last], torch.full((len(last),), 5.0 * 0.99), atol=1e-5, rtol=0)
    for bad in (-1.0, float("nan")):
        with pytest.raises(UserError, match="value-fall-cost"):
            make_task("dreamer", ds, hidden=16, value_fall_cost=bad)


def test_history_features_respect_trajectory_starts() -> None:
    ep = torch.tensor([0, 0, 0, 1, 1])
    q = torch.arange(5.0)[:, None].repeat(1, 12)
    act = torch.zeros(5, 12)
    err, vel = history_features(ep, act, q, q * 10, history=3)
    assert err.shape == (5, 3, 12)
    expected = [[0, 0, 0], [10, 0, 0], [20, 10, 0], [30, 30, 30], [40, 30, 30]]
    np.testing.assert_array_equal(vel[:, :, 0].numpy(), expected)
    nominal = joint_targets(torch.zeros(1, 12))[0]
    np.testing.assert_allclose(err[2, 1].numpy(), (nominal - 1.0).numpy())


def test_joint_targets_match_the_simulator() -> None:
    env = Go1BatchEnv(EnvConfig(num_envs=1))
    a = np.random.default_rng(0).normal(scale=6.0, size=(3, 12))
    np.testing.assert_allclose(joint_targets(torch.as_tensor(a)).numpy(), env.action_to_target(a), atol=1e-12)


def test_estimator_learns_and_zeroes_the_unobservable(ds: OfflineDataset) -> None:
    first, last, tr = _train(ds, "estimator", 150)
    assert last < first / 3, (first, last)
    q, qd = tr.task.model(ds.td["observation"][:8])
    assert q.shape == (8, 18) and qd.shape == (8, 18)
    assert torch.all(q[:, [0, 1, 5]] == 0)


def test_actuator_net_learns_the_pd_torque(ds: OfflineDataset) -> None:
    first, last, tr = _train(ds, "actuator", 200)
    assert last < first / 5, (first, last)
    assert tr.history[-1]["val_torque_rmse"] < 0.5 * float(ds.td["torque"].std())


def test_dreamer_heads_learn(ds: OfflineDataset) -> None:
    torch.manual_seed(0)
    task = make_task("dreamer", ds, hidden=64)
    train0 = task.metrics(task.model, ds.split("train"))
    tr = Trainer(task, ds, TrainConfig(steps=150, batch_size=128, lr=3e-3, eval_every=150))
    tr.run(150, progress=False)
    train1 = task.metrics(task.model, ds.split("train"))
    h0, h1 = tr.history[0], tr.history[-1]
    # the cloned policy generalises to held-out episodes; on this tiny set (3 val episodes) reward and
    # value only fit the training episodes, so those are checked on the training split
    assert h1["val_policy_loss"] < h0["val_policy_loss"] / 5, (h0, h1)
    for head in ("reward", "value"):
        assert train1[f"val_{head}_loss"] < train0[f"val_{head}_loss"] / 3, (head, train0, train1)
    m = tr.task.model
    q, qd = ds.td["state"][:4, :18], ds.td["state"][:4, 18:]
    assert m.policy(ds.td["observation"][:4]).shape == (4, 12)
    prev, phase = obs_context(ds.td["observation"][:4])
    assert m.cfg.context and torch.equal(prev, ds.td["observation"][:4, 27:39])
    assert m.reward(q, qd, ds.td["action"][:4], ds.td["command"][:4], prev, phase).shape == (4,)
    assert m.value(q, qd, ds.td["command"][:4], prev, phase).shape == (4,)


def test_build_module_from_config_dict() -> None:
    cfg = config_to_dict(ActuatorConfig(hidden=(16, 8)))
    assert cfg["hidden"] == [16, 8]
    net = build_module("actuator", cfg)
    assert net.cfg.hidden == (16, 8)
    assert type(build_module("lnn_fd", None)).__name__ == "LNNFD"
