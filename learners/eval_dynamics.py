"""``loco eval-dynamics``: compare the dynamics variants on held-out test episodes (the orchestrator).

For every variant and seed (the newest checkpoint of each ``(variant, seed)`` trained on the full data,
i.e. without ``--max-transitions``; with ``--budget-roots`` also those of other step budgets, named
``<variant>#<label>``) it measures, on the *test* episodes of the archive, on the same windows:

* **loss curves** from each checkpoint's ``metrics.csv`` (``loss_curves.png``);
* **k-step open-loop error** for k in ``--horizons`` (:mod:`learners.kstep`): every model fed what it is
  registered to take (the logged torque, or the logged action for the action-fed variants), and every
  torque-fed full-state model also driven by the PD actuator at its own predicted state
  (``<variant>@actuator``, how the planner uses it). Per k: the capped mean over *all* windows
  (``state_err_mean``, a diverged window counted at :data:`learners.kstep.STATE_ERR_CAP`), the median,
  the diverged share, and the finite-window mean ``state_err`` of earlier reports (``kstep.csv``,
  ``kstep_error.png``);
* **paired comparisons** (:mod:`learners.paired`): every model against every budget of ``--reference``
  (default ``bnn_act``), per k, the mean paired per-window difference of the capped ``state_err`` with a
  95 % CI from a bootstrap over test episodes (``paired.csv``);
* **physical consistency** of the full-state LNNs (:mod:`learners.physics_eval`): learned ``M(q)``
  against MuJoCo's at test states and at out-of-distribution poses, SPD share, energy balance
  (``physics.csv``), and whether MuJoCo's own ``M, c, g`` explain the data (``exact_structure``);
* **sample efficiency** (``--sample-efficiency``): one-step test error and the capped 25- and 50-step
  state errors vs the number of training transitions, from ``--max-transitions`` checkpoints or trained
  here with ``--se-steps`` (``sample_efficiency.csv``, ``sample_efficiency.png``).

Everything is also in ``eval.json``, with the claims checked against the numbers
(:mod:`learners.eval_report`): the earlier ``lnn_fd`` vs ``bnn`` ones, and issue 21's ``lnn_fd_act`` vs
``bnn_act`` margin at k = 25 / 50 / 100 with its CI, data efficiency and mass-matrix error.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
import tyro
from tqdm import tqdm
from tyro.conf import Positional

from learners.dataset import DatasetConfig, OfflineDataset, dynamics_batch
from learners.devices import check_device
from learners.eval_report import _claims, _figures, _read_curve, _write_csv, act_claims, summarise
from learners.kstep import (  # re-exported: the k-step evaluation lives in learners.kstep
    BASE_POS_CAP,
    DRIVES,  # noqa: F401
    STATE_ERR_CAP,
    ObsScales,
    _obs_kstep,  # noqa: F401
    _obs_rollout,  # noqa: F401
    _safe_rollout,  # noqa: F401
    capped,
    kstep_errors,
    obs_scales,
    state_scales,
    true_windows,
)
from learners.paired import paired_bootstrap
from learners.physics_eval import (  # re-exported: the physics checks live in learners.physics_eval
    OOD_POSES,  # noqa: F401
    exact_structure_check,
    mass_errors_at,  # noqa: F401
    ood_mass_checks,
    ood_states,  # noqa: F401
    physics_checks,
)
from learners.registry import EVAL_VARIANTS as VARIANTS
from learners.registry import LNN_FULL, OBS_VARIANTS, input_of
from learners.store import MANIFEST_FILE, load_checkpoint, versions
from pipeline.archive.select import CollectorSelection
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.runfolder import rewrite_deprecated, sub
from schemas.manifest import CheckpointManifest


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate dynamics checkpoints on the test episodes of an archive."""

    archive: Annotated[Positional[Path], tyro.conf.arg(metavar="RUN")]
    """The run folder (or .mcap / .npz archive) the checkpoints were trained on."""
    checkpoints: Path | None = None
    """Checkpoint root (default ``<run>/checkpoints``)."""
    variants: tuple[str, ...] = VARIANTS
    """Dynamics variants to evaluate."""
    seeds: tuple[int, ...] | None = None
    """Seeds to evaluate (default: every seed found)."""
    out: Path | None = None
    """Output directory: JSON, CSV, PNG (default ``<run>/eval``)."""
    horizons: tuple[int, ...] = (1, 5, 10, 25, 50, 100)
    """Open-loop horizons k."""
    max_windows: int = 256
    """Test windows per evaluation (evenly spread)."""
    physics_states: int = 128
    """Test states for the mass-matrix and energy checks (0: skip the physics checks, OOD M(q) included)."""
    sample_efficiency: bool = False
    """Also measure error vs training-set size (training where no checkpoint exists)."""
    sizes: tuple[int, ...] = (1000, 10000, 100000)
    """Training-set sizes for --sample-efficiency (capped at the available training data, which is
    always added as the largest size)."""
    se_steps: int = 500
    """Gradient steps per (variant, seed, size) trained by --sample-efficiency."""
    se_train: bool = True
    """With --sample-efficiency, train the (variant, seed, size) points that have no checkpoint
    (``--no-se-train``: leave them out)."""
    se_batch_size: int = 256
    """Batch size of those runs."""
    hidden: int = 256
    """Hidden width of those runs."""
    device: str = "cpu"
    """Torch device for evaluation and --sample-efficiency training."""
    select: Annotated[CollectorSelection, tyro.conf.OmitArgPrefixes] = field(default_factory=CollectorSelection)
    """Which collectors of the archive to evaluate on (``--collectors`` / ``--exclude-collectors``)."""
    exact_structure: bool = True
    """Also check how well MuJoCo's own M, c, g with F = 0 explain the test accelerations."""
    budget_roots: tuple[str, ...] = ()
    """More checkpoint roots as ``LABEL=ROOT`` (e.g. ``3000=ckpt_3000``: the same variants at another step
    budget); their models are named ``<variant>#<LABEL>`` and compared on the same windows."""
    reference: str = "bnn_act"
    """Variant every other model is paired against (the episode-bootstrap CIs of ``paired``), at every
    budget it has."""
    actuator_drive: bool = True
    """Also score every torque-fed full-state model driven by the PD actuator at its own predicted state
    (``<variant>@actuator``; the planner's use), beside the open-loop logged-torque score."""
    n_boot: int = 2000
    """Bootstrap replicates of the paired comparison."""


