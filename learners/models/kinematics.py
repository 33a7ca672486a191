"""Differentiable Go1 foot kinematics in torch, in our generalized coordinates.

``q`` = base position (3, world / heading frame), roll-pitch-yaw (3, ZYX: ``R = Rz Ry Rx``), 12 joint
angles (FL FR RL RR x hip, thigh, calf); see ``pipeline/sim/state.py``. For each foot ``f`` (the centre
of its sphere)::

    p_f(q) = p + R(rpy) r_f(theta_leg),      r_f = o_hip + R1 (o_thigh + R2 (o_calf + R3 o_foot))

with ``R_k`` the rotation about joint k's axis. The foot Jacobian ``J_f = dp_f/dq`` (3 x 18) has the
identity on base position, ``(dR/d rpy_k) r_f`` on the rpy columns and ``R (a_k x (r_f - o_k))`` on the
leg's three joint columns (axis ``a_k`` and origin ``o_k`` in the trunk frame). ``J_f^T lambda_f`` maps
a world-frame foot force (N) to a generalized force (N on base position, N m on rpy and joints), and
``J_f qd`` is the foot velocity; both are computed without forming the 18-wide Jacobian.

Constants come from the MJCF (:func:`learners.models.go1_physics.leg_chain`) and live in buffers.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _rodrigues(axis: Tensor, angle: Tensor) -> Tensor:
    """Rotation about unit ``axis`` Shape (4, 3) by ``angle`` Shape (batch, 4) -> Shape (batch, 4, 3, 3)."""
    c, s = angle.cos()[..., None, None], angle.sin()[..., None, None]
    ax, ay, az = axis.unbind(-1)
    z = torch.zeros_like(ax)
    K = torch.stack([torch.stack([z, -az, ay], -1), torch.stack([az, z, -ax], -1),
                     torch.stack([-ay, ax, z], -1)], -2)  # (4, 3, 3)
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device)
    return eye * c + s * K + (1 - c) * (axis.unsqueeze(-1) * axis.unsqueeze(-2))


def rpy_matrix_and_derivatives(rpy: Tensor) -> tuple[Tensor, Tensor]:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` and ``dR/d(roll, pitch, yaw)``.

    rpy: Shape (batch, 3) -> ``(R Shape (batch, 3, 3), dR Shape (batch, 3, 3, 3))`` (``dR[:, k]`` is the
    derivative along rpy_k).
    """
    r, p, y = rpy.unbind(-1)
    one, zero = torch.ones_like(r), torch.zeros_like(r)

    def rx(a: Tensor, d: bool = False) -> Tensor:
        c, s = a.cos(), a.sin()
        if d:
            return torch.stack([torch.stack([zero, zero, zero], -1), torch.stack([zero, -s, -c], -1),
                                torch.stack([zero, c, -s], -1)], -2)
        return torch.stack([torch.stack([one, zero, zero], -1), torch.stack([zero, c, -s], -1),
                            torch.stack([zero, s, c], -1)], -2)

    def ry(a: Tensor, d: bool = False) -> Tensor:
        c, s = a.cos(), a.sin()
        if d:
            return torch.stack([torch.stack([-s, zero, c], -1), torch.stack([zero, zero, zero], -1),
                                torch.stack([-c, zero, -s], -1)], -2)
        return torch.stack([torch.stack([c, zero, s], -1), torch.stack([zero, one, zero], -1),
                            torch.stack([-s, zero, c], -1)], -2)

    def rz(a: Tensor, d: bool = False) -> Tensor:
        c, s = a.cos(), a.sin()
        if d:
            return torch.stack([torch.stack([-s, -c, zero], -1), torch.stack([c, -s, zero], -1),
                                torch.stack([zero, zero, zero], -1)], -2)
        return torch.stack([torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1),
                            torch.stack([zero, zero, one], -1)], -2)

    Rx, Ry, Rz = rx(r), ry(p), rz(y)
    RzRy = Rz @ Ry
    R = RzRy @ Rx
    dR = torch.stack([RzRy @ rx(r, True), Rz @ ry(p, True) @ Rx, rz(y, True) @ Ry @ Rx], 1)
    return R, dR


