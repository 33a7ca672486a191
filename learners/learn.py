"""``loco learn``: train dynamics variants and heads offline from an archive; write checkpoints.

Examples::

    loco learn runs/demo --variant lnn_fd --steps 2000 --seed 0
    loco learn runs/demo --all --max-transitions 10000
    loco learn runs/live --variant bnn --follow --publish-every-s 60
    loco learn runs/pushA --extra-archives runs/planA --variant dreamer --no-clone-extra
    torchrun --nproc-per-node 2 .venv/bin/loco learn runs/demo --variant bnn

``--extra-archives`` adds more run folders' rows to the data set (e.g. planner-collected episodes
from ``loco launch --policy planner``, to retrain the dreamer's value on the states the planner
visits). Their collectors are renamed ``<folder>.<collector>``, so their episodes never collide with
the first archive's and the first archive's episodes keep their train / val / test split; the
normalisation is computed over the training rows of all of them.

Each run writes ``<checkpoints>/<variant>/<version>/`` (default ``runs/<id>/checkpoints``: weights,
manifest, ``metrics.csv``) and
prints one JSON line per checkpoint. ``--follow`` keeps training while a recorder adds segments:
every ``--poll-s`` it looks for newly *finished* segments (valid MCAP footer,
``pipeline.archive.reader.finished_segments``), reloads the data set (normalisation stays
as first built, the split of old episodes never changes) and publishes a new checkpoint version
every ``--publish-every-s``. Under ``torchrun`` every rank trains on its own trajectory shard and
only rank 0 writes.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
import tyro
from tyro.conf import Positional

from learners import ddp
from learners.dataset import DatasetConfig, OfflineDataset, archive_files, load_columns
from learners.devices import check_device
from learners.registry import ABLATIONS, LEARN_VARIANTS, LearnVariant
from learners.store import save_checkpoint
from learners.train import TrainConfig, Trainer, check_value_fall_cost, make_task
from pipeline.archive.select import CollectorSelection
from pipeline.cliutil import entry_point, parse, writable_dir
from pipeline.errors import UserError
from pipeline.runfolder import rewrite_deprecated, sub


@dataclass(frozen=True)
class LearnConfig:
    """Train one variant (``--variant``) or all of them (``--all``) from an archive."""

    archive: Annotated[Positional[Path], tyro.conf.arg(metavar="RUN")]
    """The run folder ``runs/<id>`` (MCAP segments), one ``.mcap`` segment, or an ``.npz`` of columns."""
    variant: LearnVariant | None = None
    """The variant to train (or ``--all``)."""
    all: bool = False
    """Train every variant in turn."""
    checkpoints: Path | None = None
    """Checkpoint root (default ``<run>/checkpoints``)."""
    seed: int = 0
    """Seed of weights and sampling (recorded in the manifest)."""
    steps: int = 2000
    """Gradient steps per variant (ignored with --follow, which runs until stopped)."""
    dreamer_steps: int | None = None
    """Gradient steps of the dreamer heads (default: ``--steps``). The cloned policy π_θ warm-starts
    the planner, whose tracking follows it; it keeps improving long after the dynamics models stop."""
    batch_size: int = 256
    """Transitions per step and rank."""
    lr: float = 1e-3
    """Adam learning rate."""
    eval_every: int = 100
    """Iterations between validation evaluations (rows of metrics.csv)."""
    hidden: int = 256
    """Hidden width of the [hidden, hidden] networks (actuator net: fixed [32, 32])."""
    init_from: Path | None = None
    """Start from this checkpoint's weights (same variant; a version dir or ``<root>/<variant>``), e.g.
    fine-tune a one-step model on rollouts."""
    rollout_horizon: int = 1
    """Train bnn / lnn_fd / lnn_diag on H-step open-loop rollout losses (H > 1; 1 = one-step loss)."""
    max_transitions: int | None = None
    """Cap on training transitions (sample-efficiency runs; val/test are not capped)."""
    val_fraction: float = 0.1
    """Fraction of episodes for validation."""
    test_fraction: float = 0.1
    """Fraction of episodes held out for testing."""
    memmap_dir: Path | None = None
    """Put the replay buffers in LazyMemmapStorage under this directory."""
    device: str = "cpu"
    """Torch device."""
    threads: int = 1
    """torch.set_num_threads for this process (0: torch's default). The models are small; on shared
    CPUs extra intra-op threads mostly spin."""
    follow: bool = False
    """Keep training as the recorder finishes new segments; publish versions periodically."""
    publish_every_s: float = 60.0
    """With --follow: seconds between published checkpoint versions."""
    poll_s: float = 5.0
    """With --follow: seconds between looks for new finished segments."""
    follow_max_s: float | None = None
    """With --follow: stop after this many seconds (default: until interrupted)."""
    progress: bool = True
    """Show a tqdm progress bar."""
    select: Annotated[CollectorSelection, tyro.conf.OmitArgPrefixes] = field(default_factory=CollectorSelection)
    """Which collectors of the archive to train on (``--collectors`` / ``--exclude-collectors``)."""
    extra_archives: tuple[Path, ...] = ()
    """More run folders (or segments / ``.npz``) whose rows join the data set, all their collectors,
    renamed ``<folder>.<collector>``; not with ``--follow``."""
    clone_extra: bool = True
    """The dreamer's cloned policy π_θ also imitates the extra archives' ``policy_action``;
    ``--no-clone-extra``: π_θ clones only the first archive's (its reward and value heads train on all rows)."""
    value_fall_cost: float = 0.0
    """C >= 0: the dreamer's value targets give a fallen (terminated) successor state the value ``-C``
    (0: the episode just ends). C above the widest spread of non-falling returns makes V_θ rank any
    fall below any struggle, like the planner's fall-aware objective. Recorded in the checkpoint."""


def finished_files(archive: Path) -> list[Path]:
    """The archive's complete data files: its finished MCAP segments (valid footer, from
    ``pipeline.archive.reader.finished_segments``) and any ``.npz`` column files."""
    from pipeline.archive.reader import finished_segments

    archive = Path(archive)
    files = archive_files(archive)
    if archive.is_dir():
        return sorted(finished_segments(archive)) + [f for f in files if f.suffix == ".npz"]
    return files


def _fingerprint(files: list[Path]) -> tuple[tuple[str, int], ...]:
    return tuple((f.name, f.stat().st_size) for f in files)


def extra_prefix(archive: Path) -> str:
    """The collector-name prefix of an extra archive's rows: its folder (or file stem) name."""
    archive = Path(archive)
    return archive.stem if archive.is_file() else archive.resolve().name


def merged_columns(cfg: LearnConfig) -> tuple[dict[str, np.ndarray], str]:
    """The columns of ``cfg.archive`` followed by those of every ``cfg.extra_archives`` (collectors
    renamed ``<prefix>.<collector>``; the columns all of them have), and one hash over all of them."""
    import hashlib

    cols, h = load_columns(cfg.archive, select=cfg.select)
    parts, hashes = [cols], [h]
    for extra in cfg.extra_archives:
        more, h = load_columns(extra)
        n = len(more["step"])
        names = np.asarray(more.get("collector_id", np.array(["c0"] * n))).astype(str)
        more["collector_id"] = np.char.add(f"{extra_prefix(extra)}.", names)
        parts.append(more)
        hashes.append(h)
    n0 = len(cols["step"])
    if "collector_id" not in cols:
        cols["collector_id"] = np.array(["c0"] * n0)
    keys = set.intersection(*(set(p) for p in parts))
    merged = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    data_hash = "sha256:" + hashlib.sha256("\n".join(hashes).encode()).hexdigest()
    return merged, data_hash


def check_extra_archives(cfg: LearnConfig) -> None:
    """Raise :class:`UserError` for extra archives ``loco learn`` cannot merge."""
    if not cfg.extra_archives:
        return
    if cfg.follow:
        raise UserError("--extra-archives cannot be combined with --follow")
    prefixes = [extra_prefix(a) for a in cfg.extra_archives]
    for archive in cfg.extra_archives:
        if not Path(archive).exists():
            raise UserError(f"no run folder or archive at {archive} (--extra-archives)")
        if Path(archive).resolve() == Path(cfg.archive).resolve():
            raise UserError(f"--extra-archives {archive} is the first archive")
    if len(set(prefixes)) != len(prefixes):
        raise UserError(f"--extra-archives need distinct folder names, got {', '.join(prefixes)}")


def load_dataset(cfg: LearnConfig, files: list[Path] | None = None) -> OfflineDataset:
    """The data set of ``cfg.archive`` (only ``files`` if given: the finished segments), plus the rows
    of ``cfg.extra_archives``."""
    dcfg = DatasetConfig(val_fraction=cfg.val_fraction, test_fraction=cfg.test_fraction,
                         max_transitions=cfg.max_transitions, memmap_dir=cfg.memmap_dir)
    if files is None and cfg.extra_archives:
        cols, data_hash = merged_columns(cfg)
        return OfflineDataset.from_columns(cols, dcfg, data_hash)
    if files is None:
        return OfflineDataset.from_archive(cfg.archive, dcfg, select=cfg.select)
    if not files:
        raise UserError(f"{cfg.archive} has no finished segments yet")
    parts, hashes = [], []
    for f in files:
        cols, h = load_columns(f, select=cfg.select)
        parts.append(cols)
        hashes.append(h)
    keys = set.intersection(*(set(p) for p in parts))
    cols = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    import hashlib

    data_hash = "sha256:" + hashlib.sha256("\n".join(hashes).encode()).hexdigest()
    return OfflineDataset.from_columns(cols, dcfg, data_hash)


def steps_for(cfg: LearnConfig, variant: str) -> int:
    """Gradient steps for ``variant``: ``--dreamer-steps`` for the dreamer heads, else ``--steps``."""
    return cfg.dreamer_steps if variant == "dreamer" and cfg.dreamer_steps is not None else cfg.steps


def _train_config(cfg: LearnConfig, variant: str = "") -> TrainConfig:
    return TrainConfig(steps=steps_for(cfg, variant), batch_size=cfg.batch_size, lr=cfg.lr, eval_every=cfg.eval_every,
                       seed=cfg.seed, device=cfg.device, hidden=cfg.hidden)


def _publish(cfg: LearnConfig, trainer: Trainer, ds: OfflineDataset, ctx: ddp.DistContext, t0: float) -> Path:
    variant = trainer.task.variant
    final = trainer.history[-1]
    train_cfg: dict[str, Any] = {
        "train": asdict(_train_config(cfg, variant)),
        "seed": cfg.seed,
        "archive": str(cfg.archive),
        "extra_archives": [str(a) for a in cfg.extra_archives],
        "clone_extra": cfg.clone_extra,
        "value_fall_cost": cfg.value_fall_cost,
        "max_transitions": cfg.max_transitions,
        "rollout_horizon": cfg.rollout_horizon,
        "init_from": None if cfg.init_from is None else str(cfg.init_from),
        "n_train": len(ds.index["train"]),
        "n_val": len(ds.index["val"]),
        "n_test": len(ds.index["test"]),
        "episodes_train": ds.num_episodes("train"),
        "split": {"val_fraction": cfg.val_fraction, "test_fraction": cfg.test_fraction,
                  "seed": ds.cfg.split_seed},
        "world_size": ctx.world_size,
        "obs_dim": ds.obs_dim,
        "dt": ds.dt,
    }
    metrics = {k: v for k, v in final.items() if k not in ("iteration", "samples", "wall_s")}
    metrics["iterations"] = final["iteration"]
    metrics["n_train"] = float(len(ds.index["train"]))
    return save_checkpoint(
        cfg.checkpoints, variant, trainer.task.model, trainer.model_cfg_dict(), train_config=train_cfg,
        data_hash=ds.data_hash, samples=trainer.samples, wall_time_s=time.monotonic() - t0, metrics=metrics,
        extra_files={"metrics.csv": trainer.csv_bytes()},
    )


def _report(path: Path, trainer: Trainer) -> None:
    final = trainer.history[-1]
    line = {"variant": trainer.task.variant, "checkpoint": str(path),
            **{k: round(v, 6) for k, v in final.items()}}
    print(json.dumps(line), flush=True)


def _init_from(task: Any, path: Path) -> None:
    """Load a verified checkpoint's weights (and normalisation buffers) into ``task.model``."""
    from learners.store import load_checkpoint

    ck = load_checkpoint(path)
    if ck.variant != task.variant:
        raise UserError(f"--init-from {path} is a {ck.variant} checkpoint, not {task.variant}")
    task.model.load_state_dict(ck.state_dict)


def clone_collectors(cfg: LearnConfig, ds: OfflineDataset) -> tuple[str, ...] | None:
    """The collectors whose ``policy_action`` π_θ imitates: None (all) unless ``--no-clone-extra``."""
    if cfg.clone_extra or not cfg.extra_archives:
        return None
    extra = tuple(f"{extra_prefix(a)}." for a in cfg.extra_archives)
    return tuple(c for c in ds.collectors if not c.startswith(extra))


def train_one(cfg: LearnConfig, variant: str, ds: OfflineDataset, ctx: ddp.DistContext) -> Path | None:
    """Train ``variant`` for :func:`steps_for` steps; rank 0 writes the checkpoint (returns its directory)."""
    torch.manual_seed(cfg.seed)
    t0 = time.monotonic()
    task = make_task(variant, ds, hidden=cfg.hidden, rollout_horizon=cfg.rollout_horizon,
                     clone_collectors=clone_collectors(cfg, ds), value_fall_cost=cfg.value_fall_cost)
    if cfg.init_from is not None:
        _init_from(task, cfg.init_from)
    torch.manual_seed(cfg.seed * 1000 + ctx.rank)  # per-rank sampling stream
    trainer = Trainer(task, ds, _train_config(cfg, variant), ctx)
    trainer.run(steps_for(cfg, variant), progress=cfg.progress)
    path = None
    if ctx.is_main:
        path = _publish(cfg, trainer, ds, ctx, t0)
        _report(path, trainer)
    ddp.barrier(ctx)
    return path


def follow(cfg: LearnConfig, variant: str, ctx: ddp.DistContext) -> list[Path]:
    """Train while the archive grows; publish every ``publish_every_s`` (and at the end)."""
    files = finished_files(cfg.archive)
    deadline = None if cfg.follow_max_s is None else time.monotonic() + cfg.follow_max_s
    while not files:
        if deadline is not None and time.monotonic() > deadline:
            raise UserError(f"{cfg.archive} got no finished segment within --follow-max-s")
        time.sleep(cfg.poll_s)
        files = finished_files(cfg.archive)
    ds = load_dataset(cfg, files)
    torch.manual_seed(cfg.seed)
    t0 = time.monotonic()
    task = make_task(variant, ds, hidden=cfg.hidden, rollout_horizon=cfg.rollout_horizon,
                     value_fall_cost=cfg.value_fall_cost)
    torch.manual_seed(cfg.seed * 1000 + ctx.rank)
    trainer = Trainer(task, ds, _train_config(cfg, variant), ctx)
    seen = _fingerprint(files)
    last_poll = last_pub = time.monotonic()
    published: list[Path] = []
    try:
        while True:
            trainer.run(cfg.eval_every, progress=False)
            now = time.monotonic()
            stop = ddp.broadcast_flag(ctx, deadline is not None and now > deadline)
            if now - last_poll >= cfg.poll_s or stop:
                last_poll = now
                files = finished_files(cfg.archive)
                changed = ddp.broadcast_flag(ctx, _fingerprint(files) != seen)
                if changed:
                    seen = _fingerprint(files)
                    ds = load_dataset(cfg, files)
                    trainer.set_dataset(ds)
                    if ctx.is_main:
                        print(f"loco learn: data set now {len(ds)} transitions ({len(files)} segments)",
                              file=sys.stderr, flush=True)
            if ctx.is_main and (now - last_pub >= cfg.publish_every_s or stop):
                last_pub = now
                path = _publish(cfg, trainer, ds, ctx, t0)
                published.append(path)
                _report(path, trainer)
            if stop:
                break
    except KeyboardInterrupt:
        if ctx.is_main:
            path = _publish(cfg, trainer, ds, ctx, t0)
            published.append(path)
            _report(path, trainer)
    return published


def run(cfg: LearnConfig) -> list[Path]:
    """Everything ``loco learn`` does, callable from Python (returns the checkpoint directories)."""
    if cfg.all == (cfg.variant is not None):
        raise UserError("give exactly one of --variant NAME or --all")
    variants = list(LEARN_VARIANTS) if cfg.all else [str(cfg.variant)]
    bad = [v for v in variants if v not in (*LEARN_VARIANTS, *ABLATIONS)]
    if bad:
        raise UserError(f"unknown variant {bad[0]!r}; choose one of {', '.join(LEARN_VARIANTS)}")
    if not Path(cfg.archive).exists():
        raise FileNotFoundError(f"no run folder or archive at {cfg.archive}")
    if cfg.checkpoints is None:
        cfg = replace(cfg, checkpoints=sub(cfg.archive, "checkpoints"))
    check_extra_archives(cfg)
    writable_dir(cfg.checkpoints)  # an unwritable checkpoint root fails now, not after training
    check_device(cfg.device)
    if cfg.steps < 1 or cfg.batch_size < 1 or cfg.eval_every < 1 or (cfg.dreamer_steps or 1) < 1:
        raise UserError("--steps, --dreamer-steps, --batch-size and --eval-every must be >= 1")
    check_value_fall_cost(cfg.value_fall_cost)  # before any data is read
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ctx = ddp.init()
    try:
        if cfg.follow:
            if len(variants) != 1:
                raise UserError("--follow trains one --variant")
            return follow(cfg, variants[0], ctx)
        ds = load_dataset(cfg)
        out = []
        for v in variants:
            p = train_one(cfg, v, ds, ctx)
            if p is not None:
                out.append(p)
        return out
    finally:
        ddp.shutdown(ctx)


@entry_point("loco learn")
def main(argv: list[str]) -> int:
    """``loco learn`` entry point."""
    argv = rewrite_deprecated(argv, "loco learn", positional=("--archive",))
    cfg = parse(LearnConfig, argv, "loco learn", description=__doc__.split("\n\n")[0])
    run(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
