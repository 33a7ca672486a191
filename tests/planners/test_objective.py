"""The fall-aware objective, the structured candidates, the paired statistics and the planner's knobs."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import torch
from scipy.stats import binomtest
from torch import Tensor

from pipeline.cli import main as loco
from planners.mppi import MPPI, MPPIConfig, Rollout, objective_scores
from planners.options import PlannerOptions
from planners.stats import clopper_pearson, compare, mcnemar_exact


def test_any_fall_ranks_below_any_non_falling_candidate() -> None:
    gen = torch.Generator().manual_seed(0)
    for _ in range(200):
        s, window = 40, 12
        returns = torch.randn(s, generator=gen) * torch.rand(1, generator=gen) * 50
        fall = torch.randint(0, window + 1, (s,), generator=gen)
        fall[0] = window  # at least one survivor
        score = objective_scores(returns, fall, window)
        ok, down = fall == window, fall < window
        torch.testing.assert_close(score[ok], returns[ok])  # survivors keep their return
        if down.any():
            assert float(score[down].max()) < float(score[ok].min())
            # a later fall ranks above a sooner one, whatever the returns
            later = fall[:, None] > fall[None, :]
            both = down[:, None] & down[None, :] & later
            assert bool((score[:, None] > score[None, :])[both].all())


class FallWorld:
    """Two kinds of candidates: a[0, 0] > 0 'falls' at step 1 after a large reward; else small rewards."""

    action_dim = 1

    def rollout(self, root: Any, actions: Tensor) -> Rollout:
        s, h, _ = actions.shape
        falls = actions[:, 0, 0] > 0
        rewards = torch.where(falls[:, None], torch.full((s, h), 5.0), torch.full((s, h), -1.0))
        rewards = rewards - 0.01 * actions[..., 0] ** 2
        fall_step = torch.where(falls, torch.ones(s, dtype=torch.long), torch.full((s,), h))
        return Rollout(actions, rewards, torch.zeros(s), fall_step=fall_step, window=h)

    def policy_rollout(self, *args: Any, **kwargs: Any) -> None:
        return None


def test_the_fall_aware_planner_prefers_struggling_to_falling() -> None:
    cfg = MPPIConfig(horizon=3, samples=64, iterations=2, elites=8, policy_trajectories=0, output="best")
    fall_aware = MPPI(FallWorld(), cfg).plan(None)
    assert fall_aware.action[0] <= 0 and fall_aware.best_fall_step is None
    env = MPPI(FallWorld(), dataclasses.replace(cfg, objective="env")).plan(None)
    assert env.action[0] > 0  # the old objective takes the falling candidate's larger reward


class SpyWorld:
    action_dim = 2

    def __init__(self) -> None:
        self.seen: list[Tensor] = []

    def rollout(self, root: Any, actions: Tensor) -> Rollout:
        self.seen.append(actions.clone())
        return Rollout(actions, -(actions**2).sum(-1), torch.zeros(actions.shape[0]))

    def policy_rollout(self, root: Any, num: int, horizon: int, noise_std: float, generator: torch.Generator,
                       bounds: tuple[float, float]) -> Rollout:
        return self.rollout(root, torch.full((num, horizon, 2), 1.5))


@dataclasses.dataclass
class PrevRoot:
    prev_action: np.ndarray


def test_structured_candidates_are_in_the_first_sample_set() -> None:
    world = SpyWorld()
    cfg = MPPIConfig(horizon=4, samples=20, iterations=1, elites=4, policy_trajectories=2, center="policy")
    planner = MPPI(world, cfg)
    planner._prev_mean = torch.full((4, 2), 0.5)
    planner.plan(PrevRoot(np.array([0.3, -0.2])))
    first = world.seen[-1]
    assert torch.equal(first[0], torch.full((4, 2), 0.5))  # the shifted previous plan
    assert torch.equal(first[1], torch.tensor([[0.3, -0.2]] * 4))  # hold the current targets
    assert torch.equal(first[2], torch.zeros(4, 2))  # the nominal stance
    off = MPPI(SpyWorld(), dataclasses.replace(cfg, structured=False))
    off.plan(PrevRoot(np.array([0.3, -0.2])))
    assert not torch.equal(off.world.seen[-1][1], torch.tensor([[0.3, -0.2]] * 4))


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (9, 20), (20, 30), (1, 1)])
def test_clopper_pearson_matches_scipy(k: int, n: int) -> None:
    ci = binomtest(k, n).proportion_ci(0.95, method="exact")
    assert clopper_pearson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_clopper_pearson_known_value() -> None:
    assert clopper_pearson(0, 10)[1] == pytest.approx(0.30849, abs=1e-5)  # 1 − 0.025^(1/10)


@pytest.mark.parametrize("b,c", [(7, 0), (11, 0), (3, 5), (10, 2), (0, 0), (4, 4)])
def test_mcnemar_exact_is_the_binomial_test_of_the_discordant_pairs(b: int, c: int) -> None:
    expected = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5).pvalue
    assert mcnemar_exact(b, c) == pytest.approx(expected, abs=1e-12)


def test_mcnemar_issue_values() -> None:
    assert mcnemar_exact(7, 0) == pytest.approx(0.015625)  # "7 rescued 0 lost, McNemar p 0.016"
    assert mcnemar_exact(11, 0) == pytest.approx(2 / 2048)  # "20/20, p 0.001"
    out = compare([True, False, False, True, False], [True, True, True, False, False])
    assert (out["both"], out["rescued"], out["lost"], out["neither"]) == (1, 2, 1, 1)


KNOBS = [("--horizon", "7", "horizon", 7), ("--samples", "40", "samples", 40), ("--iterations", "3", "iterations", 3),
         ("--std-source", "fixed", "std_source", "fixed"), ("--init-std", "0.4", "init_std", 0.4),
         ("--knots", "3", "knots", 3), ("--terminal-value", "model-rollout", "terminal_value", "model-rollout"),
         ("--value-steps", "11", "value_steps", 11), ("--elites", "5", "elites", 5),
         ("--output", "best", "output", "best"), ("--reward", "tracking", "reward", "tracking"),
         ("--objective", "env", "objective", "env"), ("--policy-trajectories", "3", "policy_trajectories", 3)]


@pytest.mark.parametrize("flag,value,name,expected", KNOBS)
def test_each_flag_reaches_the_mppi_config(flag: str, value: str, name: str, expected: Any) -> None:
    from pipeline.cliutil import parse
    from planners.bench import PlannerBenchConfig
    from planners.push_eval import PushEvalConfig, mppi_config
    from planners.service import PlanConfig

    push = parse(PushEvalConfig, [flag, value], "loco eval-push")
    assert getattr(mppi_config(push, "bnn", 0), name) == expected
    assert getattr(mppi_config(push, "oracle", 0), name) == expected
    plan = parse(PlanConfig, [flag, value], "loco plan")
    assert getattr(plan.planner.mppi("realtime"), name) == expected
    bench = parse(PlannerBenchConfig, [flag, value], "loco bench planner")
    assert getattr(bench.planner.mppi("realtime"), name) == expected
    assert PlannerOptions().mppi("realtime") == MPPIConfig.preset("realtime")  # unset: the preset


@pytest.mark.parametrize("argv", [
    ["eval-push", "--horizon", "0"],
    ["eval-push", "--horizon", "3", "--knots", "4"],
    ["eval-push", "--task", "dance"],
    ["plan", "--horizon", "0"],
    ["plan", "--knots", "9", "--preset", "realtime"],
    ["bench", "planner", "--horizon", "2", "--knots", "5"],
    ["eval-push", "--terminal-value", "model-rollout", "--value-steps", "0"],
])
def test_bad_planner_values_are_one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str],
                                                tmp_path: Any) -> None:
    capsys.readouterr()
    assert loco([*argv, "--checkpoints", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
