"""``lnn_eig``: a DeLaN whose network outputs the eigenbasis and eigenvalues of M itself.

The paper's "diagonalised" LNN is meant to make ``M^-1`` cheap. ``lnn_diag`` gets there by an
eigendecomposition of the learned ``M = L L^T + eps I`` (``torch.linalg.eigh``), which costs more than
the Cholesky solve it replaces. Here the head outputs the factors themselves::

    M(q) = S P(q) Lambda(q) P(q)^T S,     M(q)^-1 = S^-1 P Lambda^-1 P^T S^-1     (no factorisation)

* ``P = H_1 H_2 ... H_{n-1}``, a product of ``n - 1`` Householder reflections
  ``H_i = I - tau_i v_i v_i^T``, ``tau_i = 2 / (v_i^T v_i)``, with ``v_i = e_i + sum_{r > i} a_ri e_r``
  (the QR convention: zeros above ``i``, one at ``i``). Every orthogonal matrix is such a product up
  to column signs, which cancel in ``P Lambda P^T``, so this covers every SPD ``M``; ``P`` is
  orthonormal by construction (to round-off), and ``P x`` / ``P^T x`` are ``n - 1`` rank-one updates
  (``~n^2`` flops, never a dense ``P``).
* ``Lambda = diag(softplus(raw) + eps)`` (``eps`` the floor of ``M``'s eigenvalues in units of the prior's
  inertia, as ``lnn_fd``'s ``M = S (L L^T + eps I) S``).
* ``S = diag(M0)^1/2`` the physical scale of :class:`~learners.models.lagrangian.LNNConfig`'s mass prior
  (``S = I`` without a prior): ``P, Lambda`` diagonalise ``S^-1 M S^-1``, the mass matrix in
  coordinates where every prior inertia is one. With ``mass_prior="none"`` that is ``M`` itself.

The head has the same width as ``lnn_fd``'s (``n`` raw eigenvalues, ``n(n-1)/2`` reflection entries
``a_ri`` packed column by column, ``V``), the same trunk, ``F_theta``, units, loss and physical init:
zero head weights and biases from the eigendecomposition of ``S^-1 M0 S^-1`` (its eigenvectors'
Householder QR), so ``M(q) = M0`` at every q before training.

The Euler-Lagrange terms need ``Mdot qd`` and ``d/dq 1/2 qd^T M qd`` through P: both are hand-written
like the base class's (one tangent pass of the trunk along ``qd`` and a dual-number sweep over the
reflections for ``Mdot qd``; an adjoint sweep over the reflections seeding the base class's adjoint
trunk pass for the gradient), so no nested autograd. The differentiable path below works on
batch-first, full-length vectors; the no-grad inference path (CPU, batch >= ``INFERENCE_PATH_MIN_BATCH``)
does the same math batch-last on each reflection's active rows only, in per-thread work buffers
(``tests/learners/test_lagrangian_eig.py`` checks the two agree).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from learners.models.base import DynamicsBatch
from learners.models.lagrangian import LNNConfig, _Net
from learners.models.lnn import LNNFD


def householder_tails(Q: Tensor) -> Tensor:
    """Reflection entries ``a`` (packed column by column, Shape (n(n-1)/2,)) with
    ``H_1 ... H_{n-1} = Q D`` for an orthogonal ``Q`` Shape (n, n) and some ``D = diag(+-1)``.

    Householder QR of ``Q``: reflection ``i`` maps column ``i`` of the current matrix onto
    ``-sign(x_0) |x| e_i`` (never the degenerate case: the column below the diagonal has norm one),
    normalised so that ``v_i[i] = 1``.
    """
    n = Q.shape[0]
    A = Q.clone()
    out = []
    for i in range(n - 1):
        x = A[i:, i]
        alpha = -(1.0 if float(x[0]) >= 0 else -1.0) * x.norm()
        v = x.clone()
        v[0] -= alpha
        v = v / v[0]
        tau = 2.0 / v.dot(v)
        A[i:] -= tau * torch.outer(v, v @ A[i:])
        out.append(v[1:])
    return torch.cat(out)


class LNNEig(LNNFD):
    """:class:`~learners.models.lnn.LNNFD` with ``M = S P Lambda P^T S`` from the head (module docstring).

    Public physics as the base class (``mass_matrix``, ``coriolis``, ``gravity``, ``forward_dynamics``,
    ``step``, ...), plus :meth:`eigen` (``P``, ``Lambda``). ``cfg.solve`` and ``cfg.diag_shift`` are
    unused: the inverse comes from the parametrisation, and ``eps`` alone floors the eigenvalues.
    """

    variant = "lnn_eig"

    def __init__(self, cfg: LNNConfig) -> None:
        super().__init__(cfg)
        n = self.n_q
        # reflection entry p of the head (rows [n, n_tril)) is v_c[r], r > c, packed column by column
        c, r = torch.triu_indices(n, n, offset=1)
        self.register_buffer("hh_rows", r, persistent=False)
        self.register_buffer("hh_cols", c, persistent=False)
        # batch-first dense reflections Shape (n-1, n): gather from [a (n_tril - n), 1, 0]
        na = self.n_tril - n
        vmap = torch.full(((n - 1) * n,), na + 1, dtype=torch.long)
        vmap[torch.arange(n - 1) * n + torch.arange(n - 1)] = na
        vmap[c * n + r] = torch.arange(na)
        self.register_buffer("hh_dense", vmap, persistent=False)
        # batch-last: reflection i's entries below its diagonal are rows [hh_off[i], hh_off[i] + n-1-i)
        self.hh_off: tuple[int, ...] = tuple(i * (n - 1) - i * (i - 1) // 2 for i in range(n))
        self.register_buffer("hh_seg", c.clone(), persistent=False)  # reflection of each entry
        scale = self.l_scale if self._scaled else torch.ones(n)
        self.register_buffer("m_scale", scale.clone(), persistent=False)

    # ------------------------------------------------------------------ parametrisation
    def _init_head_from_prior(self, M0: Tensor) -> None:
        """Zero head weights; biases such that ``M(q) = M0`` at every q (float64 eigendecomposition
        of ``S^-1 M0 S^-1`` and the Householder QR of its eigenvectors), ``V = 0`` (+ prior)."""
        n = self.n_q
        d = M0.diagonal().sqrt()
        lam, Q = torch.linalg.eigh(M0 / d[:, None] / d[None, :])
        if float(lam.min()) <= self.eps:
            raise ValueError("the mass prior's smallest scaled eigenvalue is below eps; lower eps")
        x = lam - self.eps
        raw = x + torch.log(-torch.expm1(-x))  # softplus^-1
        with torch.no_grad():
            self.head.weight.zero_()
            b = torch.zeros(self.n_tril + 1, dtype=torch.float64)
            b[:n] = raw
            b[n : self.n_tril] = householder_tails(Q)
            self.head.bias.copy_(b.to(self.head.bias))

    def _head(self) -> tuple[Tensor, Tensor]:
        """Head weight Shape (n_tril + 1, width) and bias: no per-row scale (``S`` is applied to M)."""
        return self.head.weight, self.head.bias

    def _net(self, q: Tensor) -> _Net:
        """Trunk and heads at q Shape (batch, n_q). ``padded`` Shape (batch, n_tril + 1) holds
        ``[lambda (n), a (n(n-1)/2), V]``; ``sig`` is ``dlambda/draw``."""
        n, nt = self.n_q, self.n_tril
        ds, out, W1, Wh = self._trunk_and_head(q)
        raw = out[:, :n]
        lam = nn.functional.softplus(raw) + self.eps
        padded = torch.cat([lam, out[:, n:]], dim=1)
        return _Net(padded, out[:, nt], ds, torch.sigmoid(raw), W1, Wh)

    def _reflections(self, a: Tensor, zero_diag: bool = False) -> Tensor:
        """Dense reflection vectors Shape (batch, n-1, n) from the packed entries a Shape (batch,
        n(n-1)/2): ``v_i = e_i + a below i`` (``zero_diag``: the tangent, 0 at ``i``)."""
        one = a.new_zeros(a.shape[0], 1) if zero_diag else a.new_ones(a.shape[0], 1)
        src = torch.cat([a, one, a.new_zeros(a.shape[0], 1)], dim=1)
        return src.index_select(1, self.hh_dense).view(a.shape[0], self.n_q - 1, self.n_q)

    def eigen(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """``P(q)`` Shape (batch, n, n) (orthonormal) and ``lambda(q)`` Shape (batch, n) (> 0) with
        ``M = S P diag(lambda) P^T S``."""
        net = self._net(q)
        n = self.n_q
        Vh = self._reflections(net.padded[:, n : self.n_tril])
        tau = 2.0 / Vh.square().sum(2)
        A = torch.eye(n, dtype=q.dtype, device=q.device).expand(q.shape[0], n, n)
        for i in range(n - 2, -1, -1):  # P = H_1 (H_2 (... H_{n-1} I))
            v = Vh[:, i]
            A = A - (tau[:, i, None] * v).unsqueeze(2) * torch.einsum("bk,bkj->bj", v, A).unsqueeze(1)
        return A, net.padded[:, :n]

    def mass_factor(self, q: Tensor) -> Tensor:
        """A square-root factor ``G = S P Lambda^1/2`` (``M = G G^T``; not triangular). Shape (batch, n, n)."""
        P, lam = self.eigen(q)
        return self.m_scale.unsqueeze(1) * P * lam.sqrt().unsqueeze(1)

    def _mass_from_factor(self, L: Tensor) -> Tensor:
        return torch.bmm(L, L.transpose(1, 2))

    def mass_matrix(self, q: Tensor) -> Tensor:
        """``M(q) = S P Lambda P^T S``, symmetric positive definite. Shape (batch, n_q, n_q)."""
        P, lam = self.eigen(q)
        G = self.m_scale.unsqueeze(1) * P
        return torch.bmm(G * lam.unsqueeze(1), G.transpose(1, 2))

    def mass_matrix_dot(self, q: Tensor, qd: Tensor) -> Tensor:
        """``Mdot = dM/dq . qd`` (a Jacobian-vector product of :meth:`mass_matrix` by autograd; a
        diagnostic). Shape (batch, n_q, n_q)."""
        with torch.enable_grad():
            return torch.autograd.functional.jvp(self.mass_matrix, q, qd)[1]

    # ------------------------------------------------------------------ sweeps (differentiable, batch-first)
    @staticmethod
    def _sweep(Vh: Tensor, tau: Tensor, x: Tensor, transpose: bool) -> Tensor:
        """``P^T x`` (``transpose``) or ``P x``: x Shape (batch, n) -> Shape (batch, n)."""
        order = range(Vh.shape[1]) if transpose else range(Vh.shape[1] - 1, -1, -1)
        for i in order:
            v = Vh[:, i]
            x = x - (tau[:, i, None] * (v * x).sum(1, keepdim=True)) * v
        return x

    @staticmethod
    def _dual_sweep(Vh: Tensor, Vd: Tensor, tau: Tensor, taud: Tensor, x: Tensor, xd: Tensor,
                    transpose: bool, keep: list[Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """``(P^T x, d/dt P^T x)`` or ``(P x, d/dt P x)`` with x's tangent ``xd``, the reflections'
        tangents ``Vd`` Shape (batch, n-1, n) and ``taud``. ``keep`` collects each reflection's input."""
        order = range(Vh.shape[1]) if transpose else range(Vh.shape[1] - 1, -1, -1)
        for i in order:
            v, vd = Vh[:, i], Vd[:, i]
            t, td = tau[:, i, None], taud[:, i, None]
            a = (v * x).sum(1, keepdim=True)
            ad = (v * xd).sum(1, keepdim=True)
            b = (vd * x).sum(1, keepdim=True)
            if keep is not None:
                keep.append(x)
            xd = xd - v * (t * ad + td * a + t * b) - vd * (t * a)
            x = x - v * (t * a)
        return x, xd

    def _kinetic_eig(self, net: _Net, qd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``Mdot qd`` Shape (batch, n), ``y = P^T S qd`` Shape (batch, n), and the seed
        ``dT/dtheta`` Shape (batch, n_tril) (``[dT/dlambda, dT/da]``) for ``T = 1/2 sum lambda y^2``."""
        n, nt = self.n_q, self.n_tril
        lam = net.padded[:, :n]
        Vh = self._reflections(net.padded[:, n:nt])
        ld = self._tangent(net, qd)  # [dlambda/dt, da/dt]
        Vd = self._reflections(ld[:, n:], zero_diag=True)
        tau = 2.0 / Vh.square().sum(2)
        taud = -tau.square() * (Vh * Vd).sum(2)
        s = self.m_scale
        xs: list[Tensor] = []
        y, yd = self._dual_sweep(Vh, Vd, tau, taud, qd * s, torch.zeros_like(qd), True, xs)
        w = lam * y
        _r, rd = self._dual_sweep(Vh, Vd, tau, taud, w, ld[:, :n] * y + lam * yd, False)
        mdot_qd = rd * s
        # adjoint of T = 1/2 sum lambda y^2 through y = H_{n-1} ... H_1 x: cotangent of y is w
        xb = w
        grads = []
        for i in range(n - 2, -1, -1):
            v, t, x = Vh[:, i], tau[:, i, None], xs[i]
            e = (v * xb).sum(1, keepdim=True)
            a = (v * x).sum(1, keepdim=True)
            grads.append(t.square() * e * a * v - t * (a * xb + e * x))
            xb = xb - (t * e) * v
        vbar = torch.stack(grads[::-1], 1).flatten(1)  # (batch, (n-1) n), row i = dT/dv_i
        gp = torch.cat([0.5 * y.square(), vbar.index_select(1, self.hh_cols * n + self.hh_rows)], 1)
        return mdot_qd, y, gp

    def _terms(self, q: Tensor, qd: Tensor) -> tuple[_Net, Tensor]:
        """Network outputs and the bias force ``c + g = Mdot qd - d/dq (T - V)`` Shape (batch, n)."""
        net = self._net(q)
        mdot_qd, _y, gp = self._kinetic_eig(net, qd)
        bias = mdot_qd - self._reverse(net, gp, v_coef=-1.0)
        return net, (bias + self.grav_prior if self._grav else bias)

    def _mass_apply(self, net: _Net, x: Tensor, inverse: bool) -> Tensor:
        """``M x`` or ``M^-1 x`` (``inverse``) from the network outputs: x Shape (batch, n)."""
        n, nt, s = self.n_q, self.n_tril, self.m_scale
        lam = net.padded[:, :n]
        Vh = self._reflections(net.padded[:, n:nt])
        tau = 2.0 / Vh.square().sum(2)
        y = self._sweep(Vh, tau, x / s if inverse else x * s, transpose=True)
        y = y / lam if inverse else y * lam
        y = self._sweep(Vh, tau, y, transpose=False)
        return y / s if inverse else y * s

    def coriolis(self, q: Tensor, qd: Tensor) -> Tensor:
        """``c = Mdot qd - d/dq (1/2 qd^T M qd)``. Shape (batch, n_q)."""
        net = self._net(q)
        mdot_qd, _y, gp = self._kinetic_eig(net, qd)
        return mdot_qd - self._reverse(net, gp, v_coef=0.0)

    def kinetic_energy(self, q: Tensor, qd: Tensor) -> Tensor:
        """``T = 1/2 qd^T M qd = 1/2 sum lambda (P^T S qd)^2``. Shape (batch,)."""
        net = self._net(q)
        return self._kinetic_of(net, qd)

    def _kinetic_of(self, net: _Net, qd: Tensor) -> Tensor:
        n, nt = self.n_q, self.n_tril
        Vh = self._reflections(net.padded[:, n:nt])
        y = self._sweep(Vh, 2.0 / Vh.square().sum(2), qd * self.m_scale, transpose=True)
        return 0.5 * (net.padded[:, :n] * y.square()).sum(1)

    def energy(self, q: Tensor, qd: Tensor) -> Tensor:
        """Model energy ``1/2 qd^T M qd + V``. Shape (batch,)."""
        net = self._net(q)
        V = net.V + self.grav_prior[2] * q[:, 2] if self._grav else net.V
        return self._kinetic_of(net, qd) + V

    def _tau_from(self, net: _Net, bias: Tensor, force: Tensor | None, qdd: Tensor) -> Tensor:
        tau = self._mass_apply(net, qdd, inverse=False) + bias
        return tau if force is None else tau - force

    def solve_mass(self, L: Tensor, rhs: Tensor, route: str | None = None) -> Tensor:
        """Not available: lnn_eig has no triangular factor to solve with (see :meth:`forward_dynamics`)."""
        raise TypeError("lnn_eig inverts M through its own P and Lambda; use forward_dynamics")

    def forward_dynamics(self, q: Tensor, qd: Tensor, u: Tensor, route: str | None = None) -> Tensor:
        """``qdd = M^-1 (B u + F_theta - c - g)`` with ``M^-1 = S^-1 P Lambda^-1 P^T S^-1``.

        Args:
            q, qd: Shape (batch, n_q). u: Shape (batch, n_u). route: ignored (one route).

        Returns:
            qdd: Shape (batch, n_q); without grad mode, on CPU and for batch >= INFERENCE_PATH_MIN_BATCH
            from the inference path (same math).
        """
        if self._inference_path(q):
            return self._forward_dynamics_t(q, qd, u, "eig").t().clone(memory_format=torch.contiguous_format)
        net, bias = self._terms(q, qd)
        rhs = self.actuation(u) - bias
        if self.force is not None:
            rhs = rhs + self.external_force(q, qd, u)
        return self._mass_apply(net, rhs, inverse=True)

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Semi-implicit Euler as the base class (``cfg.substeps`` sub-steps). Shapes (batch, n_q)."""
        h = self.dt / self.cfg.substeps
        for _ in range(self.cfg.substeps):
            if self._inference_path(q):
                qdd = self._forward_dynamics_t(q, qd, u, "eig").t()
            else:
                qdd = self.forward_dynamics(q, qd, u)
            qd = qd + qdd * h
            q = q + qd * h
        return q, qd

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """:meth:`LNNFD.loss` (next-state MSE, plus the prior pin when its weight is set)."""
        return super().loss(batch)

    # ------------------------------------------------------------------ inference path (no autograd, batch-last)
    def _forward_dynamics_t(self, q: Tensor, qd: Tensor, u: Tensor, route: str) -> Tensor:
        """Inference-only :meth:`forward_dynamics`: ``qdd`` Shape (n_q, batch) (batch-last, in a work
        buffer valid until the next call from this thread)."""
        n = self.n_q
        A, tau, lam, bias = self._eig_terms_t(q, qd)
        # rhs = B u + F - (c + g), then x = S^-1 P Lambda^-1 P^T S^-1 rhs
        x = self._work("x", (n, q.shape[0]), q)
        if self.force is not None:
            torch.sub(self._external_force_t(q, qd, u).t(), bias, out=x)
        else:
            torch.neg(bias, out=x)
        if self.cfg.actuated and self.n_u:
            x[n - self.n_u :] += u.t()
        return self._inverse_t(A, tau, lam, x)

    def _inverse_t(self, A: Tensor, tau: Tensor, lam: Tensor, x: Tensor) -> Tensor:
        """``M^-1 x = S^-1 P Lambda^-1 P^T S^-1 x`` in place, batch-last and without autograd: two
        sweeps of rank-one updates on each reflection's active rows and one division.

        Args:
            A: Shape (n(n-1)/2, batch) reflection entries; tau: Shape (n-1, batch); lam: Shape (n, batch).
            x: Shape (n_q, batch), overwritten with the result (returned).
        """
        n, off, s = self.n_q, self.hh_off, self.m_scale.unsqueeze(1)
        x.div_(s)
        for transpose in (True, False):
            for i in (range(n - 1) if transpose else range(n - 2, -1, -1)):
                ai = A[off[i] : off[i + 1]]
                ta = (ai * x[i + 1 :]).sum(0).add_(x[i]).mul_(tau[i])
                x[i].sub_(ta)
                x[i + 1 :].addcmul_(ai, ta, value=-1.0)
            if transpose:
                x.div_(lam)
        return x.div_(s)

    def _eig_terms_t(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Inference-only network outputs and ``c + g``, batch-last (results in work buffers).

        The trunk, its tangent and adjoint passes as the base class's ``_bias_force_t``; between them
        the reflections act on each one's active rows ``i..n-1`` only (``v_i[i] = 1`` implicit), in place.

        Returns:
            ``A`` Shape (n(n-1)/2, batch) reflection entries, ``tau`` Shape (n-1, batch), ``lambda``
            Shape (n, batch), ``bias`` Shape (n, batch) = ``c + g = Mdot qd - d/dq (T - V)``.
        """
        n, nt, B = self.n_q, self.n_tril, q.shape[0]
        off = self.hh_off
        W1, b1 = self._first_layer()
        Wh, bh = self._head()
        Ws = [W1, *(lin.weight for lin in self.trunk[1:])]
        bs = [b1, *(lin.bias for lin in self.trunk[1:])]
        widths = [W.shape[0] for W in Ws]
        hs = [self._work(f"h{i}", (B, w), q) for i, w in enumerate(widths)]
        h, ds = self._features(q), []
        for i, (W, b) in enumerate(zip(Ws, bs)):
            a = torch.addmm(b, h, W.t(), out=hs[i])
            h, d = self._activate_into(a, self._work(f"d{i}", (B, widths[i]), q))
            ds.append(d)
        Hp = torch.addmm(bh[:nt].unsqueeze(1), Wh[:nt], h.t(), out=self._work("Hp", (nt, B), q))
        hd = self._features(qd)
        for i, W in enumerate(Ws):
            hd = torch.mm(hd, W.t(), out=hs[i]).mul_(ds[i])
        Hd = torch.mm(Wh[:nt], hd.t(), out=self._work("Hd", (nt, B), q))
        raw = Hp[:n]
        sig = torch.sigmoid(raw)
        lam = nn.functional.softplus(raw).add_(self.eps)
        lamd = Hd[:n].mul_(sig)
        A, Ad = Hp[n:], Hd[n:]  # reflection entries and their tangents, Shape (n(n-1)/2, batch)
        tau = q.new_zeros(n - 1, B).index_add_(0, self.hh_seg, A * A).add_(1.0).reciprocal_().mul_(2.0)
        taud = q.new_zeros(n - 1, B).index_add_(0, self.hh_seg, A * Ad).mul_(tau).mul_(tau).neg_()
        s = self.m_scale.unsqueeze(1)

        def dual(x: Tensor, xd: Tensor, order: range, keep: Tensor | None, dots: Tensor | None) -> None:
            for i in order:
                ai, adi = A[off[i] : off[i + 1]], Ad[off[i] : off[i + 1]]
                x0, xl, xd0, xdl = x[i], x[i + 1 :], xd[i], xd[i + 1 :]
                if keep is not None:
                    keep[off[i] + i : off[i + 1] + i + 1].copy_(x[i:])
                a = (ai * xl).sum(0).add_(x0)
                ad = (ai * xdl).sum(0).add_(xd0)
                b = (adi * xl).sum(0)
                if dots is not None:
                    dots[i] = a
                t, td = tau[i], taud[i]
                ta = a * t
                cv = ad.mul_(t).addcmul_(td, a).addcmul_(t, b)
                xd0.sub_(cv)
                xdl.addcmul_(ai, cv, value=-1.0).addcmul_(adi, ta, value=-1.0)
                x0.sub_(ta)
                xl.addcmul_(ai, ta, value=-1.0)

        # y = P^T S qd with its tangent; keep each reflection's input and v_i^T x_i for the adjoint
        y = torch.mul(qd.t(), s, out=self._work("y", (n, B), q))
        yd = self._work("yd", (n, B), q).zero_()
        xs = self._work("xs", (off[n - 1] + n - 1, B), q)
        dots = self._work("dots", (n - 1, B), q)
        dual(y, yd, range(n - 1), xs, dots)
        seed = self._work("seed", (nt + 1, B), q)  # [dT/dlambda * sig; dT/da; -1]
        torch.mul(y, y, out=seed[:n]).mul_(sig).mul_(0.5)
        rd = torch.mul(lamd, y, out=self._work("rd", (n, B), q)).addcmul_(lam, yd)  # d/dt (Lambda y)
        w = y.mul_(lam)  # y is not needed any more: w = Lambda y in its place
        r = torch.clone(w)
        dual(r, rd, range(n - 2, -1, -1), None, None)  # rd = Mdot qd / S
        # adjoint of T through the reflections, cotangent of y = w (overwritten in place)
        xb = w
        for i in range(n - 2, -1, -1):
            ai = A[off[i] : off[i + 1]]
            xin = xs[off[i] + i : off[i + 1] + i + 1]
            e = (ai * xb[i + 1 :]).sum(0).add_(xb[i])
            a, t = dots[i], tau[i]
            # dT/da_i = tau^2 e a a_i - tau (a xb_below + e x_below)
            g = seed[n + off[i] : n + off[i + 1]]
            torch.mul(ai, (t * t * e * a), out=g).addcmul_(xb[i + 1 :], t * a, value=-1.0)
            g.addcmul_(xin[1:], t * e, value=-1.0)
            te = t * e
            xb[i].sub_(te)
            xb[i + 1 :].addcmul_(ai, te, value=-1.0)
        seed[nt] = -1.0
        g = torch.mm(seed.t(), Wh, out=hs[-1])
        for i in range(len(Ws) - 1, 0, -1):
            g = torch.mm(g.mul_(ds[i]), Ws[i], out=hs[i - 1])
        gq = torch.mm(W1.t(), g.mul_(ds[0]).t())  # (m, batch)
        bias = rd.mul_(s)
        if self._all_features:
            bias.sub_(gq)
        else:
            bias.index_add_(0, self.feat_idx, gq, alpha=-1.0)
        if self._grav:
            bias.add_(self.grav_prior.unsqueeze(1))
        return A, tau, lam, bias

    def extra_repr(self) -> str:
        return f"n_q={self.n_q}, n_u={self.n_u}, M=S P Lambda P^T S (Householder), dt={self.dt}"


__all__ = ["LNNEig", "householder_tails"]