class FootKinematics(nn.Module):
    """Foot positions, velocities and ``J^T lambda`` of the four Go1 feet (FL FR RL RR).

    Args:
        offsets: Shape (4, 4, 3) body offsets hip<-trunk, thigh<-hip, calf<-thigh, foot<-calf (m);
            default: read from the Go1 MJCF.
        axes: Shape (4, 3, 3) unit joint axes (hip, thigh, calf) of each leg; default: from the MJCF.
    """

    def __init__(self, offsets: Tensor | None = None, axes: Tensor | None = None) -> None:
        super().__init__()
        if offsets is None or axes is None:
            from learners.models.go1_physics import leg_chain

            chain = leg_chain()
            offsets = torch.tensor(chain["offsets"], dtype=torch.float64)
            axes = torch.tensor(chain["axes"], dtype=torch.float64)
        if tuple(offsets.shape) != (4, 4, 3) or tuple(axes.shape) != (4, 3, 3):
            raise ValueError(f"need offsets (4, 4, 3) and axes (4, 3, 3), got {tuple(offsets.shape)}, "
                             f"{tuple(axes.shape)}")
        self.register_buffer("offsets", offsets.to(torch.get_default_dtype()).clone())
        self.register_buffer("axes", axes.to(torch.get_default_dtype()).clone())

    def leg_terms(self, joints: Tensor) -> tuple[Tensor, Tensor]:
        """Foot position in the trunk frame and its derivatives along the leg's joints.

        joints: Shape (batch, 12) -> ``(r Shape (batch, 4, 3), dr Shape (batch, 4, 3, 3))`` with
        ``dr[:, f, k]`` = ``d r_f / d theta_{f,k}`` (trunk frame).
        """
        th = joints.reshape(-1, 4, 3)
        o, a = self.offsets.to(joints.dtype), self.axes.to(joints.dtype)
        R1 = _rodrigues(a[:, 0], th[..., 0])
        R2 = _rodrigues(a[:, 1], th[..., 1])
        R3 = _rodrigues(a[:, 2], th[..., 2])
        R12 = R1 @ R2
        R123 = R12 @ R3
        o1 = o[:, 0].expand_as(th)  # hip joint origin (trunk frame), (B, 4, 3)
        o2 = o1 + (R1 @ o[:, 1].unsqueeze(-1)).squeeze(-1)
        o3 = o2 + (R12 @ o[:, 2].unsqueeze(-1)).squeeze(-1)
        r = o3 + (R123 @ o[:, 3].unsqueeze(-1)).squeeze(-1)
        a1 = a[:, 0].expand_as(th)
        a2 = (R1 @ a[:, 1].unsqueeze(-1)).squeeze(-1)
        a3 = (R12 @ a[:, 2].unsqueeze(-1)).squeeze(-1)
        dr = torch.stack([torch.cross(a1, r - o1, dim=-1), torch.cross(a2, r - o2, dim=-1),
                          torch.cross(a3, r - o3, dim=-1)], 2)
        return r, dr

    def terms(self, q: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Everything the other methods need at ``q`` Shape (batch, 18): foot positions ``p`` Shape
        (batch, 4, 3) (world / heading frame), ``Jr`` Shape (batch, 4, 3, 3) (rpy columns: ``Jr[:, f, :, k]``),
        ``Jj`` Shape (batch, 4, 3, 3) (joint columns of each leg: ``Jj[:, f, :, k]``), and ``R`` (batch, 3, 3)."""
        R, dR = rpy_matrix_and_derivatives(q[:, 3:6])
        r, dr = self.leg_terms(q[:, 6:])
        p = q[:, None, :3] + torch.einsum("bij,bfj->bfi", R, r)
        Jr = torch.einsum("bkij,bfj->bfik", dR, r)
        Jj = torch.einsum("bij,bfkj->bfik", R, dr)
        return p, Jr, Jj, R

    def positions(self, q: Tensor) -> Tensor:
        """Foot centres, Shape (batch, 4, 3), from q Shape (batch, 18)."""
        return self.terms(q)[0]

    def jacobian(self, q: Tensor) -> Tensor:
        """Dense foot Jacobians ``d p_f / d q``, Shape (batch, 4, 3, 18)."""
        _p, Jr, Jj, _R = self.terms(q)
        B = q.shape[0]
        J = q.new_zeros(B, 4, 3, 18)
        J[:, :, :, 0:3] = torch.eye(3, dtype=q.dtype, device=q.device)
        J[:, :, :, 3:6] = Jr
        for f in range(4):
            J[:, f, :, 6 + 3 * f : 9 + 3 * f] = Jj[:, f]
        return J

    @staticmethod
    def velocities(terms: tuple[Tensor, Tensor, Tensor, Tensor], qd: Tensor) -> Tensor:
        """Foot velocities ``J_f qd`` Shape (batch, 4, 3) from :meth:`terms` and qd Shape (batch, 18)."""
        _p, Jr, Jj, _R = terms
        return (qd[:, None, :3] + torch.einsum("bfik,bk->bfi", Jr, qd[:, 3:6])
                + torch.einsum("bfik,bfk->bfi", Jj, qd[:, 6:].reshape(-1, 4, 3)))

    @staticmethod
    def transpose_apply(terms: tuple[Tensor, Tensor, Tensor, Tensor], lam: Tensor) -> Tensor:
        """``sum_f J_f^T lambda_f``: lam Shape (batch, 4, 3) world-frame foot forces (N) -> generalized
        force Shape (batch, 18)."""
        _p, Jr, Jj, _R = terms
        f_pos = lam.sum(1)
        f_rpy = torch.einsum("bfik,bfi->bk", Jr, lam)
        f_j = torch.einsum("bfik,bfi->bfk", Jj, lam).reshape(-1, 12)
        return torch.cat([f_pos, f_rpy, f_j], 1)


__all__ = ["FootKinematics", "rpy_matrix_and_derivatives"]
