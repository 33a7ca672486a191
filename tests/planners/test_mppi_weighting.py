"""MPPI's weighting against hand-computed values: ``elite_scores`` is a softmax of returns scaled by
their population std, and ``discounted_returns`` keeps the rewards' precision. Written to kill the
mutants ``make mutate`` found surviving (docs/mutation.md)."""

from __future__ import annotations

import math

import pytest
import torch

from planners.mppi import (
    MPPI,
    MPPIConfig,
    Rollout,
    discounted_returns,
    elite_scores,
    objective_scores,
    weighted_moments,
)


def _hand_scores(returns: list[float], tau: float) -> list[float]:
    mean = sum(returns) / len(returns)
    std = math.sqrt(sum((r - mean) ** 2 for r in returns) / len(returns))  # population std
    w = [math.exp((r - max(returns)) / (tau * max(std, 1e-12))) for r in returns]
    return [x / sum(w) for x in w]


def test_elite_scores_equal_the_hand_formula() -> None:
    for returns, tau in (([1.0, 2.0, 4.0], 0.5), ([3.0, -1.0], 1.0), ([0.5, 0.25, 0.0, -2.0], 2.0)):
        got = elite_scores(torch.tensor(returns, dtype=torch.float64), tau)
        torch.testing.assert_close(got, torch.tensor(_hand_scores(returns, tau), dtype=torch.float64),
                                   rtol=1e-12, atol=1e-15)
    two = elite_scores(torch.tensor([3.0, -1.0], dtype=torch.float64), 1.0)  # std 2: e^0 vs e^-2
    assert 0.1 < float(two[1]) < 0.2  # a soft weight, not a hard pick
    assert elite_scores(torch.tensor([5.0]), 1.0).tolist() == [1.0]
    assert elite_scores(torch.full((4,), 2.0), 0.3).tolist() == [0.25] * 4  # equal returns, equal scores


def test_discounted_returns_keep_the_rewards_precision() -> None:
    rewards = torch.tensor([[1.0, 0.5, 0.25, 0.125], [0.1, 0.2, 0.3, 0.4]], dtype=torch.float64)
    value = torch.tensor([2.0, -1.0], dtype=torch.float64)
    gamma = 0.97
    want = [sum(gamma**k * r for k, r in enumerate(row)) + gamma**4 * v
            for row, v in zip(rewards.tolist(), value.tolist())]
    got = discounted_returns(rewards, value, gamma)
    assert got.dtype == torch.float64
    torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float64), rtol=1e-14, atol=1e-14)


def test_weighted_moments_equal_the_hand_formula() -> None:
    """The plan's new mean and std: ``Σ w_k x_k`` and ``sqrt(Σ w_k (x_k − mean)²)`` per step and joint,
    against loops by hand and two entries worked out on paper (K=3, H=2, A=2, unequal weights)."""
    w = torch.tensor([0.5, 0.25, 0.25], dtype=torch.float64)
    x = torch.tensor([[[1.0, 0.0], [2.0, -1.0]],
                      [[3.0, 2.0], [0.0, 1.0]],
                      [[-1.0, 4.0], [4.0, 3.0]]], dtype=torch.float64)  # (K, H, A)
    mean, std = weighted_moments(w, x)
    assert mean.shape == std.shape == (2, 2)
    for h in range(2):
        for a in range(2):
            m = sum(float(w[k]) * float(x[k, h, a]) for k in range(3))
            v = sum(float(w[k]) * (float(x[k, h, a]) - m) ** 2 for k in range(3))
            assert float(mean[h, a]) == pytest.approx(m, abs=1e-15)
            assert float(std[h, a]) == pytest.approx(math.sqrt(v), abs=1e-15)
    # on paper: step 0, joint 0: mean 0.5*1 + 0.25*3 - 0.25*1 = 1, var 0.25*4 + 0.25*4 = 2
    assert float(mean[0, 0]) == 1.0 and float(std[0, 0]) == pytest.approx(math.sqrt(2.0), abs=1e-15)
    # joint 1: mean 0.5 + 1 = 1.5, var 0.5*2.25 + 0.25*0.25 + 0.25*6.25 = 2.75
    assert float(mean[0, 1]) == 1.5 and float(std[0, 1]) == pytest.approx(math.sqrt(2.75), abs=1e-15)
    one = weighted_moments(torch.tensor([1.0]), x[:1].float())  # one elite: itself, no spread
    assert torch.equal(one[0], x[0].float()) and torch.equal(one[1], torch.zeros(2, 2))


