"""DeLaN-style Lagrangian dynamics network (pure torch, no nested autodiff).

The network parameterises, for generalized coordinates ``q`` (n of them):

* the mass matrix ``M(q) = L(q) L(q)^T + eps*I``, ``L`` lower triangular with a positive diagonal
  (``softplus + diag_shift``), its ``n(n+1)/2`` entries from an MLP head;
* the potential energy ``V(q)``, a scalar head on the *same* MLP trunk (fusing the two nets saves
  a full trunk pass in every derivative below);
* a generalized external / contact force ``F_theta(q, qd, u)`` (a separate plain MLP, full n-vector).

Equations of motion (Euler-Lagrange with ``T = 1/2 qd^T M qd``)::

    M(q) qdd + c(q, qd) + g(q) = B u + F_theta(q, qd, u)
    c = Mdot qd - d/dq (1/2 qd^T M qd),      g = dV/dq

Note: the paper writes the Lagrangian as ``qd^T M qd - V`` (no 1/2). We use the physically correct
kinetic energy ``1/2 qd^T M qd``; with the 1/2 the Hessian ``d^2 L / d qd^2`` is exactly ``M``.

``B`` is ``[0_{(n-n_u) x n_u}; I_{n_u}]``: the inputs drive the *last* ``n_u`` coordinates (Go1: the
12 joints; the 6 base rows come first and are unactuated; the paper writes the blocks the other way
round because its q puts the joints first). With ``actuated=False`` there is no ``B u`` term and
``u`` is only a context input of ``F_theta`` (the reduced CoM model).

How the derivatives are computed (no Hessians, no ``torch.func``): the trunk is
``h_k = act(W_k h_{k-1} + b_k)``, so

* ``Mdot = dM/dq . qd`` is one forward-mode (tangent) pass along ``qd``:
  ``hdot_k = act'(a_k) * (W_k hdot_{k-1})``, then ``Ldot = head(hdot)`` and
  ``Mdot qd = Ldot (L^T qd) + L (Ldot^T qd)``;
* ``d/dq (1/2 qd^T M qd - V)`` is one hand-written reverse (adjoint) pass: with ``w = L^T qd``,
  ``dT/dL_ij = qd_i w_j``; pull that and ``-1`` (for ``-V``) back through the heads and the trunk.

Every step is a plain differentiable torch op, so the losses train by ordinary autograd and
inference needs no autograd at all (run it under ``torch.no_grad()``).

Under ``no_grad`` / ``inference_mode``, on CPU and for batches of at least ``INFERENCE_PATH_MIN_BATCH``,
:meth:`LagrangianDynamics.forward_dynamics` and ``step`` take an inference path with the same
math and a layout built for speed (see ``_bias_force_t``): the heads write L and Ldot batch-last,
packed column by column; the row/column sums of the kinetic terms are ``index_add_`` reductions;
``M = L L^T + eps*I`` is formed, Cholesky-factorised and solved in one vectorised right-looking
pass over the batch (batched LAPACK pays a per-matrix overhead that dominates for 18 x 18); and
the batch-sized intermediates live in per-thread work buffers reused across calls (fresh multi-MB
temporaries page-fault on every call). Results agree with the differentiable path to round-off
(``tests/learners/test_lagrangian.py``).
"""

from __future__ import annotations

import itertools
import threading
import weakref
from typing import NamedTuple

import torch
from torch import Tensor, nn

from learners.models.base import DynamicsBatch, DynamicsModel
from learners.models.lnn_config import (  # re-exported: the config lives in learners.models.lnn_config
    FORCE_INPUTS,  # noqa: F401
    LEGACY_LNN,
    LNNConfig,
    Solve,
    prior_mass_matrix,
)
from learners.models.mlp import MLP, activate, activate_with_grad

#: per-model, per-thread work buffers of the no-autograd inference path (see ``LagrangianDynamics._work``)
_WORKSPACES: weakref.WeakKeyDictionary[nn.Module, threading.local] = weakref.WeakKeyDictionary()
#: most bytes of work buffers kept per model and thread (batch 4096 in float32 needs ~35 MiB)
WORK_CACHE_BYTES = 128 * 2**20
#: smallest batch that takes the inference path: below it the extra per-op overhead of the
#: vectorised Cholesky loop costs more than batched LAPACK's per-matrix overhead (CPU, 18 x 18)
INFERENCE_PATH_MIN_BATCH = 256


def tril_indices(n: int) -> tuple[Tensor, Tensor]:
    """Row/column indices of the packed lower triangle: the n diagonal entries first, then the
    strictly-lower entries row by row. Each Shape (n(n+1)/2,)."""
    diag = torch.arange(n)
    r, c = torch.tril_indices(n, n, offset=-1)
    return torch.cat([diag, r]), torch.cat([diag, c])


def column_major_tril(n: int) -> tuple[Tensor, Tensor]:
    """Row/column indices of the lower triangle packed column by column (column j: rows j..n-1,
    the diagonal first), the layout of the inference path. Each Shape (n(n+1)/2,)."""
    c, r = torch.triu_indices(n, n)  # (c, r) row-major over the upper triangle = (r, c) by columns
    return r, c


class _Net(NamedTuple):
    """Trunk/head outputs at q (internal).

    padded: Shape (batch, n_tril + 1): the packed lower triangle of L (diagonal first, then row by
    row) and a zero column, so that the dense L is one gather (``_dense``).
    V: Shape (batch,) potential. ds: trunk activation derivatives, Shape (batch, width) each.
    sig: Shape (batch, n) softplus' of the raw diagonal.
    W1: Shape (width, m) first trunk layer with the input normalisation folded in.
    Wh: Shape (n_tril + 1, width) head weight with the per-row physical scale folded in.
    """

    padded: Tensor
    V: Tensor
    ds: list[Tensor]
    sig: Tensor
    W1: Tensor
    Wh: Tensor

    @property
    def packed(self) -> Tensor:
        """Packed lower triangle of L, Shape (batch, n_tril)."""
        return self.padded[:, :-1]