# ----------------------------------------------------------------------------- discovery


@dataclass(frozen=True)
class Found:
    """One checkpoint on disk."""

    variant: str
    version: int
    seed: int
    max_transitions: int | None
    n_train: int
    path: Path
    manifest: CheckpointManifest


def discover(root: Path, variants: tuple[str, ...]) -> list[Found]:
    """Every checkpoint of ``variants`` under ``root``."""
    out = []
    for v in variants:
        for ver in versions(root, v):
            d = Path(root) / v / str(ver)
            try:
                m = CheckpointManifest.from_json((d / MANIFEST_FILE).read_text())
            except Exception:
                continue
            c = m.config
            out.append(Found(v, ver, int(c.get("seed", 0)), c.get("max_transitions"), int(c.get("n_train", 0)), d, m))
    return out


def main_checkpoints(found: list[Found], seeds: tuple[int, ...] | None) -> dict[tuple[str, int], Found]:
    """Newest full-data checkpoint per (variant, seed)."""
    best: dict[tuple[str, int], Found] = {}
    for f in found:
        if f.max_transitions is not None or (seeds is not None and f.seed not in seeds):
            continue
        key = (f.variant, f.seed)
        if key not in best or f.version > best[key].version:
            best[key] = f
    return best


@torch.no_grad()
def one_step_obs_error(model: Any, variant: str, ds: OfflineDataset, obs: ObsScales, split: str = "test",
                       max_rows: int = 8192) -> float:
    """One-step error on the dynamic observation columns, ``mean(((o' - o_next) / std(do))^2)`` (the
    observation analogue of ``val_state_err``); state models through
    :func:`learners.obs_space.obs_from_state`, NaN for ``lnn_com``."""
    from learners.obs_space import obs_from_state

    if variant == "lnn_com":
        return float("nan")
    td = ds.split(split)
    n = int(td.batch_size[0])
    if n > max_rows:
        td = td[torch.linspace(0, n - 1, max_rows).round().long()]
    idx = list(obs.layout.dynamic)
    target = td["next", "observation"].double()[:, idx]
    model = model.double()
    if variant in OBS_VARIANTS:
        pred = model(td["observation"].double(), td["action"].double())[:, idx]
    else:
        b = dynamics_batch(td, variant).to(torch.float64)
        pred = obs_from_state(*model.step(b.q, b.qd, b.u), obs.layout)
    return float(((pred - target) / obs.dobs_std).square().mean(1).mean())


