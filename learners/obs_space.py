"""The Go1 observation as a dynamics target: which columns evolve, and the state -> observation map.

The observation (:meth:`pipeline.sim.env.Go1BatchEnv._observe`) is the paper's 42 columns
``[joint angles - nominal (12), joint velocities (12), projected gravity (3), previous action (12),
command (3)]`` followed by the switched-on extras in the order ``base_ang_vel (3)``, ``base_lin_vel (3)``,
``gait_phase (sin, cos)``. For a dynamics model only some columns evolve with the robot:

* **dynamic** columns: joint angles, joint velocities, projected gravity and the velocity extras
  (body-frame angular / linear velocity) -- functions of the state ``(q, qd)`` (:func:`obs_from_state`);
* **exogenous** columns: the previous action (the next observation's is exactly the action applied),
  the command and the gait clock (set by the task, not by the physics).

``bnn_obs`` (:class:`learners.models.bnn.ObsBNN`) predicts the dynamic columns; eval-dynamics compares
every variant on them (state models through :func:`obs_from_state`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from pipeline.errors import UserError
from pipeline.sim import go1_constants as go1
from pipeline.sim.config import COMMAND_SLICE, GRAVITY_SLICE, JOINT_POS_SLICE, PREV_ACTION_SLICE

BASE_DIM = 42
"""Width of the paper's base observation."""


@dataclass(frozen=True)
class ObsLayout:
    """Where each part of an observation of width ``n_obs`` lives."""

    n_obs: int
    """Observation width."""
    extras: tuple[str, ...]
    """Switched-on extras in observation order (``base_ang_vel``, ``base_lin_vel``, ``gait_phase``)."""

    def __post_init__(self) -> None:
        width = BASE_DIM + sum(2 if e == "gait_phase" else 3 for e in self.extras)
        if width != self.n_obs:
            raise UserError(f"observation extras {self.extras} give width {width}, not {self.n_obs}")

    def _extra_start(self, name: str) -> int:
        col = BASE_DIM
        for e in self.extras:
            if e == name:
                return col
            col += 2 if e == "gait_phase" else 3
        return -1

    @property
    def dynamic(self) -> tuple[int, ...]:
        """Columns that evolve with the state: joints, joint velocities, gravity, velocity extras."""
        cols = [*range(JOINT_POS_SLICE.start, GRAVITY_SLICE.stop)]
        for e in ("base_ang_vel", "base_lin_vel"):
            s = self._extra_start(e)
            if s >= 0:
                cols += range(s, s + 3)
        return tuple(cols)

    @property
    def action_start(self) -> int:
        """First column of the previous action (12 wide)."""
        return PREV_ACTION_SLICE.start

    @property
    def exogenous(self) -> tuple[int, ...]:
        """Columns set from outside the robot: previous action, command, gait clock."""
        dyn = set(self.dynamic)
        return tuple(c for c in range(self.n_obs) if c not in dyn)


def candidate_layouts(n_obs: int) -> list[ObsLayout]:
    """Every extras combination (in the environment's order) that gives width ``n_obs``."""
    out = []
    for ang in (False, True):
        for lin in (False, True):
            for phase in (False, True):
                extras = tuple(n for n, on in (("base_ang_vel", ang), ("base_lin_vel", lin), ("gait_phase", phase))
                               if on)
                if BASE_DIM + 3 * (ang + lin) + 2 * phase == n_obs:
                    out.append(ObsLayout(n_obs, extras))
    return out


def rpy_to_matrix(rpy: Tensor) -> Tensor:
    """Body -> world rotation, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (as ``pipeline.sim.state``), in torch.
    Shape (..., 3) -> (..., 3, 3)."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    row0 = torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    row1 = torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    row2 = torch.stack([-sp, cp * sr, cp * cr], -1)
    return torch.stack([row0, row1, row2], -2)


def body_velocities(q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Body-frame linear velocity, angular velocity and projected gravity from (q, qd).

    Args:
        q: Shape (..., >=6): base position and rpy first.
        qd: Shape (..., >=6): world linear velocity and rpy rates first.

    Returns:
        ``(v_body (..., 3), omega_body (..., 3), gravity_body (..., 3))``: ``R^T v``,
        ``E(rpy) rpy_dot`` and ``R^T (0, 0, -1)``.
    """
    rpy, rpy_dot = q[..., 3:6], qd[..., 3:6]
    v_body = torch.einsum("...ji,...j->...i", rpy_to_matrix(rpy), qd[..., :3])
    r, p = rpy[..., 0], rpy[..., 1]
    cr, sr, cp, sp = r.cos(), r.sin(), p.cos(), p.sin()
    dr, dp, dy = rpy_dot.unbind(-1)
    omega = torch.stack([dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy], -1)
    gravity = torch.stack([sp, -cp * sr, -cp * cr], -1)
    return v_body, omega, gravity


def obs_from_state(q: Tensor, qd: Tensor, layout: ObsLayout) -> Tensor:
    """The dynamic observation columns of states ``(q, qd)`` (canonical coordinates: base position,
    rpy (ZYX), 12 joints and their time derivatives). Shapes (..., 18) -> (..., len(layout.dynamic)),
    in the order of ``layout.dynamic``."""
    nominal = torch.as_tensor(go1.NOMINAL_JOINTS, dtype=q.dtype, device=q.device)
    v_body, omega, gravity = body_velocities(q, qd)
    parts = [q[..., 6:] - nominal, qd[..., 6:], gravity]
    for e in layout.extras:
        if e == "base_ang_vel":
            parts.append(omega)
        elif e == "base_lin_vel":
            parts.append(v_body)
    return torch.cat(parts, -1)


def infer_layout(obs: Tensor, state: Tensor, tol: float = 1e-3) -> ObsLayout:
    """The layout whose :func:`obs_from_state` reproduces logged observations ``obs`` Shape (N, n_obs)
    from the logged canonical states ``state`` Shape (N, 36) (max abs error below ``tol``).

    Raises:
        UserError: no extras combination fits (not a Go1 observation of this project).
    """
    q, qd = state[..., :18].double(), state[..., 18:].double()
    errs = {}
    for lay in candidate_layouts(int(obs.shape[-1])):
        err = float((obs_from_state(q, qd, lay) - obs[..., list(lay.dynamic)].double()).abs().max())
        if err < tol:
            return lay
        errs[lay.extras] = err
    raise UserError(f"no Go1 observation layout of width {obs.shape[-1]} matches the logged states "
                    f"(max errors {errs}); bnn_obs needs the project's observation")


__all__ = ["BASE_DIM", "COMMAND_SLICE", "ObsLayout", "body_velocities", "candidate_layouts", "infer_layout",
           "obs_from_state", "rpy_to_matrix"]
