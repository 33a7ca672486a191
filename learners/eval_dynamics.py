"""``loco eval-dynamics``: compare the dynamics variants on held-out test episodes.

For every variant and seed (the newest checkpoint of each ``(variant, seed)`` trained on the full
data, i.e. without ``--max-transitions``) it measures, on the *test* episodes of the archive:

* **loss curves**: normalised validation dynamics loss vs iteration, read from each checkpoint's
  ``metrics.csv`` (``loss_curves.png``, log scale);
* **k-step open-loop error** for k in ``--horizons``: from the true state at the start of a window,
  roll the model forward feeding the *logged* torques, and compare with the logged states, all in the
  heading frame of the window start. Reported per k: base position error (m, Euclidean), base
  orientation error (rad, norm of the wrapped rpy difference), joint angle RMSE (rad), and
  ``state_err``, the RMS over all 36 numbers of ``(pred - true) / std`` with the training split's
  state stds (:func:`state_scales`). ``lnn_com`` predicts only the CoM pose/twist (its context --
  joint angles, velocities, torques -- is fed from the log), so its position / orientation errors
  are those of the CoM pose and its joint / state errors are NaN. A rollout that blows up
  (non-finite or > 1e3) is counted in ``diverged`` and excluded from the means (``kstep.csv``,
  ``kstep_error.png``);
* **physical consistency** (full-state LNNs): the learned ``M(q)`` against MuJoCo's true mass matrix in
  the same q coordinates *at the canonical q* (yaw = 0; M depends on yaw through the free joint's
  world-frame linear velocity), as relative Frobenius error (whole matrix and joint block), the share
  of test states where the learned M is SPD, and the energy balance over one step: the change of the
  learned energy ``E = 1/2 qd^T M qd + V`` against the work of the logged joint torques
  ``tau . (qd_j + qd_j') / 2 * dt``; MuJoCo's own energy change gives the reference residual (contacts
  and joint damping also do work) (``physics.csv``);
* **sample efficiency** (``--sample-efficiency``): one-step test error and 25-step state error vs the
  number of training transitions, from checkpoints trained with ``loco learn --max-transitions N`` or,
  where none exists, by training each variant at each size with ``--se-steps`` steps
  (``sample_efficiency.csv``, ``sample_efficiency.png``); the k-step column is ``state_err_k`` at
  k = min(25, max horizon).

Everything is also in ``eval.json``, with the two claims of the issue checked against the numbers:
``lnn_fd``'s 25-step state error at least 40 % below ``bnn``'s, and ``lnn_fd`` reaching ``bnn``'s
full-data one-step error with a tenth of the data.
"""

from __future__ import annotations

import csv
import json
import math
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

from learners.dataset import DatasetConfig, OfflineDataset, dynamics_batch, split_state
from learners.devices import check_device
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


# ----------------------------------------------------------------------------- physics