@torch.no_grad()
def one_step_error(model: Any, variant: str, ds: OfflineDataset, split: str = "test", max_rows: int = 8192) -> float:
    """One-step normalised next-state error (``val_state_err`` of :mod:`learners.train`) on a split
    (NaN for an observation model, which has no state)."""
    if variant in OBS_VARIANTS:
        return float("nan")
    td = ds.split(split)
    n = int(td.batch_size[0])
    if n > max_rows:
        td = td[torch.linspace(0, n - 1, max_rows).round().long()]
    st = ds.model_stats(variant)
    b = dynamics_batch(td, variant).to(torch.float64)
    model = model.double()
    qn, qdn = model.step(b.q, b.qd, b.u)
    err = ((qn - b.q_next) / st["dq_std"].double()).square().mean(1)
    err += ((qdn - b.qd_next) / st["dqd_std"].double()).square().mean(1)
    return float(err.mean())


# ----------------------------------------------------------------------------- sample efficiency


def sample_efficiency(cfg: EvalConfig, found: list[Found], seeds: list[int], full: OfflineDataset,
                      win: dict[str, torch.Tensor], q_std: torch.Tensor, qd_std: torch.Tensor,
                      obs: ObsScales | None = None) -> list[dict[str, Any]]:
    """Test errors vs training-set size (one-step error and the k = min(25, max horizon) state error);
    trains where no ``--max-transitions`` checkpoint exists."""
    from learners.train import TrainConfig, Trainer, make_task

    n_full = len(full.index["train"])
    sizes = sorted({s for s in cfg.sizes if s < n_full} | {n_full})
    have = {(f.variant, f.seed, f.max_transitions): f for f in sorted(found, key=lambda f: f.version)}
    rows = []
    for v in cfg.variants:
        for seed in seeds:
            for size in sizes:
                f = have.get((v, seed, None if size == n_full else size))
                if f is not None:
                    model, source = load_checkpoint(f.path).build(), str(f.path)
                elif not cfg.se_train:
                    continue
                else:
                    ds = OfflineDataset(full.td, full.collectors, full.episode_keys, full.data_hash,
                                        DatasetConfig(val_fraction=full.cfg.val_fraction,
                                                      test_fraction=full.cfg.test_fraction,
                                                      max_transitions=size), full.dt)
                    torch.manual_seed(seed)
                    task = make_task(v, ds, hidden=cfg.hidden)
                    torch.manual_seed(seed * 1000)
                    tr = Trainer(task, ds, TrainConfig(steps=cfg.se_steps, batch_size=cfg.se_batch_size,
                                                       eval_every=max(1, cfg.se_steps), seed=seed, device=cfg.device,
                                                       hidden=cfg.hidden))
                    tr.run(cfg.se_steps, progress=False)
                    model, source = task.model.cpu().eval(), f"trained {cfg.se_steps} steps"
                k = min(25, int(win["u"].shape[1]))
                k2 = min(50, int(win["u"].shape[1]))
                kk = {int(r["k"]): r for r in kstep_errors(model, v, win, (k, k2), q_std, qd_std, obs)}
                nan = float("nan")
                rows.append({"variant": v, "seed": seed, "n_train": size, "source": source,
                             "test_one_step_err": one_step_error(model, v, full), "k": k,
                             "state_err_k": kk[k].get("state_err_mean", nan),
                             "state_err_k_median": kk[k].get("state_err_median", nan),
                             "diverged_k": kk[k]["diverged"], "base_pos_err_k": kk[k].get("base_pos_err_mean", nan),
                             "k2": k2, "state_err_k2": kk[k2].get("state_err_mean", nan)})
                if obs is not None:
                    rows[-1]["test_one_step_obs_err"] = one_step_obs_error(model, v, full, obs)
                    rows[-1]["obs_err_k"] = kk[k]["obs_err"]
                print(json.dumps({"sample_efficiency": rows[-1]}), file=sys.stderr, flush=True)
    return rows