class LagrangianDynamics(DynamicsModel):
    """DeLaN network with forward/inverse dynamics; base class of the ``lnn_*`` variants.

    Args:
        cfg: :class:`LNNConfig`.

    All public methods take batched tensors: ``q, qd, qdd: Shape (batch, n_q)``,
    ``u: Shape (batch, n_u)``.
    """

    def __init__(self, cfg: LNNConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_q = n = cfg.n_q
        self.n_u = cfg.n_u
        self.dt = float(cfg.dt)
        self.eps = float(cfg.eps)
        self.diag_shift = float(cfg.diag_shift)
        self.activation = cfg.activation
        self.n_tril = n * (n + 1) // 2

        idx = tuple(range(n)) if cfg.q_feature_index is None else tuple(cfg.q_feature_index)
        self._all_features = idx == tuple(range(n))
        m = len(idx)
        self.register_buffer("feat_idx", torch.tensor(idx, dtype=torch.long), persistent=False)
        rows, cols = tril_indices(n)
        self.register_buffer("tril_rows", rows, persistent=False)
        self.register_buffer("tril_cols", cols, persistent=False)
        # dense position -> packed index (n_tril = the zero column of the padded layout)
        dense_src = torch.full((n * n,), self.n_tril, dtype=torch.long)
        dense_src[rows * n + cols] = torch.arange(self.n_tril)
        self.register_buffer("dense_src", dense_src, persistent=False)
        # 0/1 selection matrices: (v @ sel_rows)_i = sum of v_p over packed entries in row i
        sel = torch.zeros(2, self.n_tril, n)
        sel[0, torch.arange(self.n_tril), rows] = 1.0
        sel[1, torch.arange(self.n_tril), cols] = 1.0
        self.register_buffer("sel_rows", sel[0].clone(), persistent=False)
        self.register_buffer("sel_cols", sel[1].clone(), persistent=False)
        # column-major packing of the inference path (batch-last, see _bias_force_t): column j of L
        # (rows j..n-1, diagonal first) is the contiguous block [cm_offsets[j], cm_offsets[j] + n - j)
        cm_r, cm_c = column_major_tril(n)
        self.cm_offsets: tuple[int, ...] = tuple(j * n - j * (j - 1) // 2 for j in range(n))
        # head row of each column-major entry, then the V row: Shape (n_tril + 1,)
        cm_perm = torch.cat([dense_src[cm_r * n + cm_c], torch.tensor([self.n_tril])])
        self.register_buffer("cm_perm", cm_perm, persistent=False)
        self.register_buffer("cm_rows", cm_r, persistent=False)
        self.register_buffer("cm_cols", cm_c, persistent=False)
        self.register_buffer("cm_diag", torch.tensor(self.cm_offsets, dtype=torch.long), persistent=False)
        # dense (row-major n x n) position of every column-major entry
        self.register_buffer("cm_dense_pos", cm_r * n + cm_c, persistent=False)

        # normalisation buffers (set_normalization); the loss scales are per dimension
        self.register_buffer("q_in_mean", torch.zeros(m))
        self.register_buffer("q_in_std", torch.ones(m))
        self.register_buffer("q_scale", torch.ones(n))
        self.register_buffer("qd_scale", torch.ones(n))
        self.register_buffer("tau_scale", torch.ones(n))

        # physical scaling (see LNNConfig.mass_prior): L = diag(l_scale) L~, eps in units of diag(M0)
        M0 = prior_mass_matrix(cfg)
        self._scaled = M0 is not None
        s = M0.diagonal().sqrt() if M0 is not None else torch.ones(n, dtype=torch.float64)
        dflt = torch.get_default_dtype()
        self.register_buffer("l_scale", s.to(dflt))
        self.register_buffer("head_scale", torch.cat([torch.ones(n), s.to(dflt)[rows[n:]], torch.ones(1)]))
        self.register_buffer("eps_diag", (self.eps * s.square()).to(dflt))
        self.register_buffer("mass_prior", (M0 if M0 is not None else torch.eye(n, dtype=torch.float64)).to(dflt))
        grav = torch.zeros(n)
        if M0 is not None and cfg.gravity_prior:
            from learners.models.go1_physics import GRAVITY, total_mass

            grav[2] = total_mass() * GRAVITY
        self._grav = bool(grav.any())
        self.register_buffer("grav_prior", grav)

        dims = [m, *cfg.hidden]
        self.trunk = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(dims))
        # head rows: [0, n) raw diagonal of L, [n, n_tril) strictly-lower entries, n_tril: V
        self.head = nn.Linear(cfg.hidden[-1], self.n_tril + 1)
        if M0 is not None:
            self._init_head_from_prior(M0)

        self.force: MLP | None = None
        if cfg.use_force:
            f_in = sum({"q": m, "qd": n, "u": cfg.n_u}[k] for k in cfg.force_inputs)
            # zero output layer: the model starts conservative (F = 0)
            # its input normalisation buffers are set by set_normalization
            self.force = MLP(f_in, cfg.force_hidden, n, cfg.force_activation, zero_last=True, in_norm=True)
        # F = f @ force_map^T: M0 diag(std(dqd)/dt) in "accel" units (std set by set_normalization)
        self._force_mapped = cfg.use_force and cfg.force_units == "accel"
        self.register_buffer("force_map", self.mass_prior.clone())
        self.law: nn.Module | None = None
        if cfg.actuator == "pd":
            from learners.models.actuator_law import PDActuatorLaw

            self.law = PDActuatorLaw(passive=True)

    def _init_head_from_prior(self, M0: Tensor) -> None:
        """Zero head weights and biases such that ``M(q) = M0`` at every q, ``V = 0`` (+ prior)."""
        n = self.n_q
        d = M0.diagonal().sqrt()
        Mt = M0 / d[:, None] / d[None, :] - self.eps * torch.eye(n, dtype=M0.dtype)
        C = torch.linalg.cholesky(Mt)
        if float(C.diagonal().min()) <= self.diag_shift:
            raise ValueError("the mass prior's Cholesky diagonal is below diag_shift; lower eps / diag_shift")
        diag = C.diagonal() - self.diag_shift
        raw = diag + torch.log(-torch.expm1(-diag))  # softplus^-1
        with torch.no_grad():
            self.head.weight.zero_()
            b = torch.zeros(self.n_tril + 1, dtype=torch.float64)
            b[:n] = raw
            b[n : self.n_tril] = C[self.tril_rows[n:], self.tril_cols[n:]]
            self.head.bias.copy_(b.to(self.head.bias))

    def _head(self) -> tuple[Tensor, Tensor]:
        """Head weight Shape (n_tril + 1, width) and bias with the physical row scale folded in."""
        if not self._scaled:
            return self.head.weight, self.head.bias
        return self.head.weight * self.head_scale.unsqueeze(1), self.head.bias * self.head_scale

    # ------------------------------------------------------------------ helpers
    @property
    def input_matrix(self) -> Tensor:
        """``B``: Shape (n_q, n_u) = [0; I] (zeros if not actuated)."""
        w = self.head.weight
        B = w.new_zeros(self.n_q, self.n_u)
        if self.cfg.actuated and self.n_u:
            B[self.n_q - self.n_u :] = torch.eye(self.n_u, dtype=w.dtype, device=w.device)
        return B

    def actuation(self, u: Tensor) -> Tensor:
        """``B u``: u Shape (batch, n_u) -> Shape (batch, n_q) (zeros if not actuated)."""
        if not self.cfg.actuated or self.n_u == 0:
            return u.new_zeros(u.shape[0], self.n_q)
        if self.n_u == self.n_q:
            return u
        return torch.nn.functional.pad(u, (self.n_q - self.n_u, 0))

    def _features(self, q: Tensor) -> Tensor:
        """Selected coordinates: Shape (batch, n_q) -> Shape (batch, m) (not normalised: the
        normalisation is folded into the first layer, see :meth:`_first_layer`)."""
        return q if self._all_features else q.index_select(1, self.feat_idx)

    def _first_layer(self) -> tuple[Tensor, Tensor]:
        """First trunk layer with the input normalisation folded in: ``W / std`` Shape
        (width, m) and ``b - (W / std) mean`` Shape (width,)."""
        lin = self.trunk[0]
        W = lin.weight / self.q_in_std
        return W, lin.bias - torch.mv(W, self.q_in_mean)

    def _scatter_q(self, g: Tensor) -> Tensor:
        """Gradient w.r.t. the features Shape (batch, m) -> w.r.t. q Shape (batch, n_q)."""
        if self._all_features:
            return g
        return g.new_zeros(g.shape[0], self.n_q).index_copy_(1, self.feat_idx, g)

    def _dense(self, padded: Tensor) -> Tensor:
        """Padded packed triangle Shape (batch, n_tril + 1) (last column zero) -> dense lower
        triangular Shape (batch, n, n), by one gather."""
        n = self.n_q
        return padded.index_select(1, self.dense_src).view(-1, n, n)

    def _pad(self, packed: Tensor) -> Tensor:
        """Packed Shape (batch, n_tril) -> padded Shape (batch, n_tril + 1)."""
        return torch.nn.functional.pad(packed, (0, 1))

    def _lt_vec(self, packed: Tensor, x_rows: Tensor) -> Tensor:
        """``L^T x`` from the packed ``L`` and ``x`` gathered on its rows: Shape (batch, n)."""
        return torch.mm(packed * x_rows, self.sel_cols)

    def _trunk_and_head(self, q: Tensor) -> tuple[list[Tensor], Tensor, Tensor, Tensor]:
        """The trunk's forward pass at ``q`` Shape (batch, n_q): each layer's activation derivative (for the
        tangent / adjoint passes), the head's output (batch, head width), and the first layer's and the
        head's weights as used (the tangent and adjoint passes need both)."""
        W1, b1 = self._first_layer()
        h = self._features(q)
        ds: list[Tensor] = []
        for i, lin in enumerate(self.trunk):
            W, b = (W1, b1) if i == 0 else (lin.weight, lin.bias)
            h, d = activate_with_grad(torch.addmm(b, h, W.t()), self.activation)
            ds.append(d)
        Wh, bh = self._head()
        return ds, torch.addmm(bh, h, Wh.t()), W1, Wh

    def _net(self, q: Tensor) -> _Net:
        """Trunk and heads at ``q`` Shape (batch, n_q): packed ``L``, ``V`` and what the
        tangent/adjoint passes need."""
        n, nt = self.n_q, self.n_tril
        ds, out, W1, Wh = self._trunk_and_head(q)  # out (batch, n_tril + 1)
        raw_diag = out[:, :n].contiguous()  # elementwise ops on the strided slice are slow
        sig = torch.sigmoid(raw_diag)  # softplus'
        diag = nn.functional.softplus(raw_diag).add_(self.diag_shift)
        if self._scaled:
            sig, diag = sig * self.l_scale, diag * self.l_scale
        if torch.is_grad_enabled():
            V = out[:, nt]
            padded = torch.cat([diag, out[:, n:nt], out.new_zeros(out.shape[0], 1)], dim=1)
        else:  # inference: reuse the head output in place (saves copies)
            V = out[:, nt].clone()
            padded = out
            padded[:, :n] = diag
            padded[:, nt] = 0.0
        return _Net(padded, V, ds, sig, W1, Wh)

    def _tangent(self, net: _Net, qd: Tensor) -> Tensor:
        """Forward-mode derivative ``dL/dq . qd`` (packed, Shape (batch, n_tril))."""
        hd = self._features(qd)
        for i, (lin, d) in enumerate(zip(self.trunk, net.ds)):
            hd = torch.mm(hd, (net.W1 if i == 0 else lin.weight).t()).mul_(d)
        ld = torch.mm(hd, net.Wh[: self.n_tril].t())
        ld[:, : self.n_q] *= net.sig
        return ld

    def _reverse(self, net: _Net, gp: Tensor | None, v_coef: float) -> Tensor:
        """Hand-written adjoint pass: gradient w.r.t. q Shape (batch, n_q) of
        ``sum_p gp_p * L_p + v_coef * V`` (``gp``: Shape (batch, n_tril) seed on the packed ``L``,
        ``None`` for zero)."""
        n, nt = self.n_q, self.n_tril
        W = net.Wh
        if gp is not None:
            gp[:, :n] *= net.sig  # through softplus
            if v_coef != 0.0:
                g = torch.addmm(W[nt], gp, W[:nt], alpha=1.0, beta=v_coef)
            else:
                g = torch.mm(gp, W[:nt])
        else:
            g = (v_coef * W[nt]).expand(net.ds[-1].shape[0], -1).clone()
        # g is always a fresh matmul output here, so the activation derivative is applied in place
        for i in range(len(self.trunk) - 1, 0, -1):
            g = torch.mm(g.mul_(net.ds[i]), self.trunk[i].weight)
        # (W1^T g^T)^T: faster than g @ W1 for the narrow (batch, m) output
        g = torch.mm(net.W1.t(), g.mul_(net.ds[0]).t()).t()
        return self._scatter_q(g)

    def _kinetic(self, net: _Net, qd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``Mdot qd`` Shape (batch, n), ``w = L^T qd`` Shape (batch, n), and the seed
        ``dT/dL_p = qd_{row p} w_{col p}`` Shape (batch, n_tril) for ``T = 1/2 |L^T qd|^2``."""
        ld = self._tangent(net, qd)
        qr = qd.index_select(1, self.tril_rows)
        w = self._lt_vec(net.packed, qr)
        wd = self._lt_vec(ld, qr)
        w_c = w.index_select(1, self.tril_cols)
        # Mdot qd = Ldot (L^T qd) + L (Ldot^T qd), both on the packed triangle, summed per row
        mdot_qd = torch.mm(torch.addcmul(ld * w_c, net.packed, wd.index_select(1, self.tril_cols)), self.sel_rows)
        return mdot_qd, w, qr * w_c

    def _terms(self, q: Tensor, qd: Tensor) -> tuple[_Net, Tensor]:
        """Network outputs and the bias force ``c + g = Mdot qd - d/dq (T - V)`` Shape (batch, n)."""
        net = self._net(q)
        mdot_qd, _w, gp = self._kinetic(net, qd)
        bias = mdot_qd - self._reverse(net, gp, v_coef=-1.0)
        return net, (bias + self.grav_prior if self._grav else bias)

    def _mass_from_factor(self, L: Tensor) -> Tensor:
        M = torch.bmm(L, L.transpose(1, 2))
        if self.eps:
            M.diagonal(dim1=1, dim2=2).add_(self.eps_diag)
        return M

    def _force_input(self, q: Tensor, qd: Tensor, u: Tensor | None) -> Tensor:
        parts = []
        for k in self.cfg.force_inputs:
            if k == "q":
                parts.append(self._features(q))
            elif k == "qd":
                parts.append(qd)
            else:
                parts.append(q.new_zeros(q.shape[0], self.n_u) if u is None else u)
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)

    # ------------------------------------------------------------------ inference path (no autograd)
    # Same math as _terms / solve_mass, laid out for speed when no graph is recorded:
    # * the trunk runs batch-first; the heads write batch-last (Shape (n_tril, batch), rows in
    #   column-major packed order, so column j of L is a contiguous block of rows);
    # * the Cholesky factorisation and both triangular solves run vectorised over the batch in that
    #   layout (batched LAPACK pays a per-matrix overhead that dominates for 18 x 18 matrices);
    # * every batch-sized intermediate lives in a per-thread work buffer reused across calls
    #   (fresh multi-MB temporaries cost page faults on every call).
    @staticmethod
    def _inference_path(q: Tensor) -> bool:
        """Whether forward dynamics at ``q`` Shape (batch, n_q) take the inference path: no grad
        mode (nothing to differentiate), a CPU tensor (what it was measured and tuned on; the
        ``index_add_`` sums are not deterministic on CUDA) and a batch of at least
        ``INFERENCE_PATH_MIN_BATCH``."""
        return not torch.is_grad_enabled() and q.device.type == "cpu" and q.shape[0] >= INFERENCE_PATH_MIN_BATCH

    def _work(self, name: str, shape: tuple[int, ...], like: Tensor, zero: bool = False) -> Tensor:
        """Work buffer ``name`` of the calling thread: Shape ``shape``, dtype and device of
        ``like``; uninitialised, or zero-filled when first made if ``zero``. Reused by later calls
        with the same shape (up to ``WORK_CACHE_BYTES`` per model and thread, beyond that a fresh
        tensor that is not kept)."""
        local = _WORKSPACES.get(self)
        if local is None:
            local = _WORKSPACES.setdefault(self, threading.local())
        bufs: dict[str, Tensor] | None = getattr(local, "bufs", None)
        if bufs is None:
            bufs = local.bufs = {}
        t = bufs.get(name)
        if (
            t is not None
            and t.shape == shape
            and t.dtype == like.dtype
            and t.device == like.device
            and (torch.is_inference_mode_enabled() or not t.is_inference())
        ):
            return t
        bufs.pop(name, None)
        t = (torch.zeros if zero else torch.empty)(shape, dtype=like.dtype, device=like.device)
        if t.nbytes + sum(b.nbytes for b in bufs.values()) <= WORK_CACHE_BYTES:
            bufs[name] = t
        return t

    def free_inference_buffers(self) -> None:
        """Drop the work buffers of the no-autograd inference path (all threads)."""
        _WORKSPACES.pop(self, None)

    def _activate_into(self, a: Tensor, d_out: Tensor) -> tuple[Tensor, Tensor]:
        """Trunk activation in place on ``a`` and its derivative (written to ``d_out`` for tanh).
        Both Shape (batch, width)."""
        if self.activation == "tanh":
            y = a.tanh_()
            return y, torch.addcmul(y.new_ones(()), y, y, value=-1.0, out=d_out)
        return activate_with_grad(a, self.activation)

    def _bias_force_t(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor]:
        """Inference-only ``L`` and ``c + g``, batch-last (results live in work buffers).

        Args:
            q: Shape (batch, n_q).
            qd: Shape (batch, n_q).

        Returns:
            ``P``: Shape (n_tril, batch), L packed column by column (:func:`column_major_tril`);
            ``bias``: Shape (n_q, batch), ``c + g = Mdot qd - d/dq (T - V)``.
        """
        n, nt, B = self.n_q, self.n_tril, q.shape[0]
        W1, b1 = self._first_layer()
        # head rows in column-major order, the V row last: Shape (n_tril + 1, width)
        Wh0, bh0 = self._head()
        Wh = Wh0.index_select(0, self.cm_perm)
        Wl, bl = Wh[:nt], bh0.index_select(0, self.cm_perm[:nt])
        Ws = [W1, *(lin.weight for lin in self.trunk[1:])]
        bs = [b1, *(lin.bias for lin in self.trunk[1:])]
        widths = [W.shape[0] for W in Ws]
        # one buffer per layer (h_i) holds its primal output, then its tangent, then its adjoint
        hs = [self._work(f"h{i}", (B, w), q) for i, w in enumerate(widths)]
        # primal trunk, then the L head (batch-last)
        h, ds = self._features(q), []
        for i, (W, b) in enumerate(zip(Ws, bs)):
            a = torch.addmm(b, h, W.t(), out=hs[i])
            h, d = self._activate_into(a, self._work(f"d{i}", (B, widths[i]), q))
            ds.append(d)
        P = torch.addmm(bl.unsqueeze(1), Wl, h.t(), out=self._work("P", (nt, B), q))
        # tangent trunk along qd, then Ldot = dL/dq . qd
        hd = self._features(qd)
        for i, W in enumerate(Ws):
            hd = torch.mm(hd, W.t(), out=hs[i]).mul_(ds[i])
        Pd = torch.mm(Wl, hd.t(), out=self._work("Pd", (nt, B), q))
        # L's diagonal through softplus
        raw = P.index_select(0, self.cm_diag)
        sig = torch.sigmoid(raw)  # softplus'
        diag = nn.functional.softplus(raw).add_(self.diag_shift)
        if self._scaled:
            sig.mul_(self.l_scale.unsqueeze(1))
            diag.mul_(self.l_scale.unsqueeze(1))
        P.index_copy_(0, self.cm_diag, diag)
        Pd.index_copy_(0, self.cm_diag, Pd.index_select(0, self.cm_diag).mul_(sig))
        # kinetic terms on the packed triangle: w = L^T qd, wd = Ldot^T qd (sums over columns),
        # Mdot qd = Ldot w + L wd (sums over rows), adjoint seed dT/dL_p = qd_{row p} w_{col p}
        seed = self._work("seed", (nt + 1, B), q)  # [dT/dL; dT/dV = -1] for the adjoint GEMM
        qr = torch.index_select(qd.t().contiguous(), 0, self.cm_rows, out=seed[:nt])
        X = torch.mul(P, qr, out=self._work("X", (nt, B), q))
        w = q.new_zeros(n, B).index_add_(0, self.cm_cols, X)
        wd = q.new_zeros(n, B).index_add_(0, self.cm_cols, torch.mul(Pd, qr, out=X))
        wc = torch.index_select(w, 0, self.cm_cols, out=self._work("wc", (nt, B), q))
        X = torch.index_select(wd, 0, self.cm_cols, out=X).mul_(P).addcmul_(Pd, wc)
        bias = q.new_zeros(n, B).index_add_(0, self.cm_rows, X)
        gp = qr.mul_(wc)
        gp.index_copy_(0, self.cm_diag, gp.index_select(0, self.cm_diag).mul_(sig))
        seed[nt] = -1.0
        # adjoint pass of T - V back to the features (batch-last at the end)
        g = torch.mm(seed.t(), Wh, out=hs[-1])
        for i in range(len(Ws) - 1, 0, -1):
            g = torch.mm(g.mul_(ds[i]), Ws[i], out=hs[i - 1])
        gq = torch.mm(W1.t(), g.mul_(ds[0]).t())  # (m, batch)
        if self._all_features:
            bias.sub_(gq)
        else:
            bias.index_add_(0, self.feat_idx, gq, alpha=-1.0)
        if self._grav:
            bias.add_(self.grav_prior.unsqueeze(1))
        return P, bias

    def _cholesky_solve_t(self, P: Tensor, rhs: Tensor) -> Tensor:
        """Solve ``(L L^T + eps*I) x = rhs``, batch-last and without autograd.

        One right-looking pass over the augmented ``A = [M | rhs]`` (Shape (n, n+1, batch)) adds
        ``M = L L^T + eps*I`` column by column, factorises it (``M = C C^T``) and forward-
        substitutes ``y = C^-1 rhs`` (the last column); back-substitution then gives ``x = C^-T y``.

        Args:
            P: Shape (n_tril, batch), L packed column by column.
            rhs: Shape (n_q, batch); solved in place when it already is the last column of the work
                buffer ``A`` (as :meth:`_forward_dynamics_t` passes it).

        Returns:
            x: Shape (n_q, batch) (a view into the work buffer).
        """
        n, off = self.n_q, self.cm_offsets
        if self.eps == 0.0:  # L already is the Cholesky factor of M
            return self._tri_solve_t(P, rhs)
        A = self._work("A", (n, n + 1, P.shape[1]), P)
        if rhs.data_ptr() != A[:, n].data_ptr():
            A[:, n] = rhs
        for j in range(n):
            lj = P[off[j] : off[j] + n - j]  # column j of L: rows j..n-1, Shape (n-j, batch)
            if j == 0:  # the first rank-1 term of L L^T fills the whole (uninitialised) M block
                torch.mul(lj.unsqueeze(1), lj.unsqueeze(0), out=A[:, :n])
                A[:, :n].diagonal(dim1=0, dim2=1).add_(self.eps_diag)
            else:
                A[j:, j:n].addcmul_(lj.unsqueeze(1), lj.unsqueeze(0))
            d = A[j, j].sqrt_()
            row = A[j, j + 1 :].div_(d)  # C[j+1:, j] and y_j
            if j + 1 < n:
                A[j + 1 :, j + 1 :].addcmul_(row[:-1].unsqueeze(1), row.unsqueeze(0), value=-1.0)
        # now C[i, j] (i > j) = A[j, i] and C[j, j] = A[j, j]
        y = A[:, n]
        for j in range(n - 1, -1, -1):
            xj = y[j].div_(A[j, j])
            if j:
                y[:j].addcmul_(A[:j, j], xj, value=-1.0)
        return y

    def _tri_solve_t(self, P: Tensor, rhs: Tensor) -> Tensor:
        """Solve ``L L^T x = rhs`` (``eps == 0``) by two triangular solves on the packed factor.
        P: Shape (n_tril, batch) column-major packed L; rhs: Shape (n_q, batch) -> Shape (n_q, batch)."""
        n, off = self.n_q, self.cm_offsets
        y = rhs.clone()
        for j in range(n):  # forward, column-oriented: L y = rhs
            yj = y[j].div_(P[off[j]])
            if j + 1 < n:
                y[j + 1 :].addcmul_(P[off[j] + 1 : off[j] + n - j], yj, value=-1.0)
        for j in range(n - 1, -1, -1):  # backward: L^T x = y (row j of L^T = column j of L)
            if j + 1 < n:
                y[j].sub_((P[off[j] + 1 : off[j] + n - j] * y[j + 1 :]).sum(0))
            y[j].div_(P[off[j]])
        return y

    def _external_force_t(self, q: Tensor, qd: Tensor, u: Tensor | None) -> Tensor:
        """:meth:`external_force` of the inference path (same math, input and layer outputs in
        work buffers). Shapes as there; the result Shape (batch, n_q) is a work buffer."""
        f = self.force
        assert f is not None
        if f.out_norm:  # not how LagrangianDynamics builds F_theta; keep the plain path
            return self.external_force(q, qd, u)
        B = q.shape[0]
        x = self._work("f_in", (B, f.in_dim), q)
        col = 0
        for k in self.cfg.force_inputs:  # the concatenation of _force_input, written in place
            part = {"q": self._features(q), "qd": qd, "u": u}[k]
            width = {"q": len(self.feat_idx), "qd": self.n_q, "u": self.n_u}[k]
            if part is None:
                x[:, col : col + width].zero_()
            else:
                x[:, col : col + width] = part
            col += width
        h = x
        last = len(f.layers) - 1
        for i, lin in enumerate(f.layers):
            W, b = lin.weight, lin.bias
            if i == 0 and f.in_norm:  # as MLP.forward: the input normalisation folded into layer 0
                W = W / f.in_std
                b = b - torch.mv(W, f.in_mean)
            h = torch.addmm(b, h, W.t(), out=self._work(f"f{i}", (B, lin.out_features), q))
            if i < last:
                h = activate(h, f.activation)
        if self._force_mapped:
            h = torch.mm(h, self.force_map.t(), out=self._work("f_map", (B, self.n_q), q))
        return h

    def _forward_dynamics_t(self, q: Tensor, qd: Tensor, u: Tensor, route: Solve) -> Tensor:
        """Inference-only :meth:`forward_dynamics` (no autograd graph): ``qdd`` Shape (batch, n_q),
        possibly a view into a work buffer (valid until the next call from this thread)."""
        n = self.n_q
        P, bias = self._bias_force_t(q, qd)
        if route == "cholesky" and self.eps != 0.0:
            rhs = self._work("A", (n, n + 1, q.shape[0]), q)[:, n]  # solved in place
        else:
            rhs = torch.empty_like(bias)
        if self.force is not None:
            torch.sub(self._external_force_t(q, qd, u).t(), bias, out=rhs)
        else:
            torch.neg(bias, out=rhs)
        if self.cfg.actuated and self.n_u:
            rhs[n - self.n_u :] += u.t()
        if route == "cholesky":
            return self._cholesky_solve_t(P, rhs).t()
        return self._eig_solve_t(P, rhs)

    def _eig_solve_t(self, P: Tensor, rhs: Tensor) -> Tensor:
        """``x = V diag(1/lambda) V^T rhs`` from ``lambda, V = eigh(L L^T + eps*I)``, without
        autograd. P: Shape (n_tril, batch) column-major packed L; rhs: Shape (n_q, batch) -> x Shape
        (batch, n_q)."""
        n, B = self.n_q, P.shape[1]
        # dense L, batch-first; only the lower triangle is ever written, the rest stays zero
        L = self._work("L", (B, n * n), P, zero=True).index_copy_(1, self.cm_dense_pos, P.t()).view(B, n, n)
        M = torch.bmm(L, L.transpose(1, 2), out=self._work("M", (B, n, n), P))
        if self.eps:
            M.diagonal(dim1=1, dim2=2).add_(self.eps_diag)
        lam, V = torch.linalg.eigh(M)
        y = torch.mul(V, rhs.t().unsqueeze(2)).sum(1).div_(lam)  # Lambda^-1 V^T rhs, Shape (batch, n)
        return torch.mul(V, y.unsqueeze(1)).sum(2)

    # ------------------------------------------------------------------ public physics
    def mass_factor(self, q: Tensor) -> Tensor:
        """Lower-triangular ``L(q)`` with positive diagonal. Shape (batch, n_q, n_q)."""
        return self._dense(self._net(q).padded)

    def mass_matrix(self, q: Tensor) -> Tensor:
        """``M(q) = L L^T + eps*I``, symmetric positive definite. Shape (batch, n_q, n_q)."""
        return self._mass_from_factor(self.mass_factor(q))

    def potential(self, q: Tensor) -> Tensor:
        """Potential energy ``V(q)``. Shape (batch,)."""
        V = self._net(q).V
        return V + self.grav_prior[2] * q[:, 2] if self._grav else V

    def gravity(self, q: Tensor) -> Tensor:
        """``g(q) = dV/dq``. Shape (batch, n_q)."""
        g = self._reverse(self._net(q), None, v_coef=1.0)
        return g + self.grav_prior if self._grav else g

    def mass_matrix_dot(self, q: Tensor, qd: Tensor) -> Tensor:
        """``Mdot = dM/dq . qd``. Shape (batch, n_q, n_q)."""
        net = self._net(q)
        L, Ld = self._dense(net.padded), self._dense(self._pad(self._tangent(net, qd)))
        A = torch.bmm(Ld, L.transpose(1, 2))
        return A + A.transpose(1, 2)

    def coriolis(self, q: Tensor, qd: Tensor) -> Tensor:
        """Coriolis/centrifugal vector ``c = Mdot qd - d/dq (1/2 qd^T M qd)``. Shape (batch, n_q)."""
        net = self._net(q)
        mdot_qd, _w, gp = self._kinetic(net, qd)
        return mdot_qd - self._reverse(net, gp, v_coef=0.0)

    def bias_force(self, q: Tensor, qd: Tensor) -> Tensor:
        """``c(q, qd) + g(q)`` in one tangent + one adjoint pass. Shape (batch, n_q)."""
        return self._terms(q, qd)[1]

    def external_force(self, q: Tensor, qd: Tensor, u: Tensor | None = None) -> Tensor:
        """Learned generalized force ``F_theta(q, qd, u)`` (zeros if ``use_force`` is off; a
        missing ``u`` is read as zeros). Shape (batch, n_q)."""
        if self.force is None:
            return q.new_zeros(q.shape[0], self.n_q)
        f = self.force(self._force_input(q, qd, u))
        return f @ self.force_map.t() if self._force_mapped else f

    def kinetic_energy(self, q: Tensor, qd: Tensor) -> Tensor:
        """``T = 1/2 qd^T M qd``. Shape (batch,)."""
        w = self._lt_vec(self._net(q).packed, qd.index_select(1, self.tril_rows))
        return 0.5 * (w.square().sum(1) + (self.eps_diag * qd.square()).sum(1))

    def energy(self, q: Tensor, qd: Tensor) -> Tensor:
        """Model energy ``1/2 qd^T M qd + V``. Shape (batch,)."""
        net = self._net(q)
        w = self._lt_vec(net.packed, qd.index_select(1, self.tril_rows))
        V = net.V + self.grav_prior[2] * q[:, 2] if self._grav else net.V
        return 0.5 * (w.square().sum(1) + (self.eps_diag * qd.square()).sum(1)) + V

    def inverse_dynamics(self, q: Tensor, qd: Tensor, qdd: Tensor, u: Tensor | None = None) -> Tensor:
        """Generalized force the model needs for ``qdd``: ``tau = M qdd + c + g - F_theta``.

        Training target: ``B u`` (so ``B u - tau`` is the residual). ``u`` is only used as an
        input of ``F_theta`` (zeros if omitted). Returns Shape (batch, n_q).
        """
        net, bias = self._terms(q, qd)
        force = self.external_force(q, qd, u) if self.force is not None else None
        return self._tau_from(net, bias, force, qdd)

    def _tau_from(self, net: _Net, bias: Tensor, force: Tensor | None, qdd: Tensor) -> Tensor:
        """:meth:`inverse_dynamics` from the network outputs ``net``, the bias force and ``F_theta``
        (``None``: no F) at one (q, qd). Shapes (batch, n_q)."""
        v = self._lt_vec(net.packed, qdd.index_select(1, self.tril_rows))  # L^T qdd
        m_qdd = torch.mm(net.packed * v.index_select(1, self.tril_cols), self.sel_rows)  # L L^T qdd
        tau = m_qdd + self.eps_diag * qdd + bias
        return tau if force is None else tau - force

    def solve_mass(self, L: Tensor, rhs: Tensor, route: Solve | None = None) -> Tensor:
        """Solve ``(L L^T + eps*I) x = rhs`` for x. L Shape (batch, n, n), rhs Shape (batch, n).

        ``"cholesky"``: ``torch.linalg.cholesky`` + two triangular solves (``cholesky_solve``);
        with ``eps == 0`` the
        factorisation is skipped because ``L`` (positive diagonal) already is M's Cholesky factor.
        ``"eig"``: ``M^-1 = P diag(1/lambda) P^T`` from ``torch.linalg.eigh``.
        """
        route = route or self.cfg.solve
        if route == "cholesky":
            C = L if self.eps == 0.0 else torch.linalg.cholesky(self._mass_from_factor(L))
            # cholesky_solve as two triangular solves (the same math; faster for small batched C)
            y = torch.linalg.solve_triangular(C, rhs.unsqueeze(2), upper=False)
            return torch.linalg.solve_triangular(C.transpose(1, 2), y, upper=True).squeeze(2)
        if route == "eig":
            lam, P = torch.linalg.eigh(self._mass_from_factor(L))
            y = torch.bmm(rhs.unsqueeze(1), P).squeeze(1) / lam  # Lambda^-1 P^T rhs
            return torch.bmm(P, y.unsqueeze(2)).squeeze(2)
        raise ValueError(f"unknown solve route {route!r}")

    def forward_dynamics(self, q: Tensor, qd: Tensor, u: Tensor, route: Solve | None = None) -> Tensor:
        """``qdd`` solving ``M qdd = B u + F_theta - c - g``.

        Args:
            q: Shape (batch, n_q).
            qd: Shape (batch, n_q).
            u: Shape (batch, n_u).
            route: ``"cholesky"`` or ``"eig"``; default ``cfg.solve``.

        Returns:
            qdd: Shape (batch, n_q). Without grad mode this comes from the inference path (same
            math, see the module docstring).
        """
        route = route or self.cfg.solve
        if route not in ("cholesky", "eig"):
            raise ValueError(f"unknown solve route {route!r}")
        if self._inference_path(q):
            # a copy: the inference path returns a view into this thread's work buffer
            return self._forward_dynamics_t(q, qd, u, route).clone(memory_format=torch.contiguous_format)
        net, bias = self._terms(q, qd)
        rhs = self.actuation(u) - bias
        if self.force is not None:
            rhs = rhs + self.external_force(q, qd, u)
        return self.solve_mass(self._dense(net.padded), rhs, route)

    def forward(self, q: Tensor, qd: Tensor, u: Tensor) -> Tensor:
        """Alias of :meth:`forward_dynamics` (``qdd``, Shape (batch, n_q))."""
        return self.forward_dynamics(q, qd, u)

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Semi-implicit Euler: ``qd' = qd + qdd*h``, ``q' = q + qd'*h`` with ``h = dt / cfg.substeps``,
        repeated ``cfg.substeps`` times with ``u`` held. With ``cfg.actuator == "pd"`` u is the action
        Shape (batch, 12) and the joint torque is re-evaluated from it at every sub-step's state
        (:meth:`known_torque`). Shapes (batch, n_q)."""
        n = self.cfg.substeps
        h = self.dt / n
        if self.law is not None and n > 1 and self.cfg.substep_terms == "actuator":
            return self._step_held_terms(q, qd, u)
        action = u
        for _ in range(n):
            if self.law is not None:
                u = self.known_torque(q, qd, action)
            if self._inference_path(q):  # straight from the work buffer (forward_dynamics copies)
                qdd = self._forward_dynamics_t(q, qd, u, self.cfg.solve)
            else:
                qdd = self.forward_dynamics(q, qd, u)
            qd = qd + qdd * h
            q = q + qd * h
        return q, qd

    def _step_held_terms(self, q: Tensor, qd: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`step` with ``substep_terms="actuator"``: ``M`` (factorised once), ``c + g`` and ``F_theta``
        at the start state (F seeing the start-state torque); the PD law re-evaluated at every sub-step.
        q, qd Shape (batch, n_q), action Shape (batch, 12)."""
        n = self.cfg.substeps
        h = self.dt / n
        tau = self.known_torque(q, qd, action)
        net, bias = self._terms(q, qd)
        held = -bias if self.force is None else self.external_force(q, qd, tau) - bias
        L = self._dense(net.padded)
        C = L if self.eps == 0.0 else torch.linalg.cholesky(self._mass_from_factor(L))
        for i in range(n):
            if i:
                tau = self.known_torque(q, qd, action)
            rhs = (self.actuation(tau) + held).unsqueeze(2)
            y = torch.linalg.solve_triangular(C, rhs, upper=False)
            qdd = torch.linalg.solve_triangular(C.transpose(1, 2), y, upper=True).squeeze(2)
            qd = qd + qdd * h
            q = q + qd * h
        return q, qd

    def known_torque(self, q: Tensor, qd: Tensor, action: Tensor) -> Tensor:
        """The known joint torque of ``action`` Shape (batch, 12) at (q, qd) Shape (batch, 18): the PD
        actuator plus the MJCF's passive forces (``cfg.actuator == "pd"`` only). Shape (batch, 12)."""
        if self.law is None:
            raise ValueError("known_torque needs cfg.actuator == 'pd'")
        return self.law(action, q[:, 6:], qd[:, 6:])

    # ------------------------------------------------------------------ losses
    def fd_loss(self, batch: DynamicsBatch) -> Tensor:
        """Forward-dynamics loss: per-dimension normalised MSE of the integrated next state,
        ``w * mean(((q' - q_next)/q_scale)^2) + mean(((qd' - qd_next)/qd_scale)^2)`` with
        ``w = cfg.fd_q_weight`` (scales from ``set_normalization``: std of ``q_next - q`` and
        ``qd_next - qd``)."""
        q_next, qd_next = self.step(batch.q, batch.qd, batch.u)
        return self._fd_error(q_next, qd_next, batch)

    def _fd_error(self, q_next: Tensor, qd_next: Tensor, batch: DynamicsBatch) -> Tensor:
        """:meth:`fd_loss` of predicted ``q_next, qd_next`` Shape (batch, n_q)."""
        eqd = (qd_next - batch.qd_next) / self.qd_scale
        loss = eqd.square().mean()
        if self.cfg.fd_q_weight:
            eq = (q_next - batch.q_next) / self.q_scale
            loss = loss + self.cfg.fd_q_weight * eq.square().mean()
        return loss

    def id_loss(self, batch: DynamicsBatch) -> Tensor:
        """Inverse-dynamics loss ``mean(((B u - tau_pred)/tau_scale)^2)`` with ``tau_pred`` from
        :meth:`inverse_dynamics` at ``batch.qdd`` or the finite difference ``(qd_next - qd)/dt``."""
        qdd = batch.qdd_or_fd(self.dt)
        tau = self.inverse_dynamics(batch.q, batch.qd, qdd, batch.u)
        return ((self.actuation(batch.u) - tau) / self.tau_scale).square().mean()

    def physical_force_scale(self) -> Tensor:
        """Per-row unit of generalized force for the physical ID loss, Shape (n_q,): the force that
        gives one std of the finite-difference acceleration at the prior's inertia,
        ``diag(M0) * std(qd_next - qd) / dt`` (N on base position, N m on rpy and joints)."""
        return self.mass_prior.diagonal() * self.qd_scale / self.dt

    def physical_id_loss(self, batch: DynamicsBatch) -> Tensor:
        """Inverse-dynamics loss in physical units (dimensionless): the residual ``B u - tau_pred`` at
        the finite-difference acceleration ``(qd_next - qd)/dt`` -- the same 20 ms interval as the
        logged torque, which is the interval's mean -- divided per row by
        :meth:`physical_force_scale`. See :func:`id_residual_loss` for why this does not depend on
        the units of any coordinate."""
        qdd = (batch.qd_next - batch.qd) / self.dt
        tau = self.inverse_dynamics(batch.q, batch.qd, qdd, batch.u)
        return id_residual_loss(self.actuation(batch.u) - tau, self.mass_prior.diagonal(), self.qd_scale / self.dt)

    def mass_pin_loss(self, q: Tensor) -> Tensor:
        """``mean(((M[:3,:3](q) - m I) / m)^2)``: the base translational block of the true M is the
        total mass times I at every q (base position in the world frame); pins it to the prior's
        ``m = M0[0, 0]`` (only for a Go1 prior; zero otherwise). q Shape (batch, n_q) -> scalar."""
        if not self._scaled or self.n_q != 18:
            return q.new_zeros(())
        return self._mass_pin_of(self.mass_matrix(q))

    def _mass_pin_of(self, M: Tensor) -> Tensor:
        """:meth:`mass_pin_loss` of given mass matrices Shape (batch, n_q, n_q) (a Go1 prior)."""
        M = M[:, :3, :3]
        m = self.mass_prior[0, 0]
        return ((M - m * torch.eye(3, dtype=M.dtype, device=M.device)) / m).square().mean()

    def prior_pin_loss(self, q: Tensor) -> Tensor:
        """``mean((D^-1/2 (M(q) - M0) D^-1/2)^2)`` with ``D = diag(M0)``: how far the learned mass
        matrix strays from the prior, every entry relative to its rows' and columns' inertia
        (dimensionless). q Shape (batch, n_q) -> scalar."""
        return self._prior_pin_of(self.mass_matrix(q))

    def _prior_pin_of(self, M: Tensor) -> Tensor:
        """:meth:`prior_pin_loss` of given mass matrices Shape (batch, n_q, n_q)."""
        d = self.mass_prior.diagonal().rsqrt()
        return ((M - self.mass_prior) * d.unsqueeze(1) * d.unsqueeze(0)).square().mean()

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """Default training loss: :meth:`fd_loss`."""
        return self.fd_loss(batch)

    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Copy statistics (from :func:`learners.models.base.compute_stats`) into the buffers.

        Uses, when present: ``q_mean/q_std`` (trunk and F_theta q input, the selected features),
        ``qd_mean/qd_std`` and ``u_mean/u_std`` (F_theta inputs), ``dq_std/dqd_std`` (forward-
        dynamics loss scales ``q_scale/qd_scale``), ``tau_std`` (inverse-dynamics loss scale).
        Missing keys leave the buffer unchanged.
        """
        with torch.no_grad():
            def put(buf: Tensor, key: str, index: Tensor | None = None) -> None:
                if key in stats:
                    v = torch.as_tensor(stats[key]).to(buf)
                    buf.copy_(v if index is None else v.index_select(0, index))

            put(self.q_in_mean, "q_mean", self.feat_idx)
            put(self.q_in_std, "q_std", self.feat_idx)
            if self.force is not None:  # F_theta input: the concatenation in cfg.force_inputs order
                start = 0
                for k in self.cfg.force_inputs:
                    width = {"q": len(self.feat_idx), "qd": self.n_q, "u": self.n_u}[k]
                    sl = slice(start, start + width)
                    index = self.feat_idx if k == "q" else None
                    put(self.force.in_mean[sl], f"{k}_mean", index)
                    put(self.force.in_std[sl], f"{k}_std", index)
                    start += width
            put(self.q_scale, "dq_std")
            put(self.qd_scale, "dqd_std")
            put(self.tau_scale, "tau_std")
            if self._force_mapped and "dqd_std" in stats:  # F = M0 diag(std(dqd)/dt) f
                acc_std = torch.as_tensor(stats["dqd_std"]).to(self.force_map) / self.dt
                self.force_map.copy_(self.mass_prior * acc_std.unsqueeze(0))

    def extra_repr(self) -> str:
        return f"n_q={self.n_q}, n_u={self.n_u}, solve={self.cfg.solve!r}, dt={self.dt}"


def id_residual_loss(resid: Tensor, m_diag: Tensor, acc_std: Tensor) -> Tensor:
    """``mean((resid / (m_diag * acc_std))^2)``: an inverse-dynamics residual (generalized force)
    measured in units of "the force that makes one std of acceleration at the prior's inertia".

    Under a change of units of coordinate i (``q_i -> k q_i``), generalized forces scale as ``1/k``,
    inertias as ``1/k^2`` and accelerations as ``k``, so every term is unchanged: the loss does not
    depend on whether the base rows are in m or cm, rad or degrees.

    Args:
        resid: Shape (batch, n), ``B u - tau_pred``.
        m_diag: Shape (n,), prior inertia ``diag(M0)``.
        acc_std: Shape (n,), std of the acceleration of each coordinate.
    """
    return (resid / (m_diag * acc_std)).square().mean()


def num_params(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


__all__ = ["LEGACY_LNN", "LNNConfig", "LagrangianDynamics", "Solve", "id_residual_loss", "num_params",
           "prior_mass_matrix", "tril_indices"]