def physics_checks(model: Any, ds: OfflineDataset, n_states: int) -> dict[str, float]:
    """Mass-matrix error, SPD share and energy balance of a full-state LNN on test states
    (``n_states`` >= 1)."""
    import mujoco

    if n_states < 1:
        raise UserError(f"physics checks need at least one test state, got {n_states}")

    from pipeline.sim.scene import build_model
    from pipeline.sim.state import mass_matrix_q, q_to_qpos, qd_to_qvel

    td = ds.split("test")
    n = int(td.batch_size[0])
    td = td[torch.linspace(0, n - 1, min(n, n_states)).round().long()]
    q, qd = split_state(td["state"].double())
    qn, qdn = split_state(td["next", "state"].double())
    mj = build_model()
    mj.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    data = mujoco.MjData(mj)
    m_true, e0, e1 = [], [], []
    for i in range(len(q)):
        data.qpos[:] = q_to_qpos(q[i].numpy())
        data.qvel[:] = qd_to_qvel(q[i].numpy(), qd[i].numpy())
        m_true.append(mass_matrix_q(mj, data))
        mujoco.mj_forward(mj, data)
        e0.append(float(data.energy.sum()))
        data.qpos[:] = q_to_qpos(qn[i].numpy())
        data.qvel[:] = qd_to_qvel(qn[i].numpy(), qdn[i].numpy())
        mujoco.mj_forward(mj, data)
        e1.append(float(data.energy.sum()))
    M_true = torch.as_tensor(np.stack(m_true))
    model = model.double()
    with torch.no_grad():
        M = model.mass_matrix(q)
        eig = torch.linalg.eigvalsh(M)
        rel = (M - M_true).flatten(1).norm(dim=1) / M_true.flatten(1).norm(dim=1)
        rel_j = (M[:, 6:, 6:] - M_true[:, 6:, 6:]).flatten(1).norm(dim=1) / M_true[:, 6:, 6:].flatten(1).norm(dim=1)
        de_model = model.energy(qn, qdn) - model.energy(q, qd)
    work = (td["torque"].double() * (qd[:, 6:] + qdn[:, 6:]) / 2).sum(1) * ds.dt
    de_true = torch.as_tensor(e1) - torch.as_tensor(e0)

    def corr(a: torch.Tensor, b: torch.Tensor) -> float:
        a, b = a - a.mean(), b - b.mean()
        d = float(a.norm() * b.norm())
        return float((a * b).sum()) / d if d > 0 else float("nan")

    from learners.models.go1_physics import nominal_mass_matrix

    M0 = torch.as_tensor(nominal_mass_matrix()).expand_as(M_true)
    rel0 = (M0 - M_true).flatten(1).norm(dim=1) / M_true.flatten(1).norm(dim=1)
    rel0_j = ((M0[:, 6:, 6:] - M_true[:, 6:, 6:]).flatten(1).norm(dim=1)
              / M_true[:, 6:, 6:].flatten(1).norm(dim=1))
    return {
        "mass_rel_frob": float(rel.mean()),
        "mass_rel_frob_joints": float(rel_j.mean()),
        "prior_rel_frob": float(rel0.mean()),
        "prior_rel_frob_joints": float(rel0_j.mean()),
        "spd_fraction": float((eig[:, 0] > 0).double().mean()),
        "min_eig": float(eig[:, 0].min()),
        "energy_residual_rms": float((de_model - work).square().mean().sqrt()),
        "energy_corr": corr(de_model, work),
        "true_energy_residual_rms": float((de_true - work).square().mean().sqrt()),
        "true_energy_corr": corr(de_true, work),
        "work_rms": float(work.square().mean().sqrt()),
        "states": float(len(q)),
    }


#: out-of-distribution configurations for the M(q) check: name -> (joint offset from nominal (12,),
#: base z, roll); small random perturbations are added per state (see :func:`ood_states`)
OOD_POSES: dict[str, tuple[tuple[float, ...], float, float]] = {
    "crouched": ((0.0, 0.5, -0.7) * 4, 0.17, 0.0),
    "leg_lifted": ((0.0, -0.6, 0.9) + (0.0,) * 9, 0.27, 0.0),
    "large_roll": ((0.0,) * 12, 0.27, 0.5),
}


def ood_states(n_per_pose: int = 16, seed: int = 0) -> dict[str, np.ndarray]:
    """Configurations outside an expert walking data set, Shape (n_per_pose, 18) per pose name, in the
    heading frame (x = y = yaw = 0): deep crouch, front-left leg lifted high, 0.5 rad roll; each with
    N(0, 0.05) rad joint noise."""
    from pipeline.sim import go1_constants as go1

    rng = np.random.default_rng(seed)
    out = {}
    for name, (dj, z, roll) in OOD_POSES.items():
        q = np.zeros((n_per_pose, 18))
        q[:, 2], q[:, 3] = z, roll
        q[:, 6:] = go1.NOMINAL_JOINTS + np.asarray(dj) + rng.normal(0, 0.05, (n_per_pose, 12))
        out[name] = q
    return out


def mass_errors_at(model: Any, q: np.ndarray) -> dict[str, float]:
    """Relative Frobenius error of the learned M against MuJoCo's at configurations q Shape (N, 18):
    whole matrix, joint block, and the same for the nominal-pose prior M0 as a reference."""
    from learners.models.go1_physics import mass_matrix_at, nominal_mass_matrix

    M_true = torch.as_tensor(np.stack([mass_matrix_at(x) for x in q]))
    with torch.no_grad():
        M = model.double().mass_matrix(torch.as_tensor(q))
    M0 = torch.as_tensor(nominal_mass_matrix()).expand_as(M_true)

    def rel(a: torch.Tensor, b: torch.Tensor) -> float:
        return float(((a - b).flatten(1).norm(dim=1) / b.flatten(1).norm(dim=1)).mean())

    return {"mass_rel_frob": rel(M, M_true), "mass_rel_frob_joints": rel(M[:, 6:, 6:], M_true[:, 6:, 6:]),
            "prior_rel_frob": rel(M0, M_true), "prior_rel_frob_joints": rel(M0[:, 6:, 6:], M_true[:, 6:, 6:])}


