"""The canonical (heading-frame) state the learned models see.

Physics is invariant to horizontal translation and to yaw, and the observation cannot see base x, y
or yaw. So every transition is expressed in the *heading frame of its start state*: the world frame
translated by the start state's base (x, y) and rotated by its yaw. In that frame the start state
has ``x = y = yaw = 0`` by construction, which is what makes state estimation from the observation
well posed; the next state keeps its displacement (``x', y'`` rotated by ``-yaw``, ``yaw' - yaw``
wrapped to (-pi, pi]).

With ``q = [p (3, world), rpy (3, ZYX), joints (12)]`` and ``R = Rz(yaw) Ry(pitch) Rx(roll)``, a
rotation of the world about z by ``-yaw0`` gives ``R' = Rz(yaw - yaw0) Ry(pitch) Rx(roll)``: roll and
pitch (and all rpy *rates*) are unchanged, yaw shifts by ``-yaw0``, and world-frame vectors (base
position offset, linear velocity, linear acceleration) rotate by ``Rz(-yaw0)``. Joint coordinates are
untouched.

All functions are numpy, vectorised over leading batch dimensions (``q``: shape (..., 18)), except
:func:`window_to_start_frame` which also accepts torch tensors (used on sampled windows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.sim.state import com_state, mujoco_to_generalized

N_Q = 18
"""Generalized coordinates of Go1 (DESIGN.md)."""
N_X = 12
"""CoM reduced state X = [pose (6), twist (6)]."""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]. Any shape."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def heading_origin(q: np.ndarray) -> np.ndarray:
    """The heading frame of a state: ``(x, y, yaw)``. q Shape (..., 18) -> Shape (..., 3)."""
    return np.stack([q[..., 0], q[..., 1], q[..., 5]], axis=-1)


def rot_xy(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate the (x, y) components of v (..., >=2) by ``angle`` (...); z and beyond unchanged."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.array(v, dtype=np.float64, copy=True)
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    return out


def to_heading_frame(
    q: np.ndarray, qd: np.ndarray | None, origin: np.ndarray, qdd: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Express world-frame generalized states in the heading frame ``origin``.

    Args:
        q: Shape (..., 18), world-frame coordinates.
        qd: Shape (..., 18) time derivatives (or None).
        origin: Shape (..., 3) ``(x0, y0, yaw0)``, broadcastable to q's batch shape.
        qdd: optional Shape (..., 18) accelerations.

    Returns:
        ``(q_c, qd_c, qdd_c)``: base xy translated and rotated by ``-yaw0``, yaw shifted and wrapped,
        linear velocity / acceleration rotated by ``-yaw0``; everything else unchanged.
    """
    origin = np.asarray(origin, dtype=np.float64)
    yaw0 = origin[..., 2]
    qc = np.array(q, dtype=np.float64, copy=True)
    rel = qc[..., 0:2] - origin[..., 0:2]
    qc[..., 0:2] = rot_xy(rel, -yaw0)
    qc[..., 5] = wrap_angle(qc[..., 5] - yaw0)
    qdc = None if qd is None else rot_xy(np.asarray(qd, dtype=np.float64), -yaw0)
    qddc = None if qdd is None else rot_xy(np.asarray(qdd, dtype=np.float64), -yaw0)
    return qc, qdc, qddc


