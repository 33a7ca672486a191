"""MPPI over a world model (PIP-Loco / VIP-Loco structure, DIAL-MPC weighting), batched in torch.

Maximises ``Σ_{k<H} γ^k r_k + γ^H V(s_H)`` over action sequences ``a_{0:H}``:

1. ``policy_trajectories`` (P) closed-loop rollouts of the world's policy π (row 0 noiseless, the
   others with ``policy_noise``) are evaluated once and stay candidates in every iteration;
2. the sampling mean starts at π's noiseless rollout (``center="policy"``) or at the previous plan
   shifted by one step (``center="plan"``, PIP-Loco / TD-MPC2); the std is ``init_std``
   (``std_source="fixed"``) or the spread of the P policy rollouts per step and joint
   (``std_source="policy"``, VIP-Loco), clipped to ``[min_std, max_std]``;
3. each of the ``iterations``: ``samples − P`` sequences mean + std·ε (ε white per step, or
   linear between ``knots`` spline knots), the first one the mean itself (and, with
   ``center="policy"``, the shifted previous plan in the first iteration), clipped to the action
   bounds, are rolled out; the ``elites`` best of all candidates get the *scale-free* scores
   ``exp((R − max R) / (τ · std(R_elite)))`` (DIAL-MPC normalises the same way), so τ means the
   same whatever the reward's units; the score-weighted elite mean/std update the sampling
   distribution (``smoothing`` = weight of the new statistics, within one plan only);
4. the applied action is the first of ``output``: ``best``, the best candidate seen (mjpc);
   ``sample``, an elite drawn by score (TD-MPC2); ``mean``, the last score-weighted elite mean.
   No previous mean dilutes it. The chosen sequence is kept for the next call's warm start.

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

Preset = Literal["default", "realtime", "oracle", "oracle_fast", "test", "oracle_value", "learned_value", "long"]
Objective = Literal["fall_aware", "env"]
"""How candidates are ranked: ``fall_aware`` (any fall below any non-falling candidate, later falls
above sooner ones; :func:`objective_scores`) or ``env`` (the discounted return with the env's small
termination penalty, as before)."""
TerminalValue = Literal["auto", "none", "learned", "model-rollout", "oracle-rollout"]
"""The terminal value of a candidate (after its H planned steps): ``none``; ``learned``, V_θ(s_H);
``model-rollout``, π_θ rolled ``value_steps`` more steps in the learned dynamics with the learned
reward, V_θ at the end; ``oracle-rollout``, the policy (the expert if loaded) rolled ``value_steps``
steps in MuJoCo (oracle only: the upper bound); ``auto``: ``learned`` for a learned world, ``none``
for the oracle."""


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI hyper-parameters (defaults: PIP-Loco / VIP-Loco sizes, see REFERENCES.md and docs/planner.md)."""

    horizon: int = 8
    """Planning horizon H (control steps)."""
    samples: int = 500
    """Candidate sequences per iteration, the policy trajectories included."""
    iterations: int = 6
    """Refinement iterations of the sampling distribution."""
    elites: int = 100
    """Best candidates (K) that update the mean and std."""
    policy_trajectories: int = 20
    """Closed-loop rollouts of the policy (P); 0 disables them."""
    policy_noise: float = 0.1
    """Std of the Gaussian noise added to the policy's actions in its rollouts (action units)."""
    gamma: float = 0.99
    """Discount of the rewards; the terminal value is weighted γ^H."""
    temperature: float = 0.5
    """τ in the scale-free elite scores ``exp((R − max R) / (τ · std(R_elite)))``: small τ selects
    the best, large τ averages the elites uniformly; independent of the returns' scale."""
    smoothing: float = 0.9
    """Weight of the new elite statistics between iterations: ``mean ← s·elite_mean + (1 − s)·mean``
    (same for std). Applies within one plan; the output is never blended with an old plan."""
    init_std: float = 1.0
    """Std of the sampling distribution at the start of each plan (``std_source="fixed"``)."""
    std_source: Literal["fixed", "policy"] = "fixed"
    """``fixed``: ``init_std``; ``policy``: the std of the P policy rollouts' actions per step and
    joint (the policy's own spread, as VIP-Loco); falls back to ``init_std`` without P ≥ 2 rollouts."""
    knots: int = 0
    """Spline knots of the sampling noise over the horizon (linear interpolation; 0: white noise per
    step). Fewer knots give smoother, lower-dimensional perturbations (mjpc, DIAL-MPC)."""
    min_std: float = 0.005
    max_std: float = 2.0
    action_low: float = -4.0
    """Lower bound of every action component (env action units: 0.25 rad each)."""
    action_high: float = 4.0
    warm_start: bool = True
    """Keep the chosen sequence, shifted by one step, as the next plan's warm start (else zeros)."""
    center: Literal["plan", "policy"] = "plan"
    """Centre of the first iteration's Gaussian: ``plan``, the warm mean (shifted previous plan, as
    PIP-Loco and TD-MPC2 do); ``policy``, the actions of the noiseless policy rollout (the planner
    refines π locally; the shifted plan joins as one candidate). Needs ``policy_trajectories >= 1``."""
    output: Literal["best", "sample", "mean"] = "best"
    """Which sequence's first action is applied: ``best`` candidate, a score-``sample``d elite, or the
    final elite ``mean``."""
    objective: Objective = "fall_aware"
    """Ranking of candidates: ``fall_aware`` (any fall below any non-falling candidate over the
    planning window H + value steps, later falls above sooner ones) or ``env`` (return with the env's
    −0.2 termination penalty: a struggling candidate can rank below one that falls at once)."""
    terminal_value: TerminalValue = "auto"
    """Terminal value after the H planned steps (``none``, ``learned``, ``model-rollout``,
    ``oracle-rollout``; ``auto``: ``learned`` for learned worlds, ``none`` for the oracle)."""
    value_steps: int = 25
    """N, the policy steps of ``model-rollout`` / ``oracle-rollout`` after the horizon (unused otherwise)."""
    reward: Literal["learned", "tracking"] = "learned"
    """Reward of a learned world: ``learned``, r_θ; ``tracking``, the env's closed-form state terms on the
    predicted states (:class:`planners.components.TrackingReward`, the expert's scales). The oracle
    always uses the closed form."""
    structured: bool = True
    """Add the structured candidates to the first iteration: hold the current targets (the previous
    action repeated), the nominal stance (zero actions), the shifted previous plan, π's rollout."""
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
        if self.temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {self.temperature}")
        if self.knots < 0 or self.knots == 1:
            raise ValueError(f"knots must be 0 (white noise) or >= 2, got {self.knots}")
        if self.knots > self.horizon:
            raise ValueError(f"knots ({self.knots}) must not exceed the horizon ({self.horizon})")
        if self.value_steps < 1 and self.terminal_value in ("model-rollout", "oracle-rollout"):
            raise ValueError(f"terminal value {self.terminal_value!r} needs value_steps >= 1")
        if self.init_std <= 0:
            raise ValueError(f"init_std must be > 0, got {self.init_std}")
        if self.center == "policy" and self.policy_trajectories < 1:
            raise ValueError("center='policy' needs policy_trajectories >= 1")
        if self.action_low >= self.action_high or self.min_std > self.max_std:
            raise ValueError("need action_low < action_high and min_std <= max_std")

    def resolved_terminal(self, oracle: bool) -> str:
        """``terminal_value`` with ``auto`` resolved for a learned world (``learned``) or the oracle (``none``)."""
        if self.terminal_value == "auto":
            return "none" if oracle else "learned"
        return self.terminal_value

    @property
    def window(self) -> int:
        """Steps a candidate is simulated for: H, plus N for the rollout terminal values."""
        rollout = self.terminal_value in ("model-rollout", "oracle-rollout")
        return self.horizon + (self.value_steps if rollout else 0)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> MPPIConfig:
        """A named preset (``default``, ``realtime``, ``oracle``, ``test``), fields replaced by ``overrides``."""
        if name not in PRESETS:
            raise ValueError(f"unknown MPPI preset {name!r}; choose one of {sorted(PRESETS)}")
        return dataclasses.replace(PRESETS[name], **overrides)