def _roots(cfg: EvalConfig) -> list[tuple[str, Path]]:
    """``[("", main root), (label, root), ...]`` from ``--checkpoints`` and ``--budget-roots``."""
    out: list[tuple[str, Path]] = [("", Path(cfg.checkpoints or "."))]
    for item in cfg.budget_roots:
        label, sep, root = item.partition("=")
        if not sep or not label or not root or "#" in label or "@" in label:
            raise UserError(f"--budget-roots takes LABEL=ROOT (label without # or @), got {item!r}")
        if not Path(root).is_dir():
            raise FileNotFoundError(f"no checkpoint root at {root} (--budget-roots {item})")
        out.append((label, Path(root)))
    return out


def model_name(variant: str, budget: str = "", drive: str = "input") -> str:
    """How a scored model is named in ``eval.json``: ``<variant>[#<budget>][@actuator]``."""
    return variant + (f"#{budget}" if budget else "") + ("@actuator" if drive == "actuator" else "")


def drives_for(variant: str, actuator_drive: bool = True) -> tuple[str, ...]:
    """The drives a variant is scored under: its registered input, plus the actuator in the loop for the
    torque-fed full-state models."""
    if actuator_drive and variant not in OBS_VARIANTS and variant != "lnn_com" and input_of(variant) == "torque":
        return ("input", "actuator")
    return ("input",)


def paired_table(per_window: dict[str, dict[int, dict[int, np.ndarray]]], episode: np.ndarray, reference: str,
                 n_boot: int = 2000) -> list[dict[str, Any]]:
    """Every scored model against every budget of ``reference`` at every k: :func:`learners.paired.paired_bootstrap`
    of the capped per-window ``state_err`` (mean over each model's seeds), ``a`` the model, ``b`` the reference.

    Args:
        per_window: model name -> seed -> k -> Shape (W,) capped per-window state errors.
        episode: Shape (W,) test episode of each window.
    """
    refs = [m for m in per_window if m.split("#")[0] == reference]
    rows = []
    for ref in refs:
        for m in per_window:
            if m == ref:
                continue
            ks = sorted(set.intersection(*(set(d) for d in per_window[m].values()),
                                         *(set(d) for d in per_window[ref].values())))
            for k in ks:
                a = np.stack([d[k] for d in per_window[m].values()])
                b = np.stack([d[k] for d in per_window[ref].values()])
                rows.append({"a": m, "b": ref, "k": k, "seeds_a": len(a), "seeds_b": len(b),
                             **paired_bootstrap(a, b, episode, n_boot=n_boot, seed=k)})
    return rows


