"""Serial, resumable training driver for the dynamics study of issue 17.

Trains every ``(variant, seed, size)`` of a grid with the project's own :func:`learners.learn.train_one`
(so each run is a normal checkpoint that ``loco eval-dynamics`` discovers; the size caps the training
split like ``loco learn --max-transitions``), all with the same number of gradient steps. The archive
is loaded once; a run whose checkpoint already exists (same variant, seed, size and steps in its
manifest) is skipped, so the script can be killed and restarted.

    python -m learners.models.study --archive runs/<id> --checkpoints ckpt --variants bnn lnn_fd \\
        --seeds 0 1 2 --sizes 1000 3000 10000 30000 --steps 2000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from learners.dataset import OfflineDataset
    from learners.ddp import DistContext
    from learners.learn import LearnConfig


def _done(root: Path) -> set[tuple[str, int, int | None, int]]:
    """``(variant, seed, max_transitions, steps)`` of every checkpoint under ``root``."""
    from schemas.manifest import CheckpointManifest

    out = set()
    for m in Path(root).glob("*/*/manifest.json"):
        try:
            c = CheckpointManifest.from_json(m.read_text()).config
        except Exception:
            continue
        out.add((m.parent.parent.name, int(c.get("seed", 0)), c.get("max_transitions"), int(c["train"]["steps"])))
    return out


def _train_with_overrides(cfg: LearnConfig, variant: str, ds: OfflineDataset, ctx: DistContext,
                          overrides: dict[str, Any]) -> Path:
    """:func:`learners.learn.train_one` with LNNConfig fields replaced by ``overrides``."""
    import dataclasses

    import torch

    from learners.learn import _publish, _train_config
    from learners.registry import default_config
    from learners.train import DynamicsTask, Trainer

    torch.manual_seed(cfg.seed)
    t0 = time.monotonic()
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    model_cfg = dataclasses.replace(default_config(variant, cfg.hidden), **fields)
    task = DynamicsTask(variant, ds, model_cfg=model_cfg)
    torch.manual_seed(cfg.seed * 1000)
    trainer = Trainer(task, ds, _train_config(cfg, variant), ctx)
    trainer.run(cfg.steps, progress=False)
    return _publish(cfg, trainer, ds, ctx, t0)


def main(argv: list[str] | None = None) -> int:
    """Run the grid (full data first, then each smaller size); one JSON line per finished run."""
    import torch

    from learners import ddp
    from learners.dataset import DatasetConfig, OfflineDataset
    from learners.learn import LearnConfig, train_one

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--archive", type=Path, required=True)
    p.add_argument("--checkpoints", type=Path, required=True)
    p.add_argument("--variants", nargs="+", required=True)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--sizes", nargs="*", type=int, default=[],
                   help="capped training-set sizes, run in this order after the full data")
    p.add_argument("--se-variants", nargs="*", default=None,
                   help="variants trained at the capped sizes (default: --variants)")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lnn-overrides", type=json.loads, default=None,
                   help='JSON dict of LNNConfig fields for the LNN variants, e.g. \'{"mass_prior_weight": 1.0}\'; '
                        "use a separate --checkpoints root (the checkpoints keep the variant names)")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    full = OfflineDataset.from_archive(a.archive)
    n_full = len(full.index["train"])
    done = _done(a.checkpoints)
    ctx = ddp.DistContext()
    for size in [None, *(s for s in a.sizes if s < n_full)]:  # in the order given
        ds = full if size is None else OfflineDataset(
            full.td, full.collectors, full.episode_keys, full.data_hash,
            DatasetConfig(max_transitions=size), full.dt)
        for seed in a.seeds:
            for v in a.variants if size is None or a.se_variants is None else a.se_variants:
                if (v, seed, size, a.steps) in done:
                    continue
                cfg = LearnConfig(archive=a.archive, variant=v, checkpoints=a.checkpoints, seed=seed, steps=a.steps,
                                  batch_size=a.batch_size, max_transitions=size, progress=False, threads=1)
                t0 = time.monotonic()
                path = train_one(cfg, v, ds, ctx) if a.lnn_overrides is None or not v.startswith("lnn") else \
                    _train_with_overrides(cfg, v, ds, ctx, a.lnn_overrides)
                print(json.dumps({"study": v, "seed": seed, "size": size or n_full, "steps": a.steps,
                                  "checkpoint": str(path), "wall_s": round(time.monotonic() - t0, 1)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
