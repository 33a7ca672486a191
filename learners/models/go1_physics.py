"""Go1 physical priors for the Lagrangian models, read from the MJCF through MuJoCo (cached).

* :func:`nominal_mass_matrix`: MuJoCo's mass matrix in our generalized coordinates
  (``M_q = T^T M T``, base position, rpy, 12 joints; ``pipeline/sim/state.py``) at the nominal
  standing pose (``NOMINAL_JOINTS``, trunk at ``NOMINAL_HEIGHT``, level, heading frame: x = y = yaw = 0),
  Shape (18, 18), kg / kg m / kg m^2. The prior the learned ``M(q)`` perturbs.
* :func:`total_mass`: the robot's mass (kg), for the ``m g z`` potential prior.
* :func:`leg_chain`: the kinematic constants of the four legs (hip / thigh / calf joint origins and
  axes, the foot centre), everything :class:`learners.models.kinematics.FootKinematics` needs.

MuJoCo is imported lazily (only when a physically scaled model is built); the results are
plain tuples so that they can live in torch buffers and configs.
"""

from __future__ import annotations

import functools

import numpy as np

GRAVITY = 9.81
"""Gravitational acceleration (m/s^2) of the scene (MuJoCo's default)."""


@functools.lru_cache(maxsize=1)
def _model() -> object:
    from pipeline.sim.scene import build_model

    return build_model()


def nominal_q() -> np.ndarray:
    """The nominal standing configuration in our coordinates, Shape (18,)."""
    from pipeline.sim import go1_constants as go1

    q = np.zeros(18)
    q[2] = go1.NOMINAL_HEIGHT
    q[6:] = go1.NOMINAL_JOINTS
    return q


def mass_matrix_at(q: np.ndarray) -> np.ndarray:
    """MuJoCo's mass matrix in our coordinates at ``q`` Shape (18,) -> Shape (18, 18)."""
    import mujoco

    from pipeline.sim.state import mass_matrix_q, q_to_qpos

    m = _model()
    data = mujoco.MjData(m)
    data.qpos[:] = q_to_qpos(np.asarray(q, dtype=np.float64))
    return mass_matrix_q(m, data)


@functools.lru_cache(maxsize=1)
def _nominal_mass_matrix() -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in mass_matrix_at(nominal_q()))


def nominal_mass_matrix() -> np.ndarray:
    """MuJoCo's ``M_q`` at the nominal pose (see the module docstring). Shape (18, 18)."""
    return np.array(_nominal_mass_matrix())


@functools.lru_cache(maxsize=1)
def total_mass() -> float:
    """Total mass of the robot (kg)."""
    return float(np.asarray(_model().body_mass).sum())  # type: ignore[attr-defined]


@functools.lru_cache(maxsize=1)
def leg_chain() -> dict[str, tuple]:
    """Kinematic constants of the legs, in the trunk frame at zero joint angles.

    Returns dict with
        ``origins``: Shape (4, 3, 3) as nested tuples, joint origin of (hip, thigh, calf) of each leg;
        ``axes``: Shape (4, 3, 3), their unit axes (in the frame of the parent at zero angle);
        ``offsets``: Shape (4, 4, 3): the body offsets hip<-trunk, thigh<-hip, calf<-thigh,
        foot<-calf (the chain's translation between joints; every body quaternion is identity).
    """
    import mujoco

    from pipeline.sim import go1_constants as go1

    m = _model()
    offsets, axes = [], []
    for leg in go1.LEGS:
        chain = [f"{leg}_hip", f"{leg}_thigh", f"{leg}_calf", f"{leg}_foot"]
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in chain]
        if min(ids) < 0:
            raise ValueError(f"Go1 model lacks a body of {chain}")
        for b in ids:
            if not np.allclose(m.body_quat[b], [1, 0, 0, 0]):
                raise ValueError("leg_chain assumes identity body orientations (Menagerie Go1)")
        offsets.append([tuple(float(x) for x in m.body_pos[b]) for b in ids])
        leg_axes = []
        for b in ids[:3]:
            j = int(m.body_jntadr[b])
            if not np.allclose(m.jnt_pos[j], 0.0):
                raise ValueError("leg_chain assumes joints at their body origins")
            leg_axes.append(tuple(float(x) for x in m.jnt_axis[j]))
        axes.append(leg_axes)
        fid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, leg)
        if fid < 0 or not np.allclose(m.geom_pos[fid], 0.0):
            raise ValueError("leg_chain assumes the foot sphere at the foot body origin")
    return {"offsets": tuple(tuple(o) for o in offsets), "axes": tuple(tuple(a) for a in axes)}


__all__ = ["GRAVITY", "leg_chain", "mass_matrix_at", "nominal_mass_matrix", "nominal_q", "total_mass"]
