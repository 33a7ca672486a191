"""The planner's command-line knobs, one frozen tyro config shared by ``loco plan``, ``loco eval-push``
and ``loco bench planner`` (and ``loco collect-planner``).

Every field left unset (``None``) keeps the preset's value; :meth:`PlannerOptions.mppi` builds the
:class:`planners.mppi.MPPIConfig` and turns an inconsistent combination (``--knots`` above the
horizon, more policy rollouts than samples, a rollout value without steps) into a one-line
:class:`pipeline.errors.UserError` (exit 2). Counts of zero or below (``--horizon 0``) are refused
by :func:`pipeline.cliutil.parse` already.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from pipeline.errors import UserError
from planners.mppi import MPPIConfig, Objective, TerminalValue


@dataclass(frozen=True)
class PlannerOptions:
    """MPPI settings on top of the preset (unset: the preset's value)."""

    horizon: int | None = None
    """Planning horizon H (control steps)."""
    samples: int | None = None
    """Candidate sequences per iteration, the policy rollouts included."""
    iterations: int | None = None
    """Refinement iterations of the sampling distribution."""
    elites: int | None = None
    """Best candidates K that update the sampling distribution."""
    policy_trajectories: int | None = None
    """Closed-loop rollouts of the policy among the samples (P)."""
    std_source: Literal["policy", "fixed"] | None = None
    """Sampling std: ``policy``, the policy rollouts' spread per step and joint; ``fixed``, ``--init-std``."""
    init_std: float | None = None
    """Sampling std with ``--std-source fixed`` (action units: 0.25 rad)."""
    knots: int | None = None
    """Spline knots of the sampling noise (0: white noise per step; at most the horizon)."""
    terminal_value: TerminalValue | None = None
    """``none``, ``learned`` (V_θ), ``model-rollout`` (π_θ N steps in the learned model + V_θ) or
    ``oracle-rollout`` (the expert N steps in MuJoCo; oracle only); ``auto``: learned / none (oracle)."""
    value_steps: int | None = None
    """N, the policy steps of the rollout terminal values."""
    objective: Objective | None = None
    """``fall_aware`` (any fall ranks below any non-falling candidate) or ``env`` (−0.2 fall penalty)."""
    output: Literal["best", "sample", "mean"] | None = None
    """Applied sequence: the ``best`` candidate, a score-``sample``d elite or the elite ``mean``."""
    temperature: float | None = None
    """τ of the scale-free elite scores."""
    reward: Literal["learned", "tracking"] | None = None
    """Learned worlds' reward: r_θ (``learned``) or the closed-form tracking terms on predicted states."""
    structured: bool | None = None
    """Structured candidates (hold targets, nominal stance, shifted plan) in the first iteration."""

    def overrides(self) -> dict[str, object]:
        """The fields that are set, by MPPIConfig name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    def mppi(self, preset: str, seed: int = 0) -> MPPIConfig:
        """The preset with these options applied; bad combinations raise :class:`UserError`."""
        try:
            return MPPIConfig.preset(preset, seed=seed, **self.overrides())
        except ValueError as err:
            raise UserError(f"planner options: {err}") from None

    def describe(self) -> str:
        """``horizon=3,terminal_value=oracle-rollout`` (empty when nothing is set), for labels and records."""
        return ",".join(f"{k}={v}" for k, v in self.overrides().items())
