"""The PPO expert's actor spec and its ``model_cfg`` dict: what rebuilds an untrained actor.

Split from :mod:`learners.ppo.checkpoint` so that :func:`learners.registry.build` can rebuild the
expert's actor without importing the store: the one-way chain is ``store -> registry -> actor_spec``
and ``checkpoint -> store, registry, actor_spec`` (``tests/learners/test_import_cycles.py``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from torch import nn

from pipeline.errors import UserError
from pipeline.provenance import to_jsonable
from pipeline.sim.config import ObsConfig


def obs_config_from_dict(data: dict[str, Any]) -> ObsConfig:
    """Inverse of ``to_jsonable(ObsConfig)``; unknown keys are refused."""
    names = {f.name for f in dataclasses.fields(ObsConfig)}
    unknown = set(data) - names
    if unknown:
        raise UserError(f"checkpoint observation config has unknown fields {sorted(unknown)}")
    return ObsConfig(**data)


@dataclasses.dataclass(frozen=True)
class ActorSpec:
    """What is needed to rebuild the actor: widths, residual switch, observation config."""

    obs_dim: int
    hidden: tuple[int, ...]
    residual: bool
    init_std: float
    obs: ObsConfig


def spec_to_config(spec: ActorSpec) -> dict[str, Any]:
    """The store's ``model_cfg`` of an actor: plain JSON types only (loads with ``weights_only``)."""
    return {
        "obs_dim": int(spec.obs_dim),
        "hidden": [int(h) for h in spec.hidden],
        "residual": bool(spec.residual),
        "init_std": float(spec.init_std),
        "obs": to_jsonable(spec.obs),
    }


def spec_from_config(cfg: dict[str, Any]) -> ActorSpec:
    """Inverse of :func:`spec_to_config`.

    Raises:
        UserError: a missing or unknown field.
    """
    try:
        return ActorSpec(
            obs_dim=int(cfg["obs_dim"]),
            hidden=tuple(int(h) for h in cfg["hidden"]),
            residual=bool(cfg["residual"]),
            init_std=float(cfg["init_std"]),
            obs=obs_config_from_dict(dict(cfg["obs"])),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"expert checkpoint config is not an actor spec ({type(err).__name__}: {err})") from None


def build_actor(model_cfg: dict[str, Any] | ActorSpec) -> nn.Module:
    """An untrained actor from its spec or ``model_cfg`` dict (``learners.registry.build("expert", ...)``)."""
    from learners.ppo.networks import Actor

    spec = model_cfg if isinstance(model_cfg, ActorSpec) else spec_from_config(model_cfg)
    return Actor(spec.obs_dim, spec.hidden, spec.residual, spec.init_std)


__all__ = ["ActorSpec", "build_actor", "obs_config_from_dict", "spec_from_config", "spec_to_config"]
