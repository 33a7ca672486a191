"""Numpy-facing loader of the trained expert, used by collectors, ``eval-expert`` and the planner.

``load_actor(path=None, roots=())`` finds the expert along the store's one search path
(:func:`learners.ppo.checkpoint.find_expert`: ``path``, then ``roots``, then the expert shipped as
package data), verifies its sha256 and returns an :class:`ExpertPolicy`:
``policy(obs)`` maps observations (N, obs_dim) to deterministic mean actions (N, 12), applying the
observation normalisation and (for residual experts) the scripted-trot base. ``policy.obs_config``
is the observation config the env must be built with.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from learners.ppo.checkpoint import VARIANT, ActorSpec, find_expert, load_expert_checkpoint
from learners.ppo.networks import Actor
from learners.store import shipped_root
from pipeline.errors import UserError
from pipeline.sim.config import ObsConfig
from schemas.manifest import CheckpointManifest

DEFAULT_EXPERT = shipped_root() / VARIANT
"""The shipped expert's store directory (package data ``learners/ppo/data/expert``, via importlib.resources)."""


def build_actor(spec: ActorSpec) -> Actor:
    """An untrained actor of the given architecture."""
    return Actor(spec.obs_dim, spec.hidden, spec.residual, spec.init_std)


class ExpertPolicy:
    """A loaded expert actor: numpy observations in, deterministic actions out.

    Attributes:
        actor: the torch actor (eval mode).
        spec: architecture, residual switch and observation config.
        manifest: the checkpoint manifest.
        path: the checkpoint's version directory.
    """

    def __init__(self, actor: Actor, spec: ActorSpec, manifest: CheckpointManifest, path: Path | None = None) -> None:
        self.actor = actor.eval()
        self.spec = spec
        self.manifest = manifest
        self.path = path
        """The checkpoint's version directory (None when built in memory)."""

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


def load_actor(path: str | Path | None = None, roots: Sequence[Path] = ()) -> ExpertPolicy:
    """Find (``path``, then ``roots``, then the shipped expert), verify and load the expert.

    Args:
        path: a version dir, an ``<root>/expert`` dir or a store root holding ``expert/``.
        roots: store roots searched before the shipped expert when ``path`` is None.

    Raises:
        UserError: no checkpoint there, the old layout (with the converting command), or the
        weights' sha256 does not match the manifest.
    """
    directory = find_expert(None if path is None else Path(path), roots)
    ckpt, spec = load_expert_checkpoint(directory)
    actor = build_actor(spec)
    try:
        actor.load_state_dict(ckpt.state_dict)
    except RuntimeError as err:
        raise UserError(f"checkpoint {directory}: weights do not fit the recorded architecture ({err})") from err
    return ExpertPolicy(actor, spec, ckpt.manifest, ckpt.path)