def ood_mass_checks(model: Any, n_per_pose: int = 16) -> dict[str, float]:
    """:func:`mass_errors_at` at each of :data:`OOD_POSES` (keys ``ood_<pose>_<metric>``)."""
    out = {}
    for name, q in ood_states(n_per_pose).items():
        for k, v in mass_errors_at(model, q).items():
            out[f"ood_{name}_{k}"] = v
    return out


def exact_structure_check(ds: OfflineDataset, n_states: int = 2000) -> dict[str, float]:
    """Can the contact-free Lagrangian structure represent the data? MuJoCo's own ``M, c, g`` in
    our coordinates with ``F = 0``: ``qdd = M_q^-1 (B u - (c + g)_q)`` at test states, against the
    measured accelerations (MuJoCo's ``qacc`` at the step start, converted, and the finite difference
    ``(qd_next - qd)/dt`` of the interval whose mean torque is logged). Reports R^2 (1 - SSE/SST,
    pooled over coordinates after dividing each by its std) on joints and base, also with MuJoCo's
    joint damping added to F (the only non-contact passive force of the model), and the share of
    states with at least one foot in contact when the archive logs it.

    Uses ``(c + g)_q = T^T (M Tdot qd + qfrc_bias)``, ``M_q = T^T M T`` (``qvel = T qd``).
    """
    import mujoco

    from pipeline.sim.scene import build_model
    from pipeline.sim.state import body_rate_matrix_dot, q_to_qpos, qd_to_qvel, velocity_map

    td = ds.split("test")
    n = int(td.batch_size[0])
    td = td[torch.linspace(0, n - 1, min(n, n_states)).round().long()]
    q, qd = (x.numpy() for x in split_state(td["state"].double()))
    _qn, qdn = (x.numpy() for x in split_state(td["next", "state"].double()))
    tau = td["torque"].double().numpy()
    qdd_meas = td["qdd"].double().numpy()
    qdd_fd = (qdn - qd) / ds.dt
    mj = build_model()
    data = mujoco.MjData(mj)
    pred, pred_damped = np.zeros_like(q), np.zeros_like(q)
    full = np.zeros((mj.nv, mj.nv))
    for i in range(len(q)):
        data.qpos[:] = q_to_qpos(q[i])
        data.qvel[:] = qd_to_qvel(q[i], qd[i])
        mujoco.mj_forward(mj, data)
        mujoco.mj_fullM(mj, data, full)
        T = velocity_map(q[i])
        tdot_qd = np.zeros(18)
        tdot_qd[3:6] = body_rate_matrix_dot(q[i, 3:6], qd[i, 3:6]) @ qd[i, 3:6]
        Mq = T.T @ full @ T
        cg = T.T @ (full @ tdot_qd + data.qfrc_bias)
        rhs = -cg
        rhs[6:] += tau[i]
        pred[i] = np.linalg.solve(Mq, rhs)
        damp = np.zeros(18)
        damp[6:] = -mj.dof_damping[6:] * qd[i, 6:]
        pred_damped[i] = np.linalg.solve(Mq, rhs + damp)

    def r2(p: np.ndarray, y: np.ndarray, cols: slice) -> float:
        sd = y[:, cols].std(0)
        sd[sd == 0] = 1.0
        e, c = (p[:, cols] - y[:, cols]) / sd, (y[:, cols] - y[:, cols].mean(0)) / sd
        return float(1 - (e**2).sum() / (c**2).sum())

    out = {"states": float(len(q))}
    for tag, y in (("qacc", qdd_meas), ("fd", qdd_fd)):
        for part, cols in (("joints", slice(6, 18)), ("base", slice(0, 6))):
            out[f"r2_{part}_{tag}"] = r2(pred, y, cols)
            out[f"r2_{part}_{tag}_damped"] = r2(pred_damped, y, cols)
    return out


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


# ----------------------------------------------------------------------------- output


def _read_curve(path: Path) -> list[dict[str, float]]:
    f = path / "metrics.csv"
    if not f.is_file():
        return []
    with open(f) as fh:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(fh)]


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(xs)) if xs else float("nan")


