"""Common interface of the learned dynamics models and the training batch (the registry of variant
names and builders is :mod:`learners.registry`).

Conventions (see DESIGN.md): generalized coordinates ``q`` (Go1: 18 = base position 3, base rpy 3,
12 joints), their time derivatives ``qd``, and an input ``u`` (Go1: 12 joint torques; for the
reduced CoM model an arbitrary context vector). Models advance one control period ``dt`` with
semi-implicit Euler ``qd' = qd + qdd*dt, q' = q + qd'*dt`` (the LNNs) or a learned delta (BNN).

This module imports only torch and the standard library.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn


@dataclass(frozen=True)
class DynamicsBatch:
    """One batch of transitions ``(q, qd, u) -> (q_next, qd_next)`` over one control period.

    Attributes:
        q: Shape (batch, n_q), generalized coordinates at t.
        qd: Shape (batch, n_q), their time derivatives at t.
        u: Shape (batch, n_u), input held over [t, t+dt] (torques, or context for ``lnn_com``);
            ``n_u`` may be 0.
        q_next: Shape (batch, n_q), coordinates at t+dt.
        qd_next: Shape (batch, n_q), velocities at t+dt.
        qdd: optional Shape (batch, n_q), measured accelerations at t. When absent, losses that
            need one use the finite difference ``(qd_next - qd) / dt``.
        foot_force: optional Shape (batch, 12), Go1 ground force on each foot over the step (FL FR RL
            RR x xyz, N, heading frame); ``lnn_contact`` can supervise its lambda with it.
    """

    q: Tensor
    qd: Tensor
    u: Tensor
    q_next: Tensor
    qd_next: Tensor
    qdd: Tensor | None = None
    foot_force: Tensor | None = None

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def to(self, *args: Any, **kwargs: Any) -> DynamicsBatch:
        """Move / cast every tensor (same arguments as ``Tensor.to``)."""
        return DynamicsBatch(
            **{
                f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(*args, **kwargs))
                for f in dataclasses.fields(self)
            }
        )

    def __getitem__(self, index: Any) -> DynamicsBatch:
        """Index every tensor along the batch dimension (slice, index tensor, or mask)."""
        return DynamicsBatch(
            **{
                f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[index])
                for f in dataclasses.fields(self)
            }
        )

    def qdd_or_fd(self, dt: float) -> Tensor:
        """Measured ``qdd`` if present, else ``(qd_next - qd) / dt``. Shape (batch, n_q)."""
        return self.qdd if self.qdd is not None else (self.qd_next - self.qd) / dt


def _std_floor(std: Tensor, rel: float = 1e-3) -> Tensor:
    """Clamp per-dimension stds from below at ``rel`` times their mean (and 1e-12)."""
    floor = max(float(std.mean()) * rel, 1e-12) if std.numel() else 1e-12
    return std.clamp_min(floor)


def compute_stats(batch: DynamicsBatch, dt: float | None = None) -> dict[str, Tensor]:
    """Per-dimension statistics of a transition data set, for ``set_normalization``.

    Args:
        batch: the (training) transitions; tensors Shape (N, n).
        dt: control period; if given, ``qdd_mean/qdd_std`` of the finite-difference acceleration
            are included too.

    Returns:
        dict with ``{q,qd,u,dq,dqd}_{mean,std}`` (and ``qdd_*``), each Shape (n,), where
        ``dq = q_next - q`` and ``dqd = qd_next - qd``. Stds are floored at 1e-3 x their mean so
        a constant dimension never gets an infinite weight.
    """
    with torch.no_grad():
        parts = {
            "q": batch.q,
            "qd": batch.qd,
            "u": batch.u,
            "dq": batch.q_next - batch.q,
            "dqd": batch.qd_next - batch.qd,
        }
        if dt is not None:
            parts["qdd"] = batch.qdd_or_fd(dt)
        out: dict[str, Tensor] = {}
        for k, v in parts.items():
            out[f"{k}_mean"] = v.mean(0)
            out[f"{k}_std"] = _std_floor(v.std(0)) if v.shape[0] > 1 and v.shape[1] else torch.ones_like(v[0])
        return out


class DynamicsModel(nn.Module):
    """Interface every learned dynamics model implements.

    Attributes:
        n_q: number of generalized coordinates ``n`` (q and qd are both n-vectors).
        n_u: input dimension (torques, or context); may be 0.
        dt: control period in seconds advanced by :meth:`step`.
    """

    n_q: int
    n_u: int
    dt: float

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Advance one control period.

        Args:
            q: Shape (batch, n_q).
            qd: Shape (batch, n_q).
            u: Shape (batch, n_u).

        Returns:
            ``(q_next, qd_next)``, each Shape (batch, n_q).
        """
        raise NotImplementedError

    def rollout(self, q0: Tensor, qd0: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Open-loop multi-step prediction.

        Args:
            q0: Shape (batch, n_q), initial coordinates.
            qd0: Shape (batch, n_q), initial velocities.
            u: Shape (batch, H, n_u), inputs for each of the H steps.

        Returns:
            ``(q, qd)``, each Shape (batch, H, n_q): the states *after* steps 1..H (the initial
            state is not included).
        """
        if u.dim() != 3:
            raise ValueError(f"u must be (batch, H, n_u), got {tuple(u.shape)}")
        qs, qds = [], []
        q, qd = q0, qd0
        for t in range(u.shape[1]):
            q, qd = self.step(q, qd, u[:, t])
            qs.append(q)
            qds.append(qd)
        if not qs:
            empty = q0.new_zeros(q0.shape[0], 0, q0.shape[1])
            return empty, empty.clone()
        return torch.stack(qs, 1), torch.stack(qds, 1)

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """Scalar training loss on one batch (definition is variant specific)."""
        raise NotImplementedError

    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Set input/output/loss scaling buffers from :func:`compute_stats` output."""
        raise NotImplementedError


def coerce_config(cfg: Any, cls: type) -> Any:
    """Build a ``cls`` config from ``cfg`` (same type: returned as is; other dataclass: the
    fields both share are copied, the rest take ``cls`` defaults; ``None``: defaults)."""
    if cfg is None:
        return cls()
    if isinstance(cfg, cls):
        return cfg
    if dataclasses.is_dataclass(cfg):
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name in names})
    if isinstance(cfg, dict):
        return cls(**cfg)
    raise TypeError(f"cannot build {cls.__name__} from {type(cfg).__name__}")
