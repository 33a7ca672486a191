"""State conventions: MuJoCo ``qpos/qvel/qacc`` <-> generalized ``q, qd, qdd`` and the CoM state.

``q ∈ R^18`` = base position (world, 3) + roll-pitch-yaw (3, ZYX: ``R = Rz(yaw) Ry(pitch) Rx(roll)``)
+ 12 joint angles. ``qd``/``qdd`` are their time derivatives. MuJoCo's free joint stores the base
orientation as a quaternion (w, x, y, z) and the base angular velocity in the *body* frame, so

    qvel = T(q) qd,     T = blockdiag(I3, E(rpy), I12),    ω_body = E(rpy) · rpy_dot,
    qacc = T qdd + Ṫ qd.

The mass matrix in ``q`` coordinates is ``M_q = Tᵀ M T`` (kinetic energy is invariant).
The torso CoM state ``X ∈ R^12`` = [trunk CoM position (3, world), rpy (3), CoM velocity (3, world),
rpy rates (3)] so that its second half is the time derivative of its first half.

All functions are vectorised over leading batch dimensions: ``qpos`` has shape (..., 19).
"""

from __future__ import annotations

import mujoco
import numpy as np

TRUNK_COM_OFFSET = np.array([0.0223, 0.002, -0.0005])
"""Trunk centre of mass in the trunk frame (m), from the Menagerie inertial."""