def evaluate(cfg: EvalConfig) -> dict[str, Any]:
    """Everything ``loco eval-dynamics`` does; returns the ``eval.json`` content."""
    bad = [v for v in cfg.variants if v not in VARIANTS]
    if bad:
        raise UserError(f"unknown dynamics variant {bad[0]!r}; choose from {', '.join(VARIANTS)}")
    if cfg.physics_states < 0:
        raise UserError(f"--physics-states must be >= 0 (0 skips the physics checks), got {cfg.physics_states}")
    cfg = replace(cfg, checkpoints=cfg.checkpoints or sub(cfg.archive, "checkpoints"),
                  out=cfg.out or sub(cfg.archive, "eval"))
    check_device(cfg.device)
    if not Path(cfg.checkpoints).is_dir():
        raise FileNotFoundError(f"no checkpoint root at {cfg.checkpoints}; train with `loco learn {cfg.archive} --all`")
    roots = _roots(cfg)
    found = discover(cfg.checkpoints, cfg.variants)
    chosen = main_checkpoints(found, cfg.seeds)
    scored: dict[tuple[str, int], tuple[str, str, Found]] = {}  # (name, seed) -> (variant, budget, checkpoint)
    for label, root in roots:
        at_root = chosen if not label else main_checkpoints(discover(root, cfg.variants), cfg.seeds)
        for (v, seed), f in at_root.items():
            scored[(model_name(v, label), seed)] = (v, label, f)
    if not scored and not cfg.sample_efficiency:  # nothing at all: the one error line, no warnings before it
        raise UserError(f"no full-data checkpoints of {', '.join(cfg.variants)} under {cfg.checkpoints}")
    for v in cfg.variants:  # requested but absent: one line each, never a silent skip
        if not any(cv == v for cv, _ in chosen):
            print(f"loco eval-dynamics: warning: no full-data {v} checkpoint under {cfg.checkpoints}; {v} skipped "
                  f"(train it with `loco learn {cfg.archive} --variant {v}`)", file=sys.stderr, flush=True)
    first = next(iter(scored.values()))[2] if scored else None
    split_cfg = first.manifest.config.get("split", {}) if first is not None else {}
    ds = OfflineDataset.from_archive(cfg.archive, DatasetConfig(val_fraction=split_cfg.get("val_fraction", 0.1),
                                                               test_fraction=split_cfg.get("test_fraction", 0.1)),
                                     select=cfg.select)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    hmax = max(cfg.horizons)
    win = true_windows(ds, hmax, cfg.max_windows)
    q_std, qd_std = state_scales(ds)
    try:
        obs = obs_scales(ds)
    except UserError as err:  # not the project's observation: no obs_err, and no bnn_obs
        if any(v in OBS_VARIANTS for v, _ in chosen):
            raise
        obs = None
        print(f"loco eval-dynamics: warning: {err}; obs_err left out", file=sys.stderr, flush=True)

    kstep: list[dict[str, Any]] = []
    physics: list[dict[str, Any]] = []
    curves: dict[tuple[str, int], list[dict[str, float]]] = {}
    warnings: list[str] = []
    per_window: dict[str, dict[int, dict[int, np.ndarray]]] = defaultdict(dict)
    bar = tqdm(sorted(scored.items()), desc="eval-dynamics", unit="ckpt", disable=None, dynamic_ncols=True)
    for (name, seed), (v, label, f) in bar:
        bar.set_postfix_str(f"{name} seed {seed}")
        if f.manifest.data_hash != ds.data_hash:
            warnings.append(f"{f.path}: trained on data {f.manifest.data_hash[:19]}, evaluating on {ds.data_hash[:19]}")
        model = load_checkpoint(f.path).build()
        curves[(name, seed)] = _read_curve(f.path)
        for drive in drives_for(v, cfg.actuator_drive):
            pw: dict[int, dict[str, torch.Tensor]] = {}
            m = model_name(v, label, drive)
            for row in kstep_errors(model, v, win, cfg.horizons, q_std, qd_std, obs, drive=drive, per_window=pw):
                kstep.append({"variant": v, "model": m, "budget": label, "drive": drive, "seed": seed,
                              "version": f.version, **row})
            if v not in OBS_VARIANTS and v != "lnn_com":
                per_window[m][seed] = {k: capped(e["state_err"], STATE_ERR_CAP).numpy() for k, e in pw.items()}
        if v in LNN_FULL and cfg.physics_states > 0:
            physics.append({"variant": v, "model": name, "seed": seed, "version": f.version,
                            **physics_checks(model, ds, cfg.physics_states), **ood_mass_checks(model)})
        print(json.dumps({"evaluated": name, "seed": seed, "checkpoint": str(f.path)}), file=sys.stderr, flush=True)
    seeds = sorted({s for _, s in chosen}) or list(cfg.seeds or (0,))
    se = sample_efficiency(cfg, found, seeds, ds, win, q_std, qd_std, obs) if cfg.sample_efficiency else []
    paired = paired_table(per_window, win["episode"].numpy(), cfg.reference, cfg.n_boot)

    _write_csv(out / "kstep.csv", kstep)
    _write_csv(out / "physics.csv", physics)
    _write_csv(out / "sample_efficiency.csv", se)
    _write_csv(out / "paired.csv", paired)
    figures = _figures(out, curves, kstep, se)
    main_rows = [r for r in kstep if r["model"] == r["variant"]]  # the main budget, registered input
    main_physics = [r for r in physics if r["model"] == r["variant"]]
    result = {
        "archive": str(cfg.archive),
        "data_hash": ds.data_hash,
        "test_episodes": ds.num_episodes("test"),
        "test_transitions": len(ds.index["test"]),
        "train_transitions": len(ds.index["train"]),
        "windows": int(win["q"].shape[0]),
        "window_episodes": int(torch.unique(win["episode"]).numel()),
        "protocol": {"horizons": list(cfg.horizons), "max_windows": cfg.max_windows, "window_stride": max(1, hmax // 2),
                     "state_err_cap": STATE_ERR_CAP, "base_pos_cap": BASE_POS_CAP, "n_boot": cfg.n_boot,
                     "reference": cfg.reference,
                     "mean": "state_err_mean: mean over all windows, each window's state_err capped at state_err_cap, "
                             "a diverged window counted at the cap; state_err: mean over finite windows only",
                     "paired": "per-window capped state_err, mean over seeds; a - b; 95% percentile CI of a "
                               "bootstrap over test episodes"},
        "checkpoints": {f"{n}/seed{s}": str(f.path) for (n, s), (_v, _l, f) in sorted(scored.items())},
        "kstep": kstep,
        "physics": physics,
        "sample_efficiency": se,
        "paired": paired,
        "exact_structure": exact_structure_check(ds) if cfg.exact_structure else {},
        "summary": summarise(kstep, physics, se),
        "claims": {**_claims(main_rows, se, main_physics), **act_claims(paired, kstep, se, physics)},
        "figures": figures,
        "warnings": warnings,
    }
    tmp = out / ".eval.json.tmp"
    tmp.write_text(json.dumps(result, indent=2, default=float) + "\n")
    tmp.replace(out / "eval.json")
    return result


@entry_point("loco eval-dynamics")
def main(argv: list[str]) -> int:
    """``loco eval-dynamics`` entry point: writes ``<out>/eval.json`` and prints the claims."""
    argv = rewrite_deprecated(argv, "loco eval-dynamics", positional=("--archive",))
    cfg = parse(EvalConfig, argv, "loco eval-dynamics", description=__doc__.split("\n\n")[0])
    if not Path(cfg.archive).exists():
        raise FileNotFoundError(f"no run folder or archive at {cfg.archive}")
    result = evaluate(cfg)
    print(json.dumps({"out": str(cfg.out or sub(cfg.archive, "eval")), "claims": result["claims"]}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