def _logy(ax: Any) -> None:
    """Log y-axis when the axis holds positive data (an all-NaN panel stays linear)."""
    ys = [y for line in ax.get_lines() for y in np.asarray(line.get_ydata(), float) if math.isfinite(y) and y > 0]
    if ys:
        ax.set_yscale("log")


def _figures(out: Path, curves: dict[tuple[str, int], list[dict[str, float]]], kstep: list[dict[str, Any]],
             se: list[dict[str, Any]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    colors: dict[str, Any] = {}

    def color(v: str) -> Any:
        if v not in colors:
            colors[v] = f"C{len(colors)}"
        return colors[v]

    fig, ax = plt.subplots(figsize=(6, 4))
    for (v, s), rows in sorted(curves.items()):
        it = [r["iteration"] for r in rows if r.get("val_loss_norm", 0) > 0]
        y = [r["val_loss_norm"] for r in rows if r.get("val_loss_norm", 0) > 0]
        if it:
            ax.plot(it, y, color=color(v), alpha=0.8, label=v if s == min(ss for vv, ss in curves if vv == v) else None)
    _logy(ax)
    ax.set_xlabel("iteration")
    ax.set_ylabel("normalised validation dynamics loss")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "loss_curves.png", dpi=120)
    plt.close(fig)
    made.append("loss_curves.png")

    with_obs = any("obs_err" in r for r in kstep)
    metrics = ("base_pos_err_mean", "base_rot_err", "state_err_mean", *(("obs_err",) if with_obs else ()))
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.4 * len(metrics), 4))
    for metric, ax in zip(metrics, axes):
        by: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
        for r in kstep:
            by[r.get("model", r["variant"])][r["k"]].append(r.get(metric, float("nan")))
        for v, d in by.items():
            ks = sorted(d)
            ys = [_mean(d[k]) for k in ks]
            if any(math.isfinite(y) for y in ys):
                ax.plot(ks, ys, "o-", color=color(v), label=v)
        ax.set_xlabel("k (steps)")
        ax.set_ylabel(metric)
        _logy(ax)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "kstep_error.png", dpi=120)
    plt.close(fig)
    made.append("kstep_error.png")

    if se:
        se_metrics = ("test_one_step_err", "state_err_k",
                      *(("test_one_step_obs_err", "obs_err_k") if any("obs_err_k" in r for r in se) else ()))
        fig, axes = plt.subplots(1, len(se_metrics), figsize=(5 * len(se_metrics), 4))
        for metric, ax in zip(se_metrics, axes):
            by2: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
            for r in se:
                by2[r["variant"]][r["n_train"]].append(r.get(metric, float("nan")))
            for v, d in by2.items():
                ns = sorted(d)
                ax.plot(ns, [_mean(d[n]) for n in ns], "o-", color=color(v), label=v)
            ax.set_xscale("log")
            _logy(ax)
            ax.set_xlabel("training transitions")
            ax.set_ylabel(metric)
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend()
        fig.tight_layout()
        fig.savefig(out / "sample_efficiency.png", dpi=120)
        plt.close(fig)
        made.append("sample_efficiency.png")
    return made


def _mean_std(xs: list[float]) -> dict[str, float]:
    """Mean and std (ddof 0) over the finite values, and how many there were."""
    ys = [x for x in xs if x is not None and math.isfinite(x)]
    return {"mean": float(np.mean(ys)) if ys else float("nan"), "std": float(np.std(ys)) if ys else float("nan"),
            "n": float(len(ys))}


