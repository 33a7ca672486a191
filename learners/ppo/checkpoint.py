"""Checkpoint I/O of the PPO expert: ``<dir>/actor.pt`` (plain tensors) + ``<dir>/manifest.json``.

The weights file is a dict of tensors, str, int, float, bool and lists only, so it loads with
``torch.load(weights_only=True)``. The manifest is a :class:`schemas.manifest.CheckpointManifest`
carrying the training config, samples, wall time, git revision, eval metrics and the sha256 of
the weights file; loading verifies the hash and refuses a mismatch.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from pipeline.errors import UserError
from pipeline.provenance import git_rev, sha256_file, to_jsonable
from pipeline.sim.config import ObsConfig
from schemas.manifest import CheckpointManifest

WEIGHTS_FILE = "actor.pt"
MANIFEST_FILE = "manifest.json"
VARIANT = "ppo_expert"
FORMAT = "loco.ppo_expert.v1"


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


def save_checkpoint(
    directory: Path,
    actor_state: dict[str, torch.Tensor],
    spec: ActorSpec,
    *,
    version: int,
    config: dict[str, Any],
    samples: int,
    wall_time_s: float,
    metrics: dict[str, float],
    data_hash: str = "online-ppo",
    revision: str | None = None,
) -> CheckpointManifest:
    """Write ``directory/actor.pt`` and ``directory/manifest.json`` atomically (temp dir + rename).

    Args:
        actor_state: the actor's ``state_dict()`` (tensors only).
        spec: architecture and observation config, stored next to the weights.
        version: checkpoint version (the training iteration).
        config: the training config as a JSON object.
        revision: git revision to record (default: the repository's revision now).
    """
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "actor": {k: v.detach().cpu().clone() for k, v in actor_state.items()},
        "obs_dim": int(spec.obs_dim),
        "hidden": [int(h) for h in spec.hidden],
        "residual": bool(spec.residual),
        "init_std": float(spec.init_std),
        "obs_config": to_jsonable(spec.obs),
    }
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; the checkpoint is an ordinary directory
    try:
        torch.save(payload, tmp / WEIGHTS_FILE)
        manifest = CheckpointManifest(
            variant=VARIANT,
            version=int(version),
            created_unix_ns=time.time_ns(),
            git_rev=git_rev(mark_dirty=True) if revision is None else revision,
            config=json.loads(json.dumps(to_jsonable(config))),
            data_hash=data_hash,
            samples=int(samples),
            wall_time_s=float(wall_time_s),
            metrics={k: float(v) for k, v in metrics.items()},
            weights_file=WEIGHTS_FILE,
            sha256=sha256_file(tmp / WEIGHTS_FILE),
        )
        (tmp / MANIFEST_FILE).write_text(manifest.to_json())
        old = directory.with_name(f".{directory.name}.old")
        if old.exists():
            shutil.rmtree(old)
        if directory.exists():
            os.replace(directory, old)
        os.replace(tmp, directory)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return manifest


def read_manifest(directory: Path) -> CheckpointManifest:
    """The manifest of a checkpoint directory."""
    path = Path(directory) / MANIFEST_FILE
    if not path.is_file():
        raise UserError(f"no checkpoint at {directory} ({MANIFEST_FILE} missing)")
    return CheckpointManifest.from_json(path.read_text())


def load_checkpoint(directory: Path) -> tuple[dict[str, Any], ActorSpec, CheckpointManifest]:
    """Load and verify a checkpoint: (payload, actor spec, manifest).

    Raises:
        UserError: missing files, a sha256 mismatch between manifest and weights, or a foreign format.
    """
    directory = Path(directory)
    manifest = read_manifest(directory)
    weights = directory / manifest.weights_file
    if not weights.is_file():
        raise UserError(f"checkpoint {directory}: weights file {manifest.weights_file} missing")
    actual = sha256_file(weights)
    if actual != manifest.sha256:
        raise UserError(
            f"checkpoint {directory}: sha256 of {manifest.weights_file} is {actual[:12]}…, "
            f"manifest says {manifest.sha256[:12]}…; refusing to load a modified or mismatched file"
        )
    payload = torch.load(weights, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise UserError(f"checkpoint {directory}: not a {FORMAT} weights file")
    spec = ActorSpec(
        obs_dim=int(payload["obs_dim"]),
        hidden=tuple(int(h) for h in payload["hidden"]),
        residual=bool(payload["residual"]),
        init_std=float(payload["init_std"]),
        obs=obs_config_from_dict(dict(payload["obs_config"])),
    )
    return payload, spec, manifest


def update_metrics(directory: Path, metrics: dict[str, float]) -> CheckpointManifest:
    """Merge ``metrics`` into a checkpoint's manifest (the weights and their sha256 are unchanged)."""
    manifest = read_manifest(directory)
    merged = {**manifest.metrics, **{k: float(v) for k, v in metrics.items()}}
    new = dataclasses.replace(manifest, metrics=merged)
    path = Path(directory) / MANIFEST_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(new.to_json())
    os.replace(tmp, path)
    return new