def from_heading_frame(
    q_c: np.ndarray, qd_c: np.ndarray | None, origin: np.ndarray, qdd_c: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Inverse of :func:`to_heading_frame` (for planning: predicted canonical states -> world).

    Shapes as in :func:`to_heading_frame`; the returned yaw is wrapped to (-pi, pi].
    """
    origin = np.asarray(origin, dtype=np.float64)
    yaw0 = origin[..., 2]
    q = np.array(q_c, dtype=np.float64, copy=True)
    q[..., 0:2] = rot_xy(q[..., 0:2], yaw0) + origin[..., 0:2]
    q[..., 5] = wrap_angle(q[..., 5] + yaw0)
    qd = None if qd_c is None else rot_xy(np.asarray(qd_c, dtype=np.float64), yaw0)
    qdd = None if qdd_c is None else rot_xy(np.asarray(qdd_c, dtype=np.float64), yaw0)
    return q, qd, qdd


@dataclass(frozen=True)
class CanonicalTransitions:
    """Transitions in the heading frame of their start states (numpy, float64).

    Attributes:
        q, qd: Shape (N, 18) canonical start state (``q[:, [0, 1, 5]] == 0``).
        q_next, qd_next: Shape (N, 18) successor in the *same* frame.
        qdd: Shape (N, 18) MuJoCo's acceleration at the start state, in q coordinates and the frame
            (None if ``qacc`` was not given).
        origin: Shape (N, 3) ``(x, y, yaw)`` of the start state in the world.
        q_world, qd_world, q_next_world, qd_next_world: Shape (N, 18) the world-frame states.
    """

    q: np.ndarray
    qd: np.ndarray
    q_next: np.ndarray
    qd_next: np.ndarray
    qdd: np.ndarray | None
    origin: np.ndarray
    q_world: np.ndarray
    qd_world: np.ndarray
    q_next_world: np.ndarray
    qd_next_world: np.ndarray


def canonicalize(
    qpos: np.ndarray,
    qvel: np.ndarray,
    next_qpos: np.ndarray,
    next_qvel: np.ndarray,
    qacc: np.ndarray | None = None,
) -> CanonicalTransitions:
    """Archive columns -> canonical transitions.

    Args:
        qpos: Shape (N, 19) MuJoCo qpos before the step; next_qpos likewise after it.
        qvel: Shape (N, 18) MuJoCo qvel (base angular velocity in the body frame); next_qvel after.
        qacc: optional Shape (N, 18) MuJoCo qacc of the step.

    Returns:
        :class:`CanonicalTransitions`.
    """
    qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
    next_qpos, next_qvel = np.asarray(next_qpos, np.float64), np.asarray(next_qvel, np.float64)
    if qacc is None:
        qw, qdw = mujoco_to_generalized(qpos, qvel)
        qddw = None
    else:
        qw, qdw, qddw = mujoco_to_generalized(qpos, qvel, np.asarray(qacc, np.float64))
    qnw, qdnw = mujoco_to_generalized(next_qpos, next_qvel)
    origin = heading_origin(qw)
    q, qd, qdd = to_heading_frame(qw, qdw, origin, qddw)
    qn, qdn, _ = to_heading_frame(qnw, qdnw, origin)
    q[..., [0, 1, 5]] = 0.0  # exact zeros (not 1e-17 round-off)
    return CanonicalTransitions(q, qd, qn, qdn, qdd, origin, qw, qdw, qnw, qdnw)


def com_canonical(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """CoM reduced state X (..., 12) of canonical states (..., 18), for ``lnn_com``.

    ``X = [p_com (3), rpy (3), v_com (3), rpy_dot (3)]`` (see ``pipeline.sim.state.com_state``);
    ``X[..., :6]`` is the model's ``q`` and ``X[..., 6:]`` its ``qd``.
    """
    return com_state(np.asarray(q, np.float64), np.asarray(qd, np.float64))


def _unwrap(yaw: np.ndarray, axis: int) -> np.ndarray:
    """Continuous yaw along ``axis`` from wrapped values (cumulative sum of wrapped differences)."""
    d = wrap_angle(np.diff(yaw, axis=axis))
    first = np.take(yaw, [0], axis=axis)
    return np.concatenate([first, first + np.cumsum(d, axis=axis)], axis=axis)


def window_to_start_frame(q_world: np.ndarray, qd_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Express a window of world states in the heading frame of its first state.

    Args:
        q_world: Shape (batch, H, 18) world-frame coordinates along a trajectory (torch or numpy).
        qd_world: Shape (batch, H, 18).

    Returns:
        ``(q, qd)`` Shape (batch, H, 18) as float64 numpy (or torch tensors of the input dtype if
        the input was torch); ``q[:, 0]`` has x = y = yaw = 0 and yaw is *unwrapped* along the
        window (continuous, as an integrating model would predict it).
    """
    as_torch = hasattr(q_world, "detach")
    qw = q_world.detach().cpu().double().numpy() if as_torch else np.asarray(q_world, np.float64)
    qdw = qd_world.detach().cpu().double().numpy() if as_torch else np.asarray(qd_world, np.float64)
    origin = heading_origin(qw[:, :1])  # (batch, 1, 3)
    q, qd, _ = to_heading_frame(qw, qdw, origin)
    q[..., 5] = _unwrap(q[..., 5], axis=1)
    q[:, 0, [0, 1, 5]] = 0.0
    if as_torch:
        import torch

        return (
            torch.as_tensor(q, dtype=q_world.dtype, device=q_world.device),
            torch.as_tensor(qd, dtype=q_world.dtype, device=q_world.device),
        )
    return q, qd


def recanonicalize(q: Any, qd: Any) -> tuple[Any, Any]:
    """Re-express (predicted) states in their *own* heading frame, in torch (differentiable).

    For planners: a dynamics rollout stays in the frame of its start state, while the reward and
    value heads were trained on states in their own heading frame. q, qd Shape (..., 18) tensors ->
    same shapes with x = y = yaw = 0 and the linear velocity rotated by -yaw.
    """
    import torch

    yaw = q[..., 5]
    c, s = torch.cos(yaw), torch.sin(yaw)
    vx, vy = qd[..., 0], qd[..., 1]
    qd_c = torch.cat([(c * vx + s * vy)[..., None], (-s * vx + c * vy)[..., None], qd[..., 2:]], dim=-1)
    q_c = torch.cat([torch.zeros_like(q[..., :2]), q[..., 2:5], torch.zeros_like(q[..., 5:6]), q[..., 6:]], dim=-1)
    return q_c, qd_c


def start_frame_torch(q_world: Any, qd_world: Any) -> tuple[Any, Any]:
    """Torch version of :func:`window_to_start_frame` (differentiable, stays on the input's device).

    q_world, qd_world: Shape (batch, H, 18) -> same shapes in the heading frame of index 0, yaw unwrapped.
    """
    import torch

    x0, y0, yaw0 = q_world[:, :1, 0], q_world[:, :1, 1], q_world[:, :1, 5]
    c, s = torch.cos(yaw0), torch.sin(yaw0)
    dx, dy = q_world[..., 0] - x0, q_world[..., 1] - y0
    dyaw = torch.remainder(torch.diff(q_world[..., 5], dim=1) + torch.pi, 2 * torch.pi) - torch.pi
    yaw = torch.cat([torch.zeros_like(yaw0), torch.cumsum(dyaw, dim=1)], dim=1)
    q = torch.cat([(c * dx + s * dy)[..., None], (-s * dx + c * dy)[..., None], q_world[..., 2:5], yaw[..., None],
                   q_world[..., 6:]], dim=-1)
    vx, vy = qd_world[..., 0], qd_world[..., 1]
    qd = torch.cat([(c * vx + s * vy)[..., None], (-s * vx + c * vy)[..., None], qd_world[..., 2:]], dim=-1)
    return q, qd


__all__ = [
    "N_Q",
    "N_X",
    "CanonicalTransitions",
    "canonicalize",
    "com_canonical",
    "from_heading_frame",
    "heading_origin",
    "recanonicalize",
    "rot_xy",
    "start_frame_torch",
    "to_heading_frame",
    "window_to_start_frame",
    "wrap_angle",
]