PresetName = Literal["default", "realtime", "oracle", "oracle_fast", "test", "oracle_value", "learned_value", "long"]
"""The names of :data:`PRESETS` (for CLI options)."""

PRESETS: dict[str, MPPIConfig] = {
    # PIP-Loco / VIP-Loco sizes (H 8, 500 samples, 6 iterations, 100 elites, 20 policy rollouts,
    # γ 0.99); departures, each measured on `realtime` (docs/planner.md): centred on π's rollout with
    # π's spread instead of the shifted plan with std 1; scale-free τ 0.5 instead of exp(0.1 (R − max R))
    # (effective sample size 2.2 of 12 instead of 12.0); the last elite mean is applied, never blended
    # with the previous plan (the best candidate tracked 2x worse nominally: 0.21 vs 0.12 m/s over lnn_fd).
    "default": MPPIConfig(center="policy", std_source="policy", output="mean"),
    # fits ≥ 30 Hz on 2 shared CPU cores (`loco bench planner`): TD-MPC2's horizon 3, one iteration.
    "realtime": MPPIConfig(
        horizon=3, samples=48, iterations=1, elites=12, policy_trajectories=16, center="policy",
        std_source="policy", output="mean",
    ),
    # MuJoCo as the model: physics is the cost, so fewer samples than `default`.
    "oracle": MPPIConfig(horizon=8, samples=64, iterations=2, elites=16, policy_trajectories=8, center="policy",
                         std_source="policy"),
    # the oracle at evaluation scale (`loco eval-push`): a quarter of `oracle`'s physics per plan.
    "oracle_fast": MPPIConfig(horizon=6, samples=24, iterations=1, elites=8, policy_trajectories=8, center="policy",
                              std_source="policy"),
    "test": MPPIConfig(horizon=4, samples=32, iterations=2, elites=8, policy_trajectories=4, output="mean"),
    # the issue-22 oracle: H 3 + the expert rolled out 25 steps in MuJoCo as the terminal value
    "oracle_value": MPPIConfig(horizon=3, samples=24, iterations=1, elites=8, policy_trajectories=8, center="policy",
                               std_source="policy", terminal_value="oracle-rollout", value_steps=25),
    # learned MPPI that looks ahead: H 3 + π_θ rolled 25 steps in the learned model, V_θ at the end
    # (24 samples: 24 x 28 model steps per plan, a fifth of a CPU core's second on the p22 machine)
    "learned_value": MPPIConfig(horizon=3, samples=24, iterations=1, elites=8, policy_trajectories=8,
                                center="policy", std_source="policy", output="best",
                                terminal_value="model-rollout", value_steps=25),
    # long horizon, no value (for comparison with the value presets)
    "long": MPPIConfig(horizon=25, samples=24, iterations=1, elites=8, policy_trajectories=8, center="policy",
                       std_source="policy", terminal_value="none"),
}