def summarise(kstep: list[dict[str, Any]], physics: list[dict[str, Any]],
              se: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean +- std over seeds: k-step metrics per (variant, k), physics metrics per variant, sample
    efficiency per (variant, n_train)."""
    out: dict[str, Any] = {"kstep": {}, "physics": {}, "sample_efficiency": {}}
    def name(r: dict[str, Any]) -> str:
        return r.get("model", r["variant"])

    for r in kstep:
        key = f"{name(r)}/k{int(r['k'])}"
        if key in out["kstep"]:
            continue
        rows = [x for x in kstep if name(x) == name(r) and x["k"] == r["k"]]
        out["kstep"][key] = {m: _mean_std([x.get(m, float("nan")) for x in rows])
                             for m in ("state_err_mean", "state_err_median", "diverged", "state_err",
                                       "base_pos_err_mean", "base_pos_err_median", "base_pos_err", "base_rot_err",
                                       "joint_rmse", "obs_err")}
    for v in sorted({name(r) for r in physics}):
        rows = [x for x in physics if name(x) == v]
        keys = [k for k in rows[0] if k not in ("variant", "model", "seed", "version")]
        out["physics"][v] = {k: _mean_std([x.get(k, float("nan")) for x in rows]) for k in keys}
    for r in se:
        key = f"{r['variant']}/{r['n_train']}"
        if key in out["sample_efficiency"]:
            continue
        rows = [x for x in se if x["variant"] == r["variant"] and x["n_train"] == r["n_train"]]
        out["sample_efficiency"][key] = {m: _mean_std([x.get(m, float("nan")) for x in rows])
                                         for m in ("test_one_step_err", "state_err_k", "test_one_step_obs_err",
                                                   "obs_err_k")}
    return out


def _claims(kstep: list[dict[str, Any]], se: list[dict[str, Any]],
            physics: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The paper's / the issue's claims checked against the numbers (means over seeds)."""
    def at(v: str, k: int, metric: str) -> float:
        return _mean([r.get(metric, float("nan")) for r in kstep if r["variant"] == v and r["k"] == k])

    out: dict[str, Any] = {}
    b, f = at("bnn", 25, "state_err"), at("lnn_fd", 25, "state_err")
    if math.isfinite(b) and math.isfinite(f) and b > 0:
        red = 1 - f / b
        out["lnn_fd_vs_bnn_25_step"] = {"bnn_state_err": b, "lnn_fd_state_err": f, "reduction": red,
                                         "claim": ">= 0.40", "holds": bool(red >= 0.4)}
        bp, fp = at("bnn", 25, "base_pos_err"), at("lnn_fd", 25, "base_pos_err")
        out["lnn_fd_vs_bnn_25_step"]["base_pos_reduction"] = 1 - fp / bp if bp > 0 else float("nan")
    variants = sorted({r["variant"] for r in kstep})
    if math.isfinite(b) and b > 0:
        out["vs_bnn_25_step"] = {v: {"state_err": at(v, 25, "state_err"), "ratio_to_bnn": at(v, 25, "state_err") / b,
                                     "diverged": at(v, 25, "diverged")} for v in variants}
    m_err = _mean([r.get("mass_rel_frob", float("nan")) for r in (physics or []) if r["variant"] == "lnn_fd"])
    if math.isfinite(b) and math.isfinite(f) and b > 0:
        out["lnn_fd_within_10pct_of_bnn_and_M_err"] = {
            "ratio_to_bnn": f / b, "mass_rel_frob": m_err, "claim": "ratio <= 1.10 and M error <= 0.5",
            "holds": bool(f / b <= 1.1 and math.isfinite(m_err) and m_err <= 0.5)}
    c = at("lnn_contact", 25, "state_err")
    if math.isfinite(b) and math.isfinite(c) and b > 0:
        out["lnn_contact_vs_bnn_25_step"] = {"bnn_state_err": b, "lnn_contact_state_err": c, "reduction": 1 - c / b,
                                              "claim": ">= 0.40 (the paper's claim, the moonshot)",
                                              "holds": bool(1 - c / b >= 0.4)}
    obs_ks = sorted({int(r["k"]) for r in kstep if r["variant"] == "bnn_obs"})
    if obs_ks and any(r["variant"] == "bnn" for r in kstep):
        out["bnn_obs_vs_bnn_on_observation"] = {
            "metric": "obs_err: RMS over the dynamic observation columns of (pred - logged)/std, both models",
            **{f"k{k}": {"bnn": at("bnn", k, "obs_err"), "bnn_obs": at("bnn_obs", k, "obs_err"),
                         "ratio_bnn_obs_to_bnn": at("bnn_obs", k, "obs_err") / at("bnn", k, "obs_err"),
                         "bnn_obs_diverged": at("bnn_obs", k, "diverged")} for k in obs_ks}}
    ids = [r for r in kstep if r["variant"] == "lnn_id" and r["k"] == 25]
    if ids:
        bounded = [1 - r["diverged"] for r in ids]
        out["lnn_id_bounded_25_step"] = {"bounded_fraction_mean": float(np.mean(bounded)),
                                         "bounded_fraction_min": float(np.min(bounded)), "claim": ">= 0.95",
                                         "holds": bool(np.min(bounded) >= 0.95)}
    if se:
        def err(v: str, n: int, metric: str = "test_one_step_err") -> float:
            return _mean([r.get(metric, float("nan")) for r in se if r["variant"] == v and r["n_train"] == n])

        ns = sorted({r["n_train"] for r in se})
        n_max = ns[-1]
        target = err("bnn", n_max)
        smaller = [n for n in ns if n <= n_max / 10]
        if smaller and math.isfinite(target):
            n10 = smaller[-1]
            e10 = err("lnn_fd", n10)
            out["lnn_fd_tenth_data"] = {"bnn_n": n_max, "bnn_err": target, "lnn_fd_n": n10, "lnn_fd_err": e10,
                                        "holds": bool(math.isfinite(e10) and e10 <= target)}
        reach: dict[str, Any] = {}
        for metric in ("test_one_step_err", "state_err_k", "test_one_step_obs_err", "obs_err_k"):
            t = err("bnn", n_max, metric)
            reach[metric] = {"bnn_full_data": t, **{
                v: next((n for n in ns if err(v, n, metric) <= t), None)
                for v in sorted({r["variant"] for r in se})}}
        out["smallest_n_reaching_bnn_full_data"] = reach
    return out


def act_claims(paired: list[dict[str, Any]], kstep: list[dict[str, Any]], se: list[dict[str, Any]],
               physics: list[dict[str, Any]], lnn: str = "lnn_fd_act", mlp: str = "bnn_act") -> dict[str, Any]:
    """Issue 21's claims for the action-fed pair: ``lnn`` at least 20 % below ``mlp`` at k = 50 and 100 with
    the episode-bootstrap CI of the difference excluding 0, at every pair of step budgets scored; the
    accuracy factor ``mlp / lnn`` (the paper's 2-10x); the data ``lnn`` needs to reach ``mlp``'s full-data
    k = 25 error (the paper's 10x; the goal 1/3); its mass-matrix error in and out of distribution."""
    out: dict[str, Any] = {}
    margin = {}
    for r in paired:
        a, b = r["a"], r["b"]
        if a.split("#")[0] != lnn or b.split("#")[0] != mlp or r["k"] not in (25, 50, 100):
            continue
        margin[f"{a} vs {b} k{r['k']}"] = {
            "diff": r["diff"], "ci": [r["diff_lo"], r["diff_hi"]], "rel": r["rel"],
            "rel_ci": [r["rel_lo"], r["rel_hi"]],
            "mean_lnn": r["mean_a"], "mean_mlp": r["mean_b"], "accuracy_factor": r["mean_b"] / r["mean_a"],
            "holds_20pct": bool(r["rel"] <= -0.2 and r["diff_hi"] < 0), "ci_excludes_zero": r["excludes_zero"]}
    if margin:
        out[f"{lnn}_vs_{mlp}"] = {"claim": f"{lnn} >= 20 % below {mlp} at k = 50 and 100, CI of the difference "
                                           "excluding 0 (state_err_mean, episode bootstrap)", "pairs": margin}
    if se:
        def err(v: str, n: int) -> float:
            return _mean([r.get("state_err_k", float("nan")) for r in se if r["variant"] == v and r["n_train"] == n])

        ns = sorted({r["n_train"] for r in se if r["variant"] == lnn})
        nm = sorted({r["n_train"] for r in se if r["variant"] == mlp})
        if ns and nm:
            target = err(mlp, nm[-1])
            reach = next((n for n in ns if err(lnn, n) <= target), None)
            out[f"{lnn}_data_to_reach_{mlp}_full_data_k25"] = {
                "mlp_n": nm[-1], "mlp_state_err_k25": target, "lnn_n": reach,
                "lnn_by_n": {str(n): err(lnn, n) for n in ns}, "mlp_by_n": {str(n): err(mlp, n) for n in nm},
                "fraction": (reach / nm[-1]) if reach else None,
                "holds_third": bool(reach is not None and reach <= nm[-1] / 3),
                "holds_tenth": bool(reach is not None and reach <= nm[-1] / 10)}
    rows = [r for r in physics if r.get("model", r["variant"]) == lnn]
    if rows:
        test = _mean([r["mass_rel_frob"] for r in rows])
        ood = {p: _mean([r.get(f"ood_{p}_mass_rel_frob", float("nan")) for r in rows]) for p in OOD_POSES}
        out[f"{lnn}_mass_matrix"] = {"test_rel_frob": test, "ood_rel_frob": ood,
                                     "claim": "<= 0.3 on test states, <= 0.5 on the OOD poses",
                                     "holds": bool(test <= 0.3 and all(v <= 0.5 for v in ood.values()))}
    return out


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
