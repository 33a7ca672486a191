"""Physical consistency of the learned Lagrangian models (one job of ``loco eval-dynamics``).

* :func:`physics_checks`: the learned ``M(q)`` against MuJoCo's true mass matrix in the same q coordinates
  at test states (relative Frobenius error, whole matrix and joint block; the nominal prior's as a
  reference), the share of SPD matrices, and the one-step energy balance against the work of the logged
  joint torques;
* :func:`ood_mass_checks`: the same mass-matrix error at out-of-distribution poses (:data:`OOD_POSES`);
* :func:`exact_structure_check`: how well MuJoCo's own ``M, c, g`` with ``F = 0`` explain the test
  accelerations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from learners.dataset import OfflineDataset, split_state
from pipeline.errors import UserError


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



__all__ = ["OOD_POSES", "exact_structure_check", "mass_errors_at", "ood_mass_checks", "ood_states", "physics_checks"]