def elite_scores(returns: Tensor, temperature: float) -> Tensor:
    """Scale-free softmax scores of elite returns (K,), best first or not: ``exp((R − max R) /
    (τ · std(R)))`` normalised to sum 1. Equal returns give equal scores. (K,) -> (K,)."""
    spread = returns.std(unbiased=False) if returns.numel() > 1 else returns.new_zeros(())
    z = (returns - returns.max()) / (temperature * spread.clamp_min(1e-12))
    w = torch.exp(z)
    return w / w.sum()


def weighted_moments(score: Tensor, elites: Tensor) -> tuple[Tensor, Tensor]:
    """The score-weighted mean and standard deviation of the elite sequences, per step and joint:
    score (K,) summing to 1, elites (K, H, A) -> mean (H, A), std (H, A)."""
    mean = torch.einsum("k,kha->ha", score, elites)
    std = torch.einsum("k,kha->ha", score, (elites - mean) ** 2).sqrt()
    return mean, std


def knot_matrix(horizon: int, knots: int) -> Tensor:
    """Linear interpolation from ``knots`` values to ``horizon`` steps: Shape (horizon, knots)."""
    t = torch.linspace(0.0, knots - 1.0, horizon)
    lo = t.floor().clamp(max=knots - 2).long()
    frac = t - lo
    m = torch.zeros(horizon, knots)
    m[torch.arange(horizon), lo] = 1.0 - frac
    m[torch.arange(horizon), lo + 1] = frac
    return m