def quat_to_rpy(quat: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) -> roll, pitch, yaw (ZYX). Shapes (..., 4) -> (..., 3)."""
    w, x, y, z = np.moveaxis(quat, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def rpy_to_quat(rpy: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (ZYX) -> quaternion (w, x, y, z) with w >= 0. Shapes (..., 3) -> (..., 4)."""
    r, p, y = (np.moveaxis(rpy, -1, 0) * 0.5)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    quat = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    return quat * np.where(quat[..., :1] < 0, -1.0, 1.0)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrix body -> world. Shapes (..., 3) -> (..., 3, 3)."""
    r, p, y = np.moveaxis(rpy, -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    row0 = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    row1 = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    row2 = np.stack([-sp, cp * sr, cp * cr], -1)
    return np.stack([row0, row1, row2], axis=-2)


def body_rate_matrix(rpy: np.ndarray) -> np.ndarray:
    """E(rpy) with ``ω_body = E · rpy_dot``. Shapes (..., 3) -> (..., 3, 3)."""
    r, p = rpy[..., 0], rpy[..., 1]
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    zero, one = np.zeros_like(r), np.ones_like(r)
    return np.stack(
        [
            np.stack([one, zero, -sp], -1),
            np.stack([zero, cr, sr * cp], -1),
            np.stack([zero, -sr, cr * cp], -1),
        ],
        axis=-2,
    )


def body_rate_matrix_dot(rpy: np.ndarray, rpy_dot: np.ndarray) -> np.ndarray:
    """Time derivative of E(rpy) along ``rpy_dot``. Shapes (..., 3), (..., 3) -> (..., 3, 3)."""
    r, p = rpy[..., 0], rpy[..., 1]
    dr, dp = rpy_dot[..., 0], rpy_dot[..., 1]
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    zero = np.zeros_like(r)
    return np.stack(
        [
            np.stack([zero, zero, -cp * dp], -1),
            np.stack([zero, -sr * dr, cr * cp * dr - sr * sp * dp], -1),
            np.stack([zero, -cr * dr, -sr * cp * dr - cr * sp * dp], -1),
        ],
        axis=-2,
    )


def velocity_map(q: np.ndarray) -> np.ndarray:
    """T(q) with ``qvel = T qd``. Shapes (..., 18) -> (..., 18, 18)."""
    batch = q.shape[:-1]
    t = np.broadcast_to(np.eye(18), (*batch, 18, 18)).copy()
    t[..., 3:6, 3:6] = body_rate_matrix(q[..., 3:6])
    return t


def qpos_to_q(qpos: np.ndarray) -> np.ndarray:
    """MuJoCo qpos (..., 19) -> generalized coordinates q (..., 18)."""
    return np.concatenate([qpos[..., :3], quat_to_rpy(qpos[..., 3:7]), qpos[..., 7:]], axis=-1)


def q_to_qpos(q: np.ndarray) -> np.ndarray:
    """Generalized coordinates q (..., 18) -> MuJoCo qpos (..., 19)."""
    return np.concatenate([q[..., :3], rpy_to_quat(q[..., 3:6]), q[..., 6:]], axis=-1)


def qvel_to_qd(q: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """MuJoCo qvel (..., 18) -> qd (..., 18) at coordinates q (..., 18)."""
    rpy_dot = np.linalg.solve(body_rate_matrix(q[..., 3:6]), qvel[..., 3:6, None])[..., 0]
    return np.concatenate([qvel[..., :3], rpy_dot, qvel[..., 6:]], axis=-1)


def qd_to_qvel(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """qd (..., 18) -> MuJoCo qvel (..., 18) at coordinates q (..., 18)."""
    omega = (body_rate_matrix(q[..., 3:6]) @ qd[..., 3:6, None])[..., 0]
    return np.concatenate([qd[..., :3], omega, qd[..., 6:]], axis=-1)


def qacc_to_qdd(q: np.ndarray, qd: np.ndarray, qacc: np.ndarray) -> np.ndarray:
    """MuJoCo qacc (..., 18) -> qdd (..., 18): ``qdd = T⁻¹ (qacc − Ṫ qd)``."""
    e = body_rate_matrix(q[..., 3:6])
    e_dot = body_rate_matrix_dot(q[..., 3:6], qd[..., 3:6])
    rhs = qacc[..., 3:6] - (e_dot @ qd[..., 3:6, None])[..., 0]
    rpy_ddot = np.linalg.solve(e, rhs[..., None])[..., 0]
    return np.concatenate([qacc[..., :3], rpy_ddot, qacc[..., 6:]], axis=-1)


def qdd_to_qacc(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """qdd (..., 18) -> MuJoCo qacc (..., 18): ``qacc = T qdd + Ṫ qd``."""
    e = body_rate_matrix(q[..., 3:6])
    e_dot = body_rate_matrix_dot(q[..., 3:6], qd[..., 3:6])
    ang = (e @ qdd[..., 3:6, None])[..., 0] + (e_dot @ qd[..., 3:6, None])[..., 0]
    return np.concatenate([qdd[..., :3], ang, qdd[..., 6:]], axis=-1)


def mujoco_to_generalized(
    qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray | None = None
) -> tuple[np.ndarray, ...]:
    """(qpos (...,19), qvel (...,18)[, qacc (...,18)]) -> (q, qd[, qdd]), each (..., 18)."""
    q = qpos_to_q(qpos)
    qd = qvel_to_qd(q, qvel)
    if qacc is None:
        return q, qd
    return q, qd, qacc_to_qdd(q, qd, qacc)


def com_state(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Torso CoM state X (..., 12) = [p_com, rpy, ṗ_com, rpy_dot] from q, qd (..., 18)."""
    rot = rpy_to_matrix(q[..., 3:6])
    offset_world = (rot @ TRUNK_COM_OFFSET)
    omega_world = (rot @ (body_rate_matrix(q[..., 3:6]) @ qd[..., 3:6, None]))[..., 0]
    p_com = q[..., :3] + offset_world
    v_com = qd[..., :3] + np.cross(omega_world, offset_world)
    return np.concatenate([p_com, q[..., 3:6], v_com, qd[..., 3:6]], axis=-1)


def com_state_to_base(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`com_state` for the base: X (..., 12) -> base q (..., 6), base qd (..., 6)."""
    rpy, rpy_dot = x[..., 3:6], x[..., 9:12]
    rot = rpy_to_matrix(rpy)
    offset_world = rot @ TRUNK_COM_OFFSET
    omega_world = (rot @ (body_rate_matrix(rpy) @ rpy_dot[..., None]))[..., 0]
    p = x[..., :3] - offset_world
    v = x[..., 6:9] - np.cross(omega_world, offset_world)
    return np.concatenate([p, rpy], -1), np.concatenate([v, rpy_dot], -1)


def mass_matrix_q(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The true mass matrix in q coordinates, ``Tᵀ M T`` (18, 18), at ``data``'s state.

    Runs ``mj_forward``-free: calls ``mj_kinematics``, ``mj_comPos`` and ``mj_crb`` on ``data``.
    """
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_crb(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    t = velocity_map(qpos_to_q(data.qpos.copy()))
    return t.T @ full @ t
