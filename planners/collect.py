"""The planner as a collector's policy: one closed-loop :class:`~planners.controller.Controller` per robot.

:func:`load_planner_policy` loads what the planner variant needs from a checkpoint root (sha256
verified, :func:`planners.loading.load_components`) and returns a :class:`PlannerPolicy`, a
batched base policy with the collector policy protocol (``collectors.policies.CollectorPolicy``
wraps it): ``bind(env)`` once the collector built its env (with :attr:`PlannerPolicy.obs_config`),
``policy(obs)`` plans every robot's next action (MPPI from the estimator's state, exactly as
``loco plan`` does), ``executed(action)`` tells each robot's controller which action was applied
(its actuator history), ``reset(ids)`` starts new episodes. Its :attr:`PlannerPolicy.policy_id`
names the planner variant, the checkpoints and the preset, e.g.
``planner:bnn/0+dreamer/0+realtime``.

The collector loop itself lives in ``collectors`` and this room may not import it (DESIGN.md), so
``loco collect-planner`` (``apps/collect_planner.py``) joins the two.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from learners.registry import EXPERT, PLAN_VARIANTS, PlanVariant
from pipeline.errors import UserError
from pipeline.sim import go1_constants as go1
from pipeline.sim.config import ObsConfig
from planners.controller import Controller, obs_config_for
from planners.loading import DYNAMICS, Components, LocalSource, load_components
from planners.mppi import PRESETS, MPPIConfig, PresetName, TerminalValue

PLANNER_VARIANTS: tuple[str, ...] = tuple(v for v in PLAN_VARIANTS if v != EXPERT)
"""What ``--variant`` may name: ``loco plan``'s controllers but the expert (``loco collect --policy expert``
records that one): MPPI over a learned dynamics model or MuJoCo, or π_θ alone."""


@dataclass(frozen=True)
class PlannerPolicyConfig:
    """The planner that drives the robots (``loco collect-planner`` / ``loco launch --policy planner``)."""

    checkpoints: Path = Path("checkpoints")
    """Checkpoint root (``<root>/<variant>/<version>/``): the dynamics variant, actuator, dreamer, estimator
    (and the expert, else the shipped one)."""
    variant: PlanVariant = "bnn"
    """Planner model: a dynamics variant (MPPI over it with the dreamer heads), ``oracle`` (MPPI over
    MuJoCo) or ``policy`` (π_θ alone, the planner's warm start)."""
    version: str = "latest"
    """Dynamics checkpoint version (an int or ``latest``)."""
    preset: PresetName = "realtime"
    """MPPI preset (``realtime``: ≥ 30 Hz on 2 CPU cores)."""
    temperature: float | None = None
    """Override the preset's scale-free τ."""
    output: Literal["best", "sample", "mean"] | None = None
    """Override the preset's output choice."""
    terminal_value: TerminalValue | None = None
    """Override the preset's terminal value (``none``, ``learned``, ``model-rollout``, ``oracle-rollout``)."""
    value_steps: int | None = None
    """Override the preset's N, the policy steps of a rollout terminal value."""
    privileged: bool = False
    """Plan from the true state instead of the estimator's."""
    threads: int = 1
    """torch threads of the planner."""


def check_planner_config(cfg: PlannerPolicyConfig) -> None:
    """Raise :class:`UserError` for a planner the collector cannot run (before anything is loaded)."""
    if cfg.variant not in PLANNER_VARIANTS:
        raise UserError(f"unknown planner variant {cfg.variant!r}; choose one of {', '.join(PLANNER_VARIANTS)}")
    if cfg.preset not in PRESETS:
        raise UserError(f"unknown MPPI preset {cfg.preset!r}; choose one of {', '.join(sorted(PRESETS))}")
    if cfg.version != "latest" and not cfg.version.isdigit():
        raise UserError(f"--version must be an int or 'latest', got {cfg.version!r}")
    if (cfg.value_steps is not None and cfg.value_steps < 1) or cfg.threads < 0:
        raise UserError("--value-steps must be >= 1 and --threads >= 0")
    if cfg.temperature is not None and cfg.temperature <= 0:
        raise UserError("--temperature must be > 0")
    if not Path(cfg.checkpoints).is_dir() and cfg.variant != "oracle":
        raise UserError(f"no checkpoint directory at {cfg.checkpoints}; train one with `loco learn RUN --all`")


def _short(origin: str) -> str:
    """``"bnn/0 sha256:cc0b..."`` -> ``"bnn/0"``."""
    return origin.split()[0]


def planner_policy_id(cfg: PlannerPolicyConfig, comps: Components) -> str:
    """``planner:<variant>/<version>+dreamer/<version>+<preset>`` (``planner:policy+dreamer/<v>`` for π_θ)."""
    parts = [_short(comps.origin["dynamics"]) if cfg.variant in DYNAMICS else cfg.variant]
    if comps.dreamer is not None:
        parts.append(_short(comps.origin["dreamer"]))
    if cfg.variant != "policy":
        parts.append(cfg.preset)
    return "planner:" + "+".join(parts)


class PlannerPolicy:
    """The collector's base policy: robot ``i`` of the bound env is planned for by controller ``i``.

    Args:
        cfg: planner options.
        comps: the loaded models (:func:`load_components`).
        seed: MPPI seed of robot 0 (robot ``i`` uses ``seed + i``).
    """

    def __init__(self, cfg: PlannerPolicyConfig, comps: Components, seed: int = 0) -> None:
        self.cfg, self.comps, self.seed = cfg, comps, seed
        self.policy_id = planner_policy_id(cfg, comps)
        self.obs_config: ObsConfig = obs_config_for(comps)
        source = LocalSource(cfg.checkpoints) if Path(cfg.checkpoints).is_dir() else None
        name = cfg.variant if cfg.variant in DYNAMICS else "dreamer"
        self.checkpoint: Path | None = None if source is None else source.resolve(name, cfg.version
                                                                                  if name == cfg.variant else "latest")
        self.controllers: list[Controller] = []
        self._pre: list[tuple[np.ndarray, np.ndarray]] = []
        self.plan_s: list[float] = []
        """Seconds per robot-step of control (estimate + plan), for the rate in the summary."""

    def _mppi(self, i: int) -> MPPIConfig:
        over: dict[str, Any] = {"seed": self.seed + i}
        if self.cfg.temperature is not None:
            over["temperature"] = self.cfg.temperature
        for name in ("output", "terminal_value", "value_steps"):
            if getattr(self.cfg, name) is not None:
                over[name] = getattr(self.cfg, name)
        try:
            return MPPIConfig.preset(self.cfg.preset, **over)
        except ValueError as err:
            raise UserError(f"planner options: {err}") from None

    def bind(self, env: Any) -> None:
        """Build one controller per robot of ``env`` (a ``Go1BatchEnv`` with :attr:`obs_config`)."""
        if env.cfg.obs != self.obs_config:
            raise ValueError("the env's observation config is not the planner's (build it with policy.obs_config)")
        self.close()
        self.controllers = [
            Controller(self.cfg.variant, self.comps, self._mppi(i), env, privileged=self.cfg.privileged, index=i)
            for i in range(env.num_envs)
        ]
        self.env = env

    def reset(self, ids: np.ndarray | None = None) -> None:
        """Forget the plans and actuator histories of robots ``ids`` (None: all)."""
        for i in range(len(self.controllers)) if ids is None else np.asarray(ids).reshape(-1):
            self.controllers[int(i)].reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Plan each robot's action from the bound env's current state; ``obs`` (N, obs_dim) is the env's
        own observation (the controllers read the env directly). Returns Shape (N, 12)."""
        if not self.controllers:
            raise RuntimeError("PlannerPolicy.bind(env) first")
        env = self.env
        out = np.empty((len(self.controllers), go1.NUM_JOINTS))
        self._pre = []
        for i, ctrl in enumerate(self.controllers):
            t0 = time.perf_counter()
            out[i] = ctrl.act().action
            self.plan_s.append(time.perf_counter() - t0)
            self._pre.append((env.qpos[i].copy(), env.qvel[i].copy()))
        return out

    def executed(self, action: np.ndarray) -> None:
        """The actions (N, 12) applied from the state the last call planned for (exploration noise
        included): each controller's actuator history."""
        if len(self._pre) != len(self.controllers):
            raise RuntimeError("executed() must follow a call of the policy")
        for ctrl, (qpos, qvel), a in zip(self.controllers, self._pre, np.asarray(action), strict=True):
            ctrl.observe(qpos, qvel, a)
        self._pre = []

    def median_hz(self) -> float:
        """Median control rate per robot-step (Hz), NaN before the first step."""
        return float(1.0 / np.median(self.plan_s)) if self.plan_s else float("nan")

    def close(self) -> None:
        for ctrl in self.controllers:
            ctrl.close()
        self.controllers = []


def load_planner_policy(cfg: PlannerPolicyConfig, seed: int = 0) -> PlannerPolicy:
    """Check ``cfg``, load (and verify) its checkpoints, and build the policy.

    Raises:
        UserError: bad options or a missing checkpoint; ``learners.store.CheckpointError``: a sha256 mismatch.
    """
    check_planner_config(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    source = LocalSource(cfg.checkpoints) if Path(cfg.checkpoints).is_dir() else None
    try:
        comps = load_components(cfg.variant, source, cfg.version, want_estimator=not cfg.privileged)
    except RuntimeError as err:  # torch's state-dict mismatch: a checkpoint of older model code
        first = str(err).strip().splitlines()[0]
        raise UserError(f"a checkpoint in {cfg.checkpoints} does not load into this code's {cfg.variant} planner "
                        f"({first} ...); retrain it with `loco learn`") from None
    if cfg.variant in DYNAMICS and comps.dreamer is None:
        raise UserError(f"no dreamer checkpoint in {cfg.checkpoints}: the planner needs π_θ, r_θ and V_θ; "
                        f"train them with `loco learn RUN --variant dreamer`")
    if cfg.variant in DYNAMICS and comps.estimator is None and not cfg.privileged:
        raise UserError(f"no estimator checkpoint in {cfg.checkpoints}; train one with `loco learn RUN --variant "
                        f"estimator`, or pass --privileged to plan from the true state")
    return PlannerPolicy(cfg, comps, seed)