@dataclass
class Rollout:
    """What a world returns for S evaluated action sequences.

    Attributes:
        actions: Shape (S, H, A), the actions actually applied (clipped, policy noise included).
        rewards: Shape (S, H), reward of each step (0 after a predicted fall).
        terminal_value: Shape (S,), V of the last state (0 after a predicted fall).
        base_xyz: optional Shape (S, H + 1, 3), predicted base positions, start included.
        states: optional Shape (S, H, D), predicted states for tracing (world specific).
        fall_step: optional Shape (S,) int64, the step (0-based, over the H planned steps and the
            terminal value's rollout) at which the candidate is predicted to fall, ``window`` when
            it does not; ``None``: the world does not report falls (the ``env`` objective is used).
        window: the steps ``fall_step`` counts over (H, plus N for a rollout terminal value).
    """

    actions: Tensor
    rewards: Tensor
    terminal_value: Tensor
    base_xyz: Tensor | None = None
    states: Tensor | None = None
    fall_step: Tensor | None = None
    window: int = 0

    def rows(self, index: slice) -> Rollout:
        """The rollouts ``index`` (a slice of the samples dimension)."""
        return Rollout(
            actions=self.actions[index],
            rewards=self.rewards[index],
            terminal_value=self.terminal_value[index],
            base_xyz=None if self.base_xyz is None else self.base_xyz[index],
            states=None if self.states is None else self.states[index],
            fall_step=None if self.fall_step is None else self.fall_step[index],
            window=self.window,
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
        mean: Shape (H, A), the chosen sequence (``output``), whose first action is applied.
        std: Shape (H, A), the final sampling std.
        best_return: highest discounted return seen.
        mean_return: discounted return of the chosen sequence (``nan`` unless traced).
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
    best_fall_step: int | None = None
    """The predicted fall step of the best candidate (None: it does not fall within the window)."""


def shift_plan(mean: Tensor) -> Tensor:
    """The warm start of the next step: drop the first action, repeat the last. (H, A) -> (H, A)."""
    return torch.cat([mean[1:], mean[-1:]], 0)


def discounted_returns(rewards: Tensor, terminal_value: Tensor, gamma: float) -> Tensor:
    """``Σ_k γ^k r_k + γ^H V``. rewards (S, H), terminal_value (S,) -> (S,)."""
    horizon = rewards.shape[1]
    discount = gamma ** torch.arange(horizon, dtype=rewards.dtype)
    return (rewards * discount).sum(1) + gamma**horizon * terminal_value


def objective_scores(returns: Tensor, fall_step: Tensor | None, window: int) -> Tensor:
    """The fall-aware ranking of one plan's candidates: returns (S,) and fall steps (S,) -> scores (S,).

    Non-falling candidates (``fall_step >= window``) keep their return; a candidate that falls at step
    t scores ``floor − (window − t) + ½·(R − R_min,fall)/(R_max,fall − R_min,fall)``, with ``floor`` one
    below the lowest return of the set. So any fall ranks below any non-falling candidate, a later
    fall above a sooner one, and falls at the same step by their return. ``fall_step`` None: the returns.
    """
    if fall_step is None:
        return returns
    fell = fall_step < window
    if not bool(fell.any()):
        return returns
    floor = returns.min() - 1.0
    rf = returns[fell]
    tie = 0.5 * (rf - rf.min()) / (rf.max() - rf.min()).clamp_min(1e-12)
    out = returns.clone()
    out[fell] = floor - (window - fall_step[fell]).to(returns.dtype) + tie
    return out


def root_prev_action(root: Any, action_dim: int) -> Tensor | None:
    """The previous action held by a planning root ((12,) numpy or (1, 12) tensor) as (A,) float32."""
    prev = getattr(root, "prev_action", None)
    if prev is None:
        return None
    t = torch.as_tensor(np.asarray(prev) if not isinstance(prev, Tensor) else prev, dtype=torch.float32)
    return t.reshape(-1)[:action_dim] if t.numel() >= action_dim else None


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
        self._knots = knot_matrix(cfg.horizon, cfg.knots) if cfg.knots else torch.zeros(0)
        self._window = cfg.window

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

    def _add(self, r: Rollout, actions: list[Tensor], returns: list[Tensor], falls: list[Tensor],
             xyz: list[Tensor] | None = None) -> None:
        """Keep evaluated candidates: actions, discounted returns and fall steps (``window`` = none)."""
        actions.append(r.actions)
        returns.append(discounted_returns(r.rewards, r.terminal_value, self.cfg.gamma))
        n = r.actions.shape[0]
        if self.cfg.objective == "fall_aware" and r.fall_step is not None:
            falls.append(r.fall_step.long() + (self._window - r.window))  # a shorter window never falls early
        else:
            falls.append(torch.full((n,), self._window, dtype=torch.long))
        if xyz is not None and r.base_xyz is not None:
            xyz.append(r.base_xyz)

    def _structured(self, root: Any, warm: Tensor, centred: bool) -> list[Tensor]:
        """The structured candidates (H, A) each: the shifted previous plan (when the mean is π's
        rollout, which is a candidate already), hold the current targets, the nominal stance."""
        h, a_dim = self.cfg.horizon, self.action_dim
        out = [warm] if centred else []
        prev = root_prev_action(root, a_dim)
        if prev is not None:
            out.append(self._clip(prev.expand(h, a_dim)))
        out.append(torch.zeros(h, a_dim))
        return out

    def _clip(self, actions: Tensor) -> Tensor:
        return actions.clamp(self.cfg.action_low, self.cfg.action_high)

    def _noise(self, n: int) -> Tensor:
        """Standard sampling noise (n, H, A): white per step, or linear between ``knots`` knots."""
        cfg = self.cfg
        if cfg.knots == 0:
            return torch.randn(n, cfg.horizon, self.action_dim, generator=self.generator)
        knots = torch.randn(n, cfg.knots, self.action_dim, generator=self.generator)
        return torch.einsum("hk,nka->nha", self._knots, knots)

    @torch.inference_mode()
    def plan(self, root: Any, trace: bool = False, trace_samples: int = 16) -> PlanResult:
        """Plan from ``root`` and return the first action (and, if ``trace``, paths for display)."""
        cfg, world = self.cfg, self.world
        h, a_dim = cfg.horizon, self.action_dim
        mean = warm = self._clip(self.warm_mean)
        std = torch.full((h, a_dim), cfg.init_std)

        pool_actions: list[Tensor] = []
        pool_returns: list[Tensor] = []
        pool_falls: list[Tensor] = []
        pool_xyz: list[Tensor] = []
        n_pi = cfg.policy_trajectories
        n_random = cfg.samples
        bounds = (cfg.action_low, cfg.action_high)
        centred = False
        if n_pi > 0:
            pi = world.policy_rollout(root, n_pi, h, cfg.policy_noise, self.generator, bounds)
            if pi is not None:
                n_random -= n_pi
                self._add(pi, pool_actions, pool_returns, pool_falls, pool_xyz)
                if cfg.center == "policy":  # sample around π's noiseless rollout (row 0)
                    mean, centred = self._clip(pi.actions[0]), True
                if cfg.std_source == "policy" and n_pi >= 2:
                    std = pi.actions.std(0)  # π's own spread per step and joint
        std = std.clamp(cfg.min_std, cfg.max_std)
        structured = self._structured(root, warm, centred) if cfg.structured else []
        best_key = (-1, -float("inf"))
        best_r = torch.tensor(-float("inf"))
        best_a = mean
        last: Rollout | None = None
        elite_a = mean[None]
        score = torch.ones(1)
        final_mean = mean
        for it in range(cfg.iterations):
            parts_a, parts_r, parts_f = list(pool_actions), list(pool_returns), list(pool_falls)
            if n_random:
                noise = self._noise(n_random)
                noise[0] = 0.0  # the current mean is always a candidate
                actions = self._clip(mean + std * noise)
                if it == 0:  # the structured candidates replace the first random samples; when the
                    # mean is π's noiseless rollout (a candidate already) the shifted plan takes row 0
                    fixed = structured if cfg.structured else ([warm] if centred else [])
                    first = 0 if centred else 1
                    for j, cand in enumerate(fixed[: max(0, n_random - first)]):
                        actions[first + j] = cand
                last = world.rollout(root, actions)
                self._add(last, parts_a, parts_r, parts_f)
            cand_a, cand_r, cand_f = torch.cat(parts_a, 0), torch.cat(parts_r, 0), torch.cat(parts_f, 0)
            cand_r = torch.nan_to_num(cand_r, nan=-1e9, posinf=-1e9, neginf=-1e9)
            cand_s = objective_scores(cand_r, cand_f, self._window)
            k = min(cfg.elites, cand_s.shape[0])
            elite_s, idx = torch.topk(cand_s, k)
            elite_a = cand_a[idx]  # (K, H, A)
            key = (int(cand_f[idx[0]]), float(cand_r[idx[0]]))
            if key > best_key:
                best_key, best_r, best_a = key, cand_r[idx[0]], elite_a[0]
            score = elite_scores(elite_s, cfg.temperature)
            final_mean, new_std = weighted_moments(score, elite_a)
            s = cfg.smoothing
            mean = self._clip(s * final_mean + (1 - s) * mean)
            std = (s * new_std + (1 - s) * std).clamp(cfg.min_std, cfg.max_std)
        if cfg.output == "best":
            chosen = best_a
        elif cfg.output == "sample":
            chosen = elite_a[int(torch.multinomial(score, 1, generator=self.generator))]
        else:
            chosen = self._clip(final_mean)
        chosen = chosen.clone()
        self._prev_mean = chosen
        result = PlanResult(action=chosen[0].double().numpy().copy(), mean=chosen, std=std, best_return=float(best_r),
                            best_fall_step=best_key[0] if best_key[0] < self._window else None)
        if trace:
            final = world.rollout(root, chosen[None])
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
