"""Policies a collector can drive its robots with, behind one loader.

``load_policy(kind, checkpoint, num_envs, noise_std, seed)`` returns a :class:`CollectorPolicy`:
``policy(obs)`` gives the executed actions (with exploration noise), ``policy.act(obs)`` gives both
the executed and the noiseless policy action (the latter goes into the ``policy_action`` column).

* ``scripted``: :class:`pipeline.sim.policies.ScriptedTrot`, an open-loop trot following the command.
* ``random``: :class:`pipeline.sim.policies.RandomPolicy`, smoothed Gaussian joint offsets.
* ``expert``: the PPO expert, ``learners.ppo.policy.load_actor(checkpoint)`` (the store's search path:
  this checkpoint, else the shipped expert; weights loaded with ``torch.load(weights_only=True)``);
  imported lazily, since the learners package is optional here.

Any other base policy can be wrapped and handed to ``collectors.main.collect(cfg, policy=...)``
(``loco collect-planner`` does so with the MPPI planner): a base may also have ``bind(env)``
(called once the collector built its env, for policies that read the simulator's state) and
``executed(action)`` (told the applied actions, noise included, right before the env steps).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from pipeline.errors import UserError
from pipeline.sim import go1_constants as go1
from pipeline.sim.config import ObsConfig

PolicyKind = Literal["expert", "scripted", "random"]


class _Base(Protocol):
    def __call__(self, obs: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class PolicyInfo:
    """What a loaded policy needs from the env and how it is named in the data.

    Attributes:
        policy_id: stored in every batch header, e.g. ``scripted``, ``random``, ``expert/3``.
        obs_config: the observation config the env must use (the expert's training config), or
            ``None`` for policies that read only the base 42-dim observation.
        checkpoint: the checkpoint directory of an expert, else ``None``.
    """

    policy_id: str
    obs_config: ObsConfig | None = None
    checkpoint: Path | None = None


class CollectorPolicy:
    """A base policy plus Gaussian exploration noise.

    Args:
        base: maps observations (N, obs_dim) to actions (N, 12); may have ``reset(ids)``.
        info: naming and env requirements.
        num_envs: N.
        noise_std: standard deviation of the additive Gaussian noise on each action (0: none).
        seed: seed of the noise generator.
    """

    def __init__(self, base: _Base, info: PolicyInfo, num_envs: int, noise_std: float, seed: int) -> None:
        if noise_std < 0:
            raise UserError(f"--noise must be >= 0, got {noise_std}")
        self.base = base
        self.info = info
        self.num_envs = num_envs
        self.noise_std = float(noise_std)
        self.rng = np.random.default_rng(seed + 7919)

    @property
    def policy_id(self) -> str:
        return self.info.policy_id

    def reset(self, ids: np.ndarray | None = None) -> None:
        """Tell a stateful base policy (gait clock, OU state) that envs ``ids`` were reset."""
        reset: Callable[[np.ndarray | None], None] | None = getattr(self.base, "reset", None)
        if reset is not None:
            reset(ids)

    def bind(self, env: object) -> None:
        """Hand the collector's env to a base policy that reads the simulator (``base.bind``), if it has one."""
        bind: Callable[[object], None] | None = getattr(self.base, "bind", None)
        if bind is not None:
            bind(env)

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(action, policy_action)``, both Shape (N, 12): executed (noisy) and noiseless. A base with
        ``executed(action)`` is told the executed one."""
        clean = np.asarray(self.base(obs), dtype=np.float64).reshape(self.num_envs, go1.NUM_JOINTS)
        action = clean if self.noise_std == 0.0 else clean + self.noise_std * self.rng.standard_normal(clean.shape)
        executed: Callable[[np.ndarray], None] | None = getattr(self.base, "executed", None)
        if executed is not None:
            executed(action)
        return action, clean

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Executed actions, Shape (N, 12)."""
        return self.act(obs)[0]


def _load_expert(checkpoint: Path | None) -> tuple[_Base, PolicyInfo]:
    if checkpoint is not None and not Path(checkpoint).exists():  # answer before importing torch
        raise UserError(f"no expert checkpoint at {checkpoint}; train one with `loco train-expert`")
    try:
        from learners.ppo import policy as module  # lazy: torch loads only for the expert (DESIGN: allowed)
    except ImportError as err:
        where = checkpoint if checkpoint is not None else "the shipped location"
        raise UserError(f"no expert checkpoint at {where} (the PPO learner is not available: {err})") from None
    expert = module.load_actor(checkpoint)  # the store's search path: this path, else the shipped expert
    manifest = expert.manifest
    return expert, PolicyInfo(f"{manifest.variant}/{manifest.version}", expert.obs_config, expert.path)


def load_policy(
    kind: PolicyKind,
    checkpoint: Path | None,
    num_envs: int,
    noise_std: float = 0.0,
    seed: int = 0,
    ctrl_dt: float = 0.02,
) -> CollectorPolicy:
    """Build the collector's policy.

    Args:
        kind: ``expert``, ``scripted`` or ``random``.
        checkpoint: expert checkpoint (store root, ``expert/`` dir or version dir; ``None``: the shipped expert).
        num_envs: N robots.
        noise_std: Gaussian exploration noise added to every action.
        seed: seeds the random policy and the noise.
        ctrl_dt: control period (s), for the scripted gait clock.

    Raises:
        UserError: unknown kind, negative noise, or no expert checkpoint.
    """
    from pipeline.sim.policies import RandomPolicy, ScriptedTrot

    base: _Base
    if kind == "scripted":
        base, info = ScriptedTrot(num_envs, ctrl_dt), PolicyInfo("scripted")
    elif kind == "random":
        base, info = RandomPolicy(num_envs, seed=seed), PolicyInfo("random")
    elif kind == "expert":
        base, info = _load_expert(checkpoint)
    else:
        raise UserError(f"unknown policy {kind!r}; choose expert, scripted or random")
    if noise_std > 0:
        info = PolicyInfo(f"{info.policy_id}+noise{noise_std:g}", info.obs_config, info.checkpoint)
    return CollectorPolicy(base, info, num_envs, noise_std, seed)
