"""The PPO expert in the checkpoint store: the actor spec <-> the store's ``model_cfg`` dict.

The expert is a :mod:`learners.store` variant like every other (``<root>/expert/<version>/weights.pt``
loaded with ``torch.load(weights_only=True)``, ``manifest.json`` with the weights' sha256, ``latest``
and ``best`` text files). This module only maps :class:`ActorSpec` to and from the store's config
dict, writes training snapshots, finds the expert along the store's one search path
(:func:`learners.store.locate`: explicit root first, then the expert shipped as package data in
``learners/ppo/data/expert/``), and converts the old layout (``<dir>/latest/{actor.pt,manifest.json}``)::

    loco convert-expert OLD_DIR --out checkpoints      # or: python -m learners.ppo.checkpoint OLD_DIR
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import tyro
from torch import nn

from learners import store
from learners.ppo.actor_spec import (  # noqa: F401  (re-exported; moved there so registry needs no store)
    ActorSpec,
    build_actor,
    obs_config_from_dict,
    spec_from_config,
    spec_to_config,
)
from learners.registry import EXPERT
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.provenance import git_rev, sha256_bytes, sha256_file, to_jsonable
from schemas.manifest import CheckpointManifest

VARIANT = EXPERT
"""Store name of the expert (``<root>/expert/<version>/``)."""
OLD_FORMAT = "loco.ppo_expert.v1"
"""``format`` field of the old ``actor.pt`` payload (readable only by :func:`convert`)."""
BEST = "best"
"""Tag file of the best quick-eval snapshot written by ``loco train-expert``."""


def save_expert(
    root: Path,
    actor: nn.Module,
    spec: ActorSpec,
    *,
    version: int,
    config: dict[str, Any],
    samples: int,
    wall_time_s: float,
    metrics: dict[str, float],
    revision: str | None = None,
    data_hash: str = "online-ppo",
    tag: str = store.LATEST_FILE,
    extra_files: dict[str, bytes] | None = None,
) -> Path:
    """Write the actor as ``<root>/expert/<version>/`` and point ``tag`` (``latest`` or ``best``) at it.

    A version that already exists (a ``best`` snapshot and a ``latest`` save of the same iteration)
    holds the same weights: its metrics are merged and the tag moved, nothing is rewritten.

    Args:
        version: the training iteration.
        config: the training config (JSON object), stored in the manifest beside ``model_cfg``.
        revision: git revision to record (default: this checkout's, marked ``+dirty``).

    Returns:
        the version directory.
    """
    root = Path(root)
    existing = root / VARIANT / str(int(version))
    if (existing / store.MANIFEST_FILE).is_file():
        store.update_metrics(existing, metrics)
        for name, data in (extra_files or {}).items():
            store._atomic_write(existing / name, data)
        path = existing
    else:
        path = store.save_checkpoint(
            root, VARIANT, actor, spec_to_config(spec),
            train_config=json.loads(json.dumps(to_jsonable(config))), data_hash=data_hash, samples=samples,
            wall_time_s=wall_time_s, metrics=metrics, version=int(version), point_latest=False,
            revision=git_rev(mark_dirty=True) if revision is None else revision, extra_files=extra_files,
        )
    store.write_tag(root, VARIANT, tag, int(version))
    return path


def prune(root: Path, keep_tags: Sequence[str] = (store.LATEST_FILE, BEST)) -> list[int]:
    """Delete the expert versions under ``root`` that no tag file points at; returns the removed versions."""
    import shutil

    vdir = Path(root) / VARIANT
    kept = {(vdir / t).read_text().strip() for t in keep_tags if (vdir / t).is_file()}
    removed = []
    for v in store.versions(Path(root), VARIANT):
        if str(v) not in kept:
            shutil.rmtree(vdir / str(v), ignore_errors=True)
            removed.append(v)
    return removed


def load_expert_checkpoint(path: Path) -> tuple[store.Checkpoint, ActorSpec]:
    """Load and verify (sha256) an expert checkpoint of the store: (checkpoint, actor spec).

    Raises:
        UserError: not an expert checkpoint, the old layout (with the converting command), or a
        sha256 mismatch.
    """
    ckpt = store.load_checkpoint(path)
    if ckpt.config.get("variant") != VARIANT:
        raise UserError(f"{ckpt.path} holds a {ckpt.config.get('variant')!r} checkpoint, not the expert")
    return ckpt, spec_from_config(dict(ckpt.config.get("model_cfg") or {}))


def find_expert(checkpoint: Path | None = None, roots: Sequence[Path] = ()) -> Path:
    """The expert's version directory, found the same way by every command.

    Args:
        checkpoint: an explicit version dir, ``<root>/expert`` dir or store root holding ``expert/``.
        roots: store roots searched before the shipped expert (e.g. ``runs/<id>/checkpoints``).

    Raises:
        UserError: ``checkpoint`` given but no expert there (or the old layout).
    """
    try:
        if checkpoint is not None:
            p = Path(checkpoint)
            if not p.exists():
                raise UserError(f"no expert checkpoint at {p}; train one with `loco train-expert`")
            if (p / VARIANT).is_dir() and not (p / store.MANIFEST_FILE).is_file():
                p = p / VARIANT
            return store.resolve_dir(p)
        found = store.locate(VARIANT, roots)
    except FileNotFoundError as err:
        raise UserError(f"{err}; train one with `loco train-expert`") from None
    if found is None:
        raise UserError(f"no expert checkpoint in {[str(r) for r in roots]} nor shipped at "
                        f"{store.shipped_root() / VARIANT}; train one with `loco train-expert`")
    return found


# ----------------------------------------------------------------------------- old layout


def _read_old(directory: Path) -> tuple[dict[str, Any], CheckpointManifest]:
    manifest = CheckpointManifest.from_json((directory / "manifest.json").read_text())
    weights = directory / manifest.weights_file
    if not weights.is_file():
        raise UserError(f"{directory}: weights file {manifest.weights_file} missing")
    if sha256_file(weights) != manifest.sha256:
        raise UserError(f"{directory}: sha256 of {manifest.weights_file} does not match its manifest; not converted")
    payload = torch.load(weights, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != OLD_FORMAT:
        raise UserError(f"{directory}: not a {OLD_FORMAT} weights file")
    return payload, manifest


def convert(old: Path, root: Path) -> dict[str, int]:
    """Rewrite an old-layout expert (``old`` = the dir with ``latest/`` [``best/``] or one ``actor.pt`` dir)
    into the store under ``root``; keeps version, metrics, samples, wall time, git revision and the
    training config (plus ``converted_from``: old format and sha256). Returns tag -> version.
    """
    old = Path(old)
    dirs = {t: old / t for t in (store.LATEST_FILE, BEST) if (old / t / store.OLD_EXPERT_WEIGHTS).is_file()}
    if not dirs and (old / store.OLD_EXPERT_WEIGHTS).is_file():
        dirs = {store.LATEST_FILE: old}
    if not dirs:
        raise UserError(f"{old}: no old-layout expert checkpoint (latest/actor.pt or actor.pt) to convert")
    read = {t: _read_old(d) for t, d in dirs.items()}
    vdir = Path(root) / VARIANT
    if vdir.resolve() == old.resolve() or (vdir / store.LATEST_FILE).is_dir():  # converting in place
        for t in (store.LATEST_FILE, BEST):
            if (vdir / t).is_dir():
                os.replace(vdir / t, vdir / f".{t}.{OLD_FORMAT}")
    extra = {n: (old / n).read_bytes() for n in ("metrics.csv", "curve.png") if (old / n).is_file()}
    out: dict[str, int] = {}
    for tag, (payload, m) in sorted(read.items(), key=lambda kv: kv[0] != BEST):  # best first, latest last
        spec = ActorSpec(int(payload["obs_dim"]), tuple(int(h) for h in payload["hidden"]), bool(payload["residual"]),
                         float(payload["init_std"]), obs_config_from_dict(dict(payload["obs_config"])))
        model_cfg = spec_to_config(spec)
        if (vdir / str(m.version) / store.MANIFEST_FILE).is_file():
            store.write_tag(root, VARIANT, tag, m.version)
            out[tag] = m.version
            continue
        weights = store.encode_weights(payload["actor"], VARIANT, model_cfg)
        config = {"model_cfg": model_cfg, **m.config,
                  "converted_from": {"format": OLD_FORMAT, "weights_file": m.weights_file, "sha256": m.sha256}}
        manifest = dataclasses.replace(m, variant=VARIANT, config=config, weights_file=store.WEIGHTS_FILE,
                                       sha256=sha256_bytes(weights))
        store.write_version(root, manifest, weights, extra_files=extra if tag == store.LATEST_FILE else None,
                            forced=True, point_latest=False)
        store.write_tag(root, VARIANT, tag, m.version)
        out[tag] = m.version
    return out


@dataclass(frozen=True)
class ConvertConfig:
    """``loco convert-expert``: rewrite an old-layout PPO expert (``latest/actor.pt``) into the checkpoint store."""

    old: tyro.conf.Positional[Path]
    """The old checkpoint: a directory with ``latest/`` (and ``best/``) or one with ``actor.pt``."""
    out: Path = Path("checkpoints")
    """Store root to write ``expert/<version>/`` under (may be the old directory's parent: in place)."""


@entry_point("loco convert-expert")
def main(argv: list[str]) -> int:
    """Convert and print one JSON line ``{"root", "tags": {tag: version}}``."""
    cfg = parse(ConvertConfig, argv, "loco convert-expert")
    tags = convert(cfg.old, cfg.out)
    for tag, v in tags.items():
        store.load_checkpoint(cfg.out / VARIANT, version=tag)  # verify what was written
        print(f"loco convert-expert: {cfg.old} -> {cfg.out / VARIANT / str(v)} ({tag})", file=sys.stderr)
    print(json.dumps({"root": str(cfg.out), "tags": tags}))
    return 0

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
