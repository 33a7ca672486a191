"""Numpy-facing loader of the trained expert, used by collectors and the planner.

``load_actor(path)`` verifies the checkpoint's sha256 and returns an :class:`ExpertPolicy`:
``policy(obs)`` maps observations (N, obs_dim) to deterministic mean actions (N, 12), applying the
observation normalisation and (for residual experts) the scripted-trot base. ``policy.obs_config``
is the observation config the env must be built with.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from learners.ppo.checkpoint import ActorSpec, load_checkpoint
from learners.ppo.config import DEFAULT_OUT
from learners.ppo.networks import Actor
from pipeline.errors import UserError
from pipeline.sim.config import ObsConfig
from schemas.manifest import CheckpointManifest

DEFAULT_EXPERT = DEFAULT_OUT / "latest"
"""The shipped expert, ``<repo>/checkpoints/expert/latest`` (resolved from this file, not the CWD)."""


def build_actor(spec: ActorSpec) -> Actor:
    """An untrained actor of the given architecture."""
    return Actor(spec.obs_dim, spec.hidden, spec.residual, spec.init_std)


class ExpertPolicy:
    """A loaded expert actor: numpy observations in, deterministic actions out.

    Attributes:
        actor: the torch actor (eval mode).
        spec: architecture, residual switch and observation config.
        manifest: the checkpoint manifest.
    """

    def __init__(self, actor: Actor, spec: ActorSpec, manifest: CheckpointManifest) -> None:
        self.actor = actor.eval()
        self.spec = spec
        self.manifest = manifest

    @property
    def obs_config(self) -> ObsConfig:
        """The observation config the expert was trained with."""
        return self.spec.obs

    @property
    def obs_dim(self) -> int:
        return self.spec.obs_dim

    @property
    def residual(self) -> bool:
        return self.spec.residual

    def reset(self, ids: np.ndarray | None = None) -> None:
        """No-op (the policy is stateless); present so it plugs in like the scripted policies."""

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, command: np.ndarray | None = None) -> np.ndarray:
        """Actions, Shape (N, 12) float64, for observations of Shape (N, obs_dim).

        ``command`` (N, 3), if given, replaces the observation's command columns first.
        """
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.spec.obs_dim:
            raise ValueError(f"expected observations of shape (N, {self.spec.obs_dim}), got {obs.shape}")
        if command is not None:
            obs = obs.copy()
            obs[:, 39:42] = command
        action = self.actor.mean_action(torch.as_tensor(obs, dtype=torch.float32))
        return action.numpy().astype(np.float64)


def load_actor(path: str | Path = DEFAULT_EXPERT) -> ExpertPolicy:
    """Load the expert in checkpoint directory ``path`` (with ``manifest.json`` and ``actor.pt``).

    Raises:
        UserError: no checkpoint there, or the weights' sha256 does not match the manifest.
    """
    path = Path(path)
    if path.is_file():
        path = path.parent
    if not path.exists():
        raise UserError(f"no expert checkpoint at {path}; train one with `loco train-expert`")
    payload, spec, manifest = load_checkpoint(path)
    actor = build_actor(spec)
    try:
        actor.load_state_dict(payload["actor"])
    except RuntimeError as err:
        raise UserError(f"checkpoint {path}: weights do not fit the recorded architecture ({err})") from err
    return ExpertPolicy(actor, spec, manifest)
