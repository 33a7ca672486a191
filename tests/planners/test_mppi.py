"""MPPI on toy worlds with known optima, bounds, and the warm-start shift (hand-checked)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch
from torch import Tensor

from planners.mppi import MPPI, MPPIConfig, Rollout, discounted_returns, elite_scores, knot_matrix, shift_plan


class QuadraticWorld:
    """Reward −‖a_k − a*_k‖² per step: the optimum is the action sequence ``a*`` itself."""

    def __init__(self, target: Tensor, policy_actions: Tensor | None = None) -> None:
        self.target = target  # (H, A)
        self.action_dim = target.shape[1]
        self.policy_actions = policy_actions

    def rollout(self, root: Any, actions: Tensor) -> Rollout:
        rewards = -((actions - self.target) ** 2).sum(-1)
        return Rollout(actions=actions, rewards=rewards, terminal_value=torch.zeros(actions.shape[0]))

    def policy_rollout(self, root: Any, num: int, horizon: int, noise_std: float, generator: torch.Generator,
                       bounds: tuple[float, float]) -> Rollout | None:
        if self.policy_actions is None:
            return None
        actions = self.policy_actions[None].expand(num, -1, -1).clamp(*bounds)
        return self.rollout(root, actions)


class PointMass:
    """1-D point mass, x'' = a, dt 0.1; reward −(x − 1)² − 0.01 a²; state is the root (x, v)."""

    action_dim = 1
    dt = 0.1

    def rollout(self, root: tuple[float, float], actions: Tensor) -> Rollout:
        s = actions.shape[0]
        x, v = torch.full((s,), root[0]), torch.full((s,), root[1])
        rewards = []
        for k in range(actions.shape[1]):
            a = actions[:, k, 0]
            v = v + a * self.dt
            x = x + v * self.dt
            rewards.append(-((x - 1.0) ** 2) - 0.01 * a**2)
        return Rollout(actions=actions, rewards=torch.stack(rewards, 1), terminal_value=-10 * v**2)

    def policy_rollout(self, *args: Any, **kwargs: Any) -> None:
        return None


CFG = MPPIConfig(horizon=5, samples=256, iterations=8, elites=32, policy_trajectories=0, temperature=5.0,
                 init_std=1.0, smoothing=0.9, action_low=-3.0, action_high=3.0)


def test_finds_the_optimum_of_a_quadratic_reward() -> None:
    target = torch.tensor([[0.5, -1.0], [1.0, 0.0], [-0.5, 0.25], [0.0, 1.5], [2.0, -2.0]])
    result = MPPI(QuadraticWorld(target), CFG).plan(None)
    assert torch.allclose(result.mean, target, atol=0.1)
    np.testing.assert_allclose(result.action, target[0].numpy(), atol=0.1)
    assert result.best_return > -0.05


def test_point_mass_reaches_its_target_in_closed_loop() -> None:
    world = PointMass()
    planner = MPPI(world, dataclasses.replace(CFG, horizon=10))
    x, v = 0.0, 0.0
    for _ in range(60):
        a = float(planner.plan((x, v)).action[0])
        v += a * world.dt
        x += v * world.dt
    assert abs(x - 1.0) < 0.05 and abs(v) < 0.1


def test_actions_stay_within_bounds() -> None:
    target = torch.full((4, 3), 10.0)  # optimum far outside the bounds
    cfg = dataclasses.replace(CFG, horizon=4, action_low=-0.5, action_high=0.75, policy_trajectories=4)
    seen: list[Tensor] = []
    world = QuadraticWorld(target, policy_actions=torch.full((4, 3), 5.0))
    inner = world.rollout

    def spy(root: Any, actions: Tensor) -> Rollout:
        seen.append(actions.clone())
        return inner(root, actions)

    world.rollout = spy  # type: ignore[method-assign]
    result = MPPI(world, cfg).plan(None)
    every = torch.cat([s.reshape(-1) for s in seen])
    assert every.min() >= -0.5 and every.max() <= 0.75
    assert (result.mean <= 0.75).all() and (result.mean >= -0.5).all()
    np.testing.assert_allclose(result.action, 0.75, atol=0.01)  # pressed against the upper bound


def test_shift_plan_by_hand() -> None:
    mean = torch.tensor([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]])
    assert shift_plan(mean).tolist() == [[2.0, 20.0], [3.0, 30.0], [3.0, 30.0]]


def test_warm_start_uses_the_shifted_previous_plan() -> None:
    target = torch.tensor([[1.0], [2.0], [3.0]])
    planner = MPPI(QuadraticWorld(target), dataclasses.replace(CFG, horizon=3))
    assert torch.equal(planner.warm_mean, torch.zeros(3, 1))  # nothing to shift yet
    first = planner.plan(None)
    assert torch.allclose(planner.warm_mean, shift_plan(first.mean))
    # the shifted plan is the first candidate of the next call: with one iteration, one sample and
    # smoothing 1 the next plan is exactly that warm start
    planner.cfg = dataclasses.replace(planner.cfg, samples=1, elites=1, iterations=1, smoothing=1.0)
    warm = planner.warm_mean.clone()
    assert torch.allclose(planner.plan(None).mean, warm)
    planner.reset()
    assert torch.equal(planner.warm_mean, torch.zeros(3, 1))


def test_policy_trajectories_join_the_elites() -> None:
    target = torch.tensor([[1.0, -1.0]] * 4)
    cfg = dataclasses.replace(
        CFG, horizon=4, samples=8, iterations=1, elites=1, policy_trajectories=2, init_std=0.01, smoothing=1.0
    )
    # random samples sit around 0; the policy proposes the optimum, so it must win
    result = MPPI(QuadraticWorld(target, policy_actions=target.clone()), cfg).plan(None)
    assert torch.allclose(result.mean, target, atol=1e-5)


def test_policy_centre_samples_around_the_policy_and_keeps_the_old_plan() -> None:
    policy = torch.tensor([[2.0, -2.0]] * 4)
    world = QuadraticWorld(torch.zeros(4, 2), policy_actions=policy)
    seen: list[Tensor] = []
    inner = world.rollout

    def spy(root: Any, actions: Tensor) -> Rollout:
        seen.append(actions.clone())
        return inner(root, actions)

    world.rollout = spy  # type: ignore[method-assign]
    cfg = dataclasses.replace(CFG, horizon=4, samples=66, iterations=1, elites=4, policy_trajectories=2,
                              init_std=0.05, center="policy")
    planner = MPPI(world, cfg)
    planner._prev_mean = torch.full((4, 2), 0.5)  # a previous plan: its shift is the warm start
    planner.plan(None)
    random = seen[-1]  # the policy rollouts come first, then one batch of Gaussian samples
    assert random.shape == (64, 4, 2)
    assert torch.equal(random[0], torch.full((4, 2), 0.5))  # the shifted previous plan is a candidate
    assert torch.equal(random[1], torch.zeros(4, 2))  # the nominal stance (a root without a previous action)
    torch.testing.assert_close(random[2:].mean(0), policy, atol=0.03, rtol=0)  # the rest sit around π
    assert float((random[2:] - policy).std()) == pytest.approx(0.05, rel=0.2)


def test_policy_centre_needs_policy_trajectories() -> None:
    with pytest.raises(ValueError, match="policy_trajectories"):
        MPPIConfig(center="policy", policy_trajectories=0)


def test_discounted_returns_by_hand() -> None:
    r = torch.tensor([[1.0, 1.0, 1.0]])
    got = discounted_returns(r, torch.tensor([10.0]), 0.5)
    assert float(got) == pytest.approx(1 + 0.5 + 0.25 + 0.125 * 10)


def test_presets_and_validation() -> None:
    d = MPPIConfig.preset("default")
    assert (d.horizon, d.samples, d.iterations, d.elites, d.policy_trajectories, d.gamma) == (8, 500, 6, 100, 20, 0.99)
    assert MPPIConfig.preset("realtime").horizon <= 4
    with pytest.raises(ValueError):
        MPPIConfig.preset("nope")
    with pytest.raises(ValueError):
        MPPIConfig(samples=10, elites=20)


class ScaledWorld(QuadraticWorld):
    """QuadraticWorld with every reward multiplied by ``scale``."""

    def __init__(self, target: Tensor, scale: float) -> None:
        super().__init__(target)
        self.scale = scale

    def rollout(self, root: Any, actions: Tensor) -> Rollout:
        r = super().rollout(root, actions)
        return Rollout(actions=r.actions, rewards=r.rewards * self.scale, terminal_value=r.terminal_value)


def test_temperature_is_scale_free() -> None:
    returns = torch.tensor([-3.0, -1.0, -0.5, -0.2, 0.0])
    w = elite_scores(returns, 0.5)
    torch.testing.assert_close(elite_scores(100.0 * returns, 0.5), w)
    torch.testing.assert_close(elite_scores(returns + 7.0, 0.5), w)
    assert float(w.sum()) == pytest.approx(1.0) and w.argmax() == 4
    # a small τ selects, a large one averages
    assert float(elite_scores(returns, 0.02).max()) > 0.99
    assert float(elite_scores(returns, 1e3).std()) < 1e-3
    assert torch.equal(elite_scores(torch.zeros(4), 0.5), torch.full((4,), 0.25))
    # the whole planner: scaling every return by 100 leaves the plan unchanged
    target = torch.tensor([[0.5, -0.3]] * 4)
    cfg = dataclasses.replace(CFG, horizon=4, samples=64, iterations=3, elites=8, temperature=0.5, output="mean")
    a = MPPI(ScaledWorld(target, 1.0), cfg).plan(None)
    b = MPPI(ScaledWorld(target, 100.0), cfg).plan(None)
    torch.testing.assert_close(a.mean, b.mean)


def test_output_best_sample_and_mean() -> None:
    target = torch.tensor([[1.0, -1.0]] * 3)
    base = dataclasses.replace(CFG, horizon=3, samples=64, iterations=1, elites=16, init_std=0.5)
    world = QuadraticWorld(target)
    best = MPPI(world, dataclasses.replace(base, output="best")).plan(None)
    mean = MPPI(world, dataclasses.replace(base, output="mean")).plan(None)
    sample = MPPI(world, dataclasses.replace(base, output="sample")).plan(None)
    def ret(m: Tensor) -> float:
        r = world.rollout(None, m[None])
        return float(discounted_returns(r.rewards, r.terminal_value, base.gamma)[0])

    # best: the returned sequence's return is the best seen
    assert ret(best.mean) == pytest.approx(best.best_return, abs=1e-5)
    assert ret(sample.mean) <= best.best_return + 1e-6 and ret(mean.mean) != ret(best.mean)
    assert torch.allclose(torch.as_tensor(best.action, dtype=torch.float32), best.mean[0])


def test_policy_spread_sets_the_sampling_std() -> None:
    policy = torch.tensor([[2.0, -2.0]] * 4)

    class NoisyPolicyWorld(QuadraticWorld):
        def policy_rollout(self, root: Any, num: int, horizon: int, noise_std: float, generator: torch.Generator,
                           bounds: tuple[float, float]) -> Rollout | None:
            noise = torch.randn(num, horizon, 2, generator=generator) * noise_std
            noise[0] = 0.0
            return self.rollout(root, (policy[None] + noise).clamp(*bounds))

    seen: list[Tensor] = []
    world = NoisyPolicyWorld(torch.zeros(4, 2))
    inner = world.rollout
    world.rollout = lambda root, actions: (seen.append(actions.clone()), inner(root, actions))[1]  # type: ignore[method-assign]
    cfg = dataclasses.replace(CFG, horizon=4, samples=2064, iterations=1, elites=4, policy_trajectories=64,
                              policy_noise=0.3, center="policy", std_source="policy", init_std=5.0)
    MPPI(world, cfg).plan(None)
    random = seen[-1][1:]  # after the policy rollouts' call: the Gaussian samples (row 0: the old plan)
    assert float((random - policy).std()) == pytest.approx(0.3, rel=0.15)


def test_spline_knots_interpolate() -> None:
    m = knot_matrix(8, 3)
    assert m.shape == (8, 3)
    torch.testing.assert_close(m.sum(1), torch.ones(8))
    assert m[0].tolist() == [1.0, 0.0, 0.0] and m[-1].tolist() == [0.0, 0.0, 1.0]
    cfg = dataclasses.replace(CFG, horizon=8, knots=3, samples=16, elites=4, iterations=1)
    noise = MPPI(QuadraticWorld(torch.zeros(8, 2)), cfg)._noise(16)
    # piecewise linear between knots: second differences vanish inside each segment
    d2 = noise[:, 2:] - 2 * noise[:, 1:-1] + noise[:, :-2]
    assert float(d2[:, :2].abs().max()) < 1e-5
    with pytest.raises(ValueError, match="knots"):
        MPPIConfig(knots=1)


def test_preset_names_are_the_presets() -> None:
    from typing import get_args

    from planners.mppi import PRESETS, PresetName

    assert set(get_args(PresetName)) == set(PRESETS)