def test_objective_scores_equal_the_documented_formula() -> None:
    """A fall at step t scores ``floor - (window - t) + ½·(R - R_min,fall)/(R_max,fall - R_min,fall)``
    with ``floor = min R - 1``; non-falling candidates keep R. Values worked out on paper, one set
    whose fallen returns span more than 1 and one whose span is 0.1 (the tie term still reaches ½),
    so same-step falls rank by their return and the scores the softmax sees are exact."""
    f64 = torch.float64
    # fallen: R 3 (t=2), 4 (t=2), 1 (t=5); floor 1 - 1 = 0; ties ½·(R-1)/3 = 1/3, ½, 0
    got = objective_scores(torch.tensor([5.0, 3.0, 4.0, 1.0, 2.0], dtype=f64), torch.tensor([10, 2, 2, 5, 10]), 10)
    want = [5.0, 0 - 8 + 1 / 3, 0 - 8 + 0.5, 0 - 5 + 0.0, 2.0]
    torch.testing.assert_close(got, torch.tensor(want, dtype=f64), rtol=0, atol=1e-12)
    assert float(got[2]) > float(got[1])  # the same step: the better return ranks higher
    # fallen: R 0.3, 0.2 (both t=4); floor 0.2 - 1 = -0.8; ties ½ and 0
    got = objective_scores(torch.tensor([0.5, 0.3, 0.2], dtype=f64), torch.tensor([10, 4, 4]), 10)
    torch.testing.assert_close(got, torch.tensor([0.5, -0.8 - 6 + 0.5, -0.8 - 6], dtype=f64), rtol=0, atol=1e-12)
    no_fall = torch.tensor([1.0, 2.0], dtype=f64)
    assert objective_scores(no_fall, torch.tensor([3, 3]), 3) is no_fall  # fall_step == window: none fell
    assert objective_scores(no_fall, None, 3) is no_fall


class _QuadraticWorld:
    """Reward ``-|a - target|²`` per step; records every batch of actions it was asked to roll out."""

    action_dim = 2

    def __init__(self) -> None:
        self.target = torch.tensor([0.7, -0.4])
        self.seen: list[torch.Tensor] = []

    def rollout(self, root, actions: torch.Tensor) -> Rollout:
        self.seen.append(actions.clone())
        rewards = -((actions - self.target) ** 2).sum(-1)  # (S, H)
        return Rollout(actions=actions, rewards=rewards, terminal_value=torch.zeros(actions.shape[0]))

    def policy_rollout(self, *args, **kwargs) -> None:
        return None


def test_plan_mean_and_std_are_the_score_weighted_elite_moments() -> None:
    """One iteration, ``output="mean"``: the plan is the ``elite_scores``-weighted mean of the top-k
    candidates by discounted return, and the new std blends their weighted spread (about that mean)
    with the initial std by ``smoothing``; recomputed here from the candidates the world saw."""
    cfg = MPPIConfig(horizon=3, samples=16, iterations=1, elites=5, policy_trajectories=0, temperature=0.7,
                     smoothing=0.8, init_std=0.5, min_std=1e-6, max_std=10.0, output="mean", seed=3)
    world = _QuadraticWorld()
    result = MPPI(world, cfg).plan(None)
    (cand,) = world.seen
    returns = discounted_returns(-((cand - world.target) ** 2).sum(-1), torch.zeros(16), cfg.gamma)
    top_r, idx = torch.topk(returns, cfg.elites)
    w = elite_scores(top_r, cfg.temperature)
    elite = cand[idx]
    mean = torch.einsum("k,kha->ha", w, elite)
    spread = torch.einsum("k,kha->ha", w, (elite - mean) ** 2).sqrt()
    torch.testing.assert_close(result.mean, mean, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(result.std, cfg.smoothing * spread + (1 - cfg.smoothing) * cfg.init_std,
                               rtol=1e-5, atol=1e-6)
    assert not torch.allclose(mean, elite.mean(0), atol=1e-3)  # the weights matter here
    assert float(result.best_return) == float(top_r[0])
