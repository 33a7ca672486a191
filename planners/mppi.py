"""PIP-Loco-style MPPI over a world model, batched in torch.

Maximises ``Σ_{k<H} γ^k r_k + γ^H V(s_H)`` over action sequences ``a_{0:H}``:

1. the mean starts from the previous plan shifted by one step (the last action repeated), or
   zeros; the std from ``init_std``;
2. ``policy_trajectories`` (P) rollouts of the world's policy (its actions along the *predicted*
   trajectory, plus ``policy_noise`` Gaussian noise) are evaluated once and join every
   iteration's candidates;
3. each of the ``iterations``: ``samples − P`` Gaussian sequences around the mean (the first one
   is the mean itself), clipped to the action bounds, are rolled out; the ``elites`` best of all
   candidates get scores ``exp(τ (R − max R))``; the score-weighted elite mean/std are blended
   into the running ones (``smoothing`` = weight of the new statistics) and the std is clipped
   to ``[min_std, max_std]``;
4. the first action of the final mean is applied; the mean is kept for the next call's warm start.

Tensors are named ``(samples, horizon, action)``. The world is anything with the :class:`World`
methods (:class:`planners.world.LearnedWorld` over the dreamer, :class:`planners.oracle.MujocoWorld`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
import torch
from torch import Tensor

Preset = Literal["default", "realtime", "oracle", "test"]


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI hyper-parameters (defaults: PIP-Loco / VIP-Loco, see REFERENCES.md)."""

    horizon: int = 8
    """Planning horizon H (control steps)."""
    samples: int = 500
    """Candidate sequences per iteration, the policy trajectories included."""
    iterations: int = 6
    """Refinement iterations of the sampling distribution."""
    elites: int = 100
    """Best candidates (K) that update the mean and std."""
    policy_trajectories: int = 20
    """Warm-start rollouts of the policy (P); 0 disables them."""
    policy_noise: float = 0.1
    """Std of the Gaussian noise added to the policy's actions in its rollouts."""
    gamma: float = 0.99
    """Discount of the rewards; the terminal value is weighted γ^H."""
    temperature: float = 0.1
    """τ in the elite scores ``exp(τ (R − max R))``."""
    smoothing: float = 0.9
    """Weight of the new elite statistics: ``mean ← s·elite_mean + (1 − s)·mean`` (same for std)."""
    init_std: float = 1.0
    """Std of the sampling distribution at the start of each plan."""
    min_std: float = 0.005
    max_std: float = 2.0
    action_low: float = -4.0
    """Lower bound of every action component (env action units: 0.25 rad each)."""
    action_high: float = 4.0
    warm_start: bool = True
    """Start from the previous plan shifted by one step (else from zeros)."""
    center: Literal["plan", "policy"] = "plan"
    """Centre of the first iteration's Gaussian: ``plan``, the warm mean (shifted previous plan, as
    PIP-Loco and TD-MPC2 do); ``policy``, the actions of the noiseless policy rollout (policy-guided
    sampling: the planner refines π_θ locally and the shifted plan joins as one fixed candidate).
    Needs ``policy_trajectories >= 1``."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.samples < 1 or self.iterations < 1:
            raise ValueError("horizon, samples and iterations must be >= 1")
        if not 0 <= self.policy_trajectories <= self.samples:
            raise ValueError(f"policy_trajectories must be in [0, samples], got {self.policy_trajectories}")
        if not 1 <= self.elites <= self.samples:
            raise ValueError(f"elites must be in [1, samples], got {self.elites}")
        if not 0.0 < self.smoothing <= 1.0:
            raise ValueError("smoothing must be in (0, 1]")
        if self.center == "policy" and self.policy_trajectories < 1:
            raise ValueError("center='policy' needs policy_trajectories >= 1")
        if self.action_low >= self.action_high or self.min_std > self.max_std:
            raise ValueError("need action_low < action_high and min_std <= max_std")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> MPPIConfig:
        """A named preset (``default``, ``realtime``, ``oracle``, ``test``), fields replaced by ``overrides``."""
        if name not in PRESETS:
            raise ValueError(f"unknown MPPI preset {name!r}; choose one of {sorted(PRESETS)}")
        return dataclasses.replace(PRESETS[name], **overrides)


PRESETS: dict[str, MPPIConfig] = {
    # the published settings, sampling around the policy's rollout (around the shifted plan the
    # robot falls within a second over every learned model here; README "Planner")
    "default": MPPIConfig(center="policy"),
    # ≥ 50 Hz median over lnn_fd on 2 shared CPU cores (measured by `loco bench planner`):
    # short horizon, few samples, one iteration, sampling around the policy's rollout (around the
    # shifted plan, every learned model and even MuJoCo itself fall within 1-3 s at this horizon;
    # README "Planner").
    "realtime": MPPIConfig(
        horizon=3, samples=48, iterations=1, elites=12, policy_trajectories=16, init_std=0.1, temperature=0.5,
        center="policy",
    ),
    # MuJoCo as the model: physics is the cost, so fewer samples than `default`.
    "oracle": MPPIConfig(horizon=8, samples=64, iterations=2, elites=16, policy_trajectories=8),
    "test": MPPIConfig(horizon=4, samples=32, iterations=2, elites=8, policy_trajectories=4),
}


@dataclass
class Rollout:
    """What a world returns for S evaluated action sequences.

    Attributes:
        actions: Shape (S, H, A), the actions actually applied (clipped, policy noise included).
        rewards: Shape (S, H), reward of each step (0 after a predicted fall).
        terminal_value: Shape (S,), V of the last state (0 after a predicted fall).
        base_xyz: optional Shape (S, H + 1, 3), predicted base positions, start included.
        states: optional Shape (S, H, D), predicted states for tracing (world specific).
    """

    actions: Tensor
    rewards: Tensor
    terminal_value: Tensor
    base_xyz: Tensor | None = None
    states: Tensor | None = None

    def rows(self, index: slice) -> Rollout:
        """The rollouts ``index`` (a slice of the samples dimension)."""
        return Rollout(
            actions=self.actions[index],
            rewards=self.rewards[index],
            terminal_value=self.terminal_value[index],
            base_xyz=None if self.base_xyz is None else self.base_xyz[index],
            states=None if self.states is None else self.states[index],
        )


class World(Protocol):
    """A model the planner can roll out from an opaque root state."""

    action_dim: int

    def rollout(self, root: Any, actions: Tensor) -> Rollout:
        """Roll S sequences ``actions`` (S, H, A) out from ``root``."""
        ...

    def policy_rollout(
        self,
        root: Any,
        num: int,
        horizon: int,
        noise_std: float,
        generator: torch.Generator,
        bounds: tuple[float, float],
    ) -> Rollout | None:
        """``num`` rollouts of the world's policy (actions along the predicted trajectory + noise,
        clipped to ``bounds``), or ``None`` when the world has no policy."""
        ...


@dataclass
class PlanResult:
    """One planning step.

    Attributes:
        action: Shape (A,), the action to apply now (numpy float64).
        mean: Shape (H, A), the final plan.
        std: Shape (H, A), the final sampling std.
        best_return: highest discounted return seen.
        mean_return: discounted return of the final plan (``nan`` unless traced).
        plan_xyz: optional Shape (H + 1, 3), predicted base path of the final plan (traced only).
        sample_xyz: optional Shape (k, H + 1, 3), base paths of some candidates (traced only).
        predicted: optional Shape (H, D), predicted states along the final plan (traced only).
    """

    action: np.ndarray
    mean: Tensor
    std: Tensor
    best_return: float
    mean_return: float = float("nan")
    plan_xyz: np.ndarray | None = None
    sample_xyz: np.ndarray | None = None
    predicted: np.ndarray | None = None


def shift_plan(mean: Tensor) -> Tensor:
    """The warm start of the next step: drop the first action, repeat the last. (H, A) -> (H, A)."""
    return torch.cat([mean[1:], mean[-1:]], 0)


def discounted_returns(rewards: Tensor, terminal_value: Tensor, gamma: float) -> Tensor:
    """``Σ_k γ^k r_k + γ^H V``. rewards (S, H), terminal_value (S,) -> (S,)."""
    horizon = rewards.shape[1]
    discount = gamma ** torch.arange(horizon, dtype=rewards.dtype)
    return (rewards * discount).sum(1) + gamma**horizon * terminal_value


class MPPI:
    """Sampling-based planner; keep one per controlled robot (it carries the warm start).

    Args:
        world: the model to plan with.
        cfg: hyper-parameters.
    """

    def __init__(self, world: World, cfg: MPPIConfig = MPPIConfig()) -> None:
        self.world = world
        self.cfg = cfg
        self.action_dim = int(world.action_dim)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self._prev_mean: Tensor | None = None

    def reset(self) -> None:
        """Forget the previous plan (new episode)."""
        self._prev_mean = None

    @property
    def warm_mean(self) -> Tensor:
        """The initial mean of the next :meth:`plan`, Shape (H, A)."""
        cfg = self.cfg
        if cfg.warm_start and self._prev_mean is not None:
            return shift_plan(self._prev_mean)
        return torch.zeros(cfg.horizon, self.action_dim)

    def _add(self, r: Rollout, actions: list[Tensor], returns: list[Tensor], xyz: list[Tensor]) -> None:
        """Keep evaluated (fixed) candidates, e.g. the policy rollouts, for every iteration."""
        actions.append(r.actions)
        returns.append(discounted_returns(r.rewards, r.terminal_value, self.cfg.gamma))
        if r.base_xyz is not None:
            xyz.append(r.base_xyz)

    def _clip(self, actions: Tensor) -> Tensor:
        return actions.clamp(self.cfg.action_low, self.cfg.action_high)

    @torch.inference_mode()
    def plan(self, root: Any, trace: bool = False, trace_samples: int = 16) -> PlanResult:
        """Plan from ``root`` and return the first action (and, if ``trace``, paths for display)."""
        cfg, world = self.cfg, self.world
        h, a_dim = cfg.horizon, self.action_dim
        mean = warm = self._clip(self.warm_mean)
        std = torch.full((h, a_dim), cfg.init_std).clamp(cfg.min_std, cfg.max_std)

        pool_actions: list[Tensor] = []
        pool_returns: list[Tensor] = []
        pool_xyz: list[Tensor] = []
        n_pi = cfg.policy_trajectories
        n_random = cfg.samples - n_pi
        bounds = (cfg.action_low, cfg.action_high)
        combined = n_pi > 0 and hasattr(world, "rollout_with_policy") and cfg.center == "plan"
        if n_pi > 0 and not combined:
            pi = world.policy_rollout(root, n_pi, h, cfg.policy_noise, self.generator, bounds)
            if pi is None:
                n_random = cfg.samples
            else:
                self._add(pi, pool_actions, pool_returns, pool_xyz)
                if cfg.center == "policy":  # sample around π's noiseless rollout (row 0)
                    mean = self._clip(pi.actions[0])
        best = torch.tensor(-float("inf"))
        last: Rollout | None = None
        for it in range(cfg.iterations):
            noise = torch.randn(n_random, h, a_dim, generator=self.generator)
            if n_random:
                noise[0] = 0.0  # the current mean is always a candidate
            actions = self._clip(mean + std * noise)
            if it == 0 and n_random and cfg.center == "policy":
                actions[0] = warm  # the shifted previous plan stays a candidate
            parts_a, parts_r = list(pool_actions), list(pool_returns)
            if it == 0 and combined:
                both = world.rollout_with_policy(  # type: ignore[attr-defined]
                    root, actions, n_pi, cfg.policy_noise, self.generator, bounds
                )
                if both is None:  # no policy after all: the random samples alone
                    last = world.rollout(root, actions)
                else:
                    self._add(both.rows(slice(0, n_pi)), pool_actions, pool_returns, pool_xyz)
                    last = both.rows(slice(n_pi, None))
                    parts_a, parts_r = list(pool_actions), list(pool_returns)
            elif n_random:
                last = world.rollout(root, actions)
            if last is not None and n_random:
                parts_a.append(last.actions)
                parts_r.append(discounted_returns(last.rewards, last.terminal_value, cfg.gamma))
            cand_a, cand_r = torch.cat(parts_a, 0), torch.cat(parts_r, 0)
            cand_r = torch.nan_to_num(cand_r, nan=-1e9, posinf=-1e9, neginf=-1e9)
            k = min(cfg.elites, cand_r.shape[0])
            elite_r, idx = torch.topk(cand_r, k)
            elite_a = cand_a[idx]  # (K, H, A)
            best = torch.maximum(best, elite_r[0])
            score = torch.exp(cfg.temperature * (elite_r - elite_r[0]))
            score = score / score.sum()
            new_mean = torch.einsum("k,kha->ha", score, elite_a)
            new_std = torch.einsum("k,kha->ha", score, (elite_a - new_mean) ** 2).sqrt()
            s = cfg.smoothing
            mean = self._clip(s * new_mean + (1 - s) * mean)
            std = (s * new_std + (1 - s) * std).clamp(cfg.min_std, cfg.max_std)
        self._prev_mean = mean.clone()
        result = PlanResult(action=mean[0].double().numpy().copy(), mean=mean, std=std, best_return=float(best))
        if trace:
            final = world.rollout(root, mean[None])
            result.mean_return = float(discounted_returns(final.rewards, final.terminal_value, cfg.gamma)[0])
            if final.base_xyz is not None:
                result.plan_xyz = final.base_xyz[0].double().numpy()
            if final.states is not None:
                result.predicted = final.states[0].double().numpy()
            xyz = [x for x in ([last.base_xyz] if last is not None and last.base_xyz is not None else []) + pool_xyz]
            if xyz:
                paths = torch.cat(xyz, 0)
                pick = torch.linspace(0, paths.shape[0] - 1, min(trace_samples, paths.shape[0])).long()
                result.sample_xyz = paths[pick].double().numpy()
        return result
