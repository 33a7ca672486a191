"""MPPI's weighting against hand-computed values: ``elite_scores`` is a softmax of returns scaled by
their population std, and ``discounted_returns`` keeps the rewards' precision. Written to kill the
mutants ``make mutate`` found surviving (docs/mutation.md)."""

from __future__ import annotations

import math

import torch

from planners.mppi import discounted_returns, elite_scores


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
