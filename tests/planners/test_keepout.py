"""Issue 22's keep-out task: the disc's cost (zero outside, in the root's heading frame), the controller
moving it before each plan, and ``loco eval-push --task keepout`` on the real env (MuJoCo, shipped expert)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.cli import main as loco
from planners.components import KeepOut, KeepOutReward, StepBatch, keepout_cost
from planners.push_eval import PushEvalConfig, run


def _step(xy: torch.Tensor) -> StepBatch:
    s = xy.shape[0]
    q = torch.zeros(s, 18)
    q_next = q.clone()
    q_next[:, :2] = xy
    z12, z18 = torch.zeros(s, 12), torch.zeros(s, 18)
    return StepBatch(q, z18, z12, torch.zeros(s, 3), z12, torch.zeros(s), q_next, z18)


def test_cost_is_zero_outside_the_disc_and_grows_inside() -> None:
    center = torch.tensor([1.0, 0.5])
    xy = torch.tensor([[1.0, 0.5], [1.1, 0.5], [1.0, 0.79], [1.0, 0.81], [1.3001, 0.5], [5.0, -3.0]])
    c = keepout_cost(xy, center, 0.3, 2.0)
    assert c[0] == pytest.approx(4.0)  # the centre: twice the weight
    assert c[1] == pytest.approx(2.0 * (1 + 0.2 / 0.3), rel=1e-5)
    assert c[2] > 2.0 and c[3] == 0.0 and c[4] == 0.0 and c[5] == 0.0
    assert torch.all(c[1:3] < c[0])


def test_keepout_reward_subtracts_the_cost_from_the_base_reward() -> None:
    base = lambda step: torch.full((step.q.shape[0],), 0.05)  # noqa: E731
    r = KeepOutReward(base, KeepOut((0.0, 0.0), radius=0.3, weight=1.0), center=torch.tensor([0.5, 0.0]))
    out = r(_step(torch.tensor([[0.5, 0.0], [0.0, 0.0], [0.9, 0.0]])))
    torch.testing.assert_close(out, torch.tensor([0.05 - 2.0, 0.05, 0.05]))


def test_disc_in_the_heading_frame() -> None:
    disc = KeepOut((1.0, 2.0), 0.3)
    # root at (1, 1) facing +y: the disc is 1 m straight ahead, i.e. canonical (1, 0)
    torch.testing.assert_close(disc.in_heading_frame(np.array([1.0, 1.0, math.pi / 2])), torch.tensor([1.0, 0.0]))
    # facing -x: the disc (1 m in +y) is on the right, canonical (0, -1)
    torch.testing.assert_close(disc.in_heading_frame(np.array([1.0, 1.0, math.pi])), torch.tensor([0.0, -1.0]),
                               atol=1e-6, rtol=0)
    assert disc.inside(np.array([1.1, 2.1])) and not disc.inside(np.array([1.0, 2.31]))
    with pytest.raises(ValueError):
        KeepOut((0.0, 0.0), radius=0.0)


def test_keepout_task_counts_steps_inside(tmp_path: Path) -> None:
    """The expert walks straight through a disc on its path and never enters one behind it; the planner
    (MuJoCo oracle) pays the cost and its rows carry the paired comparison."""
    root = tmp_path / "ckpt"
    root.mkdir()
    from planners.options import PlannerOptions

    common = dict(checkpoints=root, task="keepout", trials=2, seeds=1, keepout_s=2.0, keepout_distance=0.4,
                  keepout_radius=0.3)
    rows = run(PushEvalConfig(controllers=("expert",), out=tmp_path / "on", **common))  # type: ignore[arg-type]
    assert rows[0]["task"] == "keepout" and rows[0]["inside_fraction"] > 0.1 and rows[0]["survived"] == 2
    rows = run(PushEvalConfig(controllers=("expert",), out=tmp_path / "off",  # type: ignore[arg-type]
                              **{**common, "keepout_distance": -2.0}))
    assert rows[0]["inside_fraction"] == 0.0
    recs = [json.loads(x) for x in (tmp_path / "on" / "keepout_trials.jsonl").read_text().splitlines()]
    assert all(r["inside_steps"] > 0 and r["steps_after"] == 100 for r in recs)
    # 2 s at 0.5 m/s straight ahead: about 1 m forward, little sideways
    assert all(0.6 < r["end_forward_m"] < 1.4 and abs(r["end_left_m"]) < 0.3 for r in recs)
    rows = run(PushEvalConfig(controllers=("expert", "oracle"), out=tmp_path / "on",  # type: ignore[arg-type]
                              planner=PlannerOptions(horizon=2, samples=4, policy_trajectories=2, elites=2),
                              **{**common, "trials": 1, "keepout_s": 0.2}))
    oracle = next(r for r in rows if r["controller"] == "oracle")
    assert "inside_fraction" in oracle and oracle["vs_expert"]["n"] == 1


def test_bad_keepout_options_exit_2(tmp_path: Path) -> None:
    root = tmp_path / "ckpt"
    root.mkdir()
    assert loco(["eval-push", "--checkpoints", str(root), "--task", "keepout", "--keepout-radius", "0"]) == 2
    assert loco(["eval-push", "--checkpoints", str(root), "--task", "nowhere"]) == 2


def test_controller_moves_the_disc_into_each_plans_frame(tmp_path: Path) -> None:
    from pipeline.sim.config import CommandConfig, EnvConfig
    from pipeline.sim.env import Go1BatchEnv
    from planners.controller import Controller, obs_config_for, true_canonical
    from planners.loading import LocalSource, load_components
    from planners.mppi import MPPIConfig

    (tmp_path / "ckpt").mkdir()
    comps = load_components("oracle", LocalSource(tmp_path / "ckpt"))
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=3, obs=obs_config_for(comps),
                                commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
    env.reset()
    mppi = MPPIConfig.preset("test", horizon=2, samples=4, policy_trajectories=2, elites=2)
    ctrl = Controller("oracle", comps, mppi, env, keepout=KeepOut((1e6, 1e6), 0.3))
    disc = KeepOut((float(env.qpos[0, 0]) + 0.5, float(env.qpos[0, 1]) - 0.2), 0.3, 2.0)
    ctrl.set_keepout(disc)
    assert isinstance(ctrl.world.reward, KeepOutReward) and ctrl.world.reward.disc == disc
    info = ctrl.act()
    _, _, origin = true_canonical(env.qpos[0], env.qvel[0])
    torch.testing.assert_close(ctrl.world.reward.center, disc.in_heading_frame(origin))
    assert info.action.shape == (12,)
    ctrl.close()
    plain = Controller("oracle", comps, mppi, env)
    assert not isinstance(plain.world.reward, KeepOutReward)
    with pytest.raises(ValueError):
        plain.set_keepout(disc)
    plain.close()
