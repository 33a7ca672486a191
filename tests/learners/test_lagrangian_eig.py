"""lnn_eig (learners/models/lagrangian_eig.py): M = S P Lambda P^T S from the head, no factorisation.

P orthonormal, M SPD, forward dynamics equal to an explicit solve with M built from the same P and
Lambda, the hand-written Euler-Lagrange terms equal to autograd, gradients reaching every head row,
the no-grad inference path equal to the differentiable one, and the physical init M(q) = M0.
"""

from __future__ import annotations

import pytest
import torch

from learners.models import LNNConfig
from learners.models.base import DynamicsBatch
from learners.models.lagrangian import INFERENCE_PATH_MIN_BATCH, prior_mass_matrix
from learners.models.lagrangian_eig import LNNEig, householder_tails
from learners.registry import default_config, make_model

F64 = torch.float64


def _model(seed: int = 0, dtype: torch.dtype = F64, head_std: float = 0.3, **kw) -> LNNEig:
    """A lnn_eig with a randomised head (so P, Lambda vary with q) and F_theta's output layer."""
    torch.manual_seed(seed)
    cfg = LNNConfig(**{"n_q": 5, "n_u": 2, "hidden": (32, 32), "force_hidden": (16,), **kw})
    model = make_model("lnn_eig", cfg).to(dtype)
    assert isinstance(model, LNNEig)
    with torch.no_grad():
        model.head.weight.normal_(0.0, head_std)
        model.head.bias.add_(torch.randn_like(model.head.bias) * head_std)
        assert model.force is not None
        model.force.layers[-1].weight.normal_(0.0, 0.3)
    return model


def _states(model: LNNEig, batch: int = 8, seed: int = 3, dtype: torch.dtype = F64) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    n, m = model.n_q, model.n_u
    return tuple(torch.randn(batch, k, generator=g, dtype=F64).to(dtype) for k in (n, n, m))


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def _explicit_qdd(model: LNNEig, q, qd, u) -> torch.Tensor:
    """qdd from a dense solve with M = S P Lambda P^T S assembled from :meth:`LNNEig.eigen`, and the
    bias force from autograd of T = 1/2 qd^T M qd (Mdot qd by forward mode) and of V."""
    P, lam = model.eigen(q)
    S = model.m_scale
    M = (S[:, None] * P * lam.unsqueeze(1)) @ (S[:, None] * P).transpose(1, 2)
    with torch.enable_grad():
        qq = q.detach().clone().requires_grad_()
        T = 0.5 * torch.einsum("bi,bij,bj->b", qd, model.mass_matrix(qq), qd).sum()
        (dT,) = torch.autograd.grad(T, qq)
        (dV,) = torch.autograd.grad(model.potential(qq).sum(), qq)
        mdot = torch.autograd.functional.jvp(model.mass_matrix, q, qd)[1]
    bias = torch.einsum("bij,bj->bi", mdot, qd) - dT + dV
    rhs = model.actuation(u) + model.external_force(q, qd, u) - bias
    return torch.linalg.solve(M, rhs.unsqueeze(2)).squeeze(2)


def test_p_is_orthonormal_and_m_is_spd_at_go1_size_in_float32():
    model = _model(n_q=18, n_u=12, hidden=(64, 64), dtype=torch.float32, head_std=0.1)
    q, _qd, _u = _states(model, batch=64, dtype=torch.float32)
    with torch.no_grad():
        P, lam = model.eigen(q)
        M = model.mass_matrix(q)
    eye = torch.eye(18)
    assert float((P.transpose(1, 2) @ P - eye).abs().max()) < 1e-6
    assert float((P @ P.transpose(1, 2) - eye).abs().max()) < 1e-6
    assert bool((lam > 0).all())
    assert float((M - M.transpose(1, 2)).abs().max()) <= 1e-6 * float(M.abs().max())
    # the eigenvalues of S^-1 M S^-1 are Lambda (float64 check of the same weights)
    m64 = model.to(F64)
    with torch.no_grad():
        s = m64.m_scale
        Mt = m64.mass_matrix(q.to(F64)) / s[:, None] / s[None, :]
        lam64 = m64.eigen(q.to(F64))[1]
    torch.testing.assert_close(torch.linalg.eigvalsh(Mt), lam64.sort(1).values, rtol=1e-10, atol=1e-12)
    assert float(torch.linalg.eigvalsh(m64.mass_matrix(q.to(F64)).detach()).min()) > 0


@pytest.mark.parametrize("prior", ["none", "go1"])
def test_forward_dynamics_equal_an_explicit_solve(prior):
    kw = {"n_q": 18, "n_u": 12, "hidden": (32, 32)} if prior == "go1" else {}
    model = _model(mass_prior=prior, head_std=0.05, **kw)
    assert model._scaled == (prior == "go1")
    q, qd, u = _states(model)
    with torch.no_grad():
        ref = _explicit_qdd(model, q, qd, u)
        # the differentiable path (small batch) and the Euler-Lagrange pieces on their own
        assert _rel(model.forward_dynamics(q, qd, u), ref) < 1e-10
    with torch.enable_grad():
        assert _rel(model.forward_dynamics(q, qd, u).detach(), ref) < 1e-10
    tau = model.inverse_dynamics(q, qd, ref, u).detach()
    assert _rel(tau, model.actuation(u)) < 1e-10 if prior == "none" else _rel(tau[:, 6:], u) < 1e-9
    with torch.no_grad():
        T = model.kinetic_energy(q, qd)
        assert _rel(T, 0.5 * torch.einsum("bi,bij,bj->b", qd, model.mass_matrix(q), qd)) < 1e-12


def test_coriolis_equals_autograd():
    model = _model(q_feature_index=(0, 2, 3), activation="softplus")
    q, qd, _u = _states(model)
    mdot = torch.autograd.functional.jvp(model.mass_matrix, q, qd)[1]
    qq = q.clone().requires_grad_()
    (dT,) = torch.autograd.grad(0.5 * torch.einsum("bi,bij,bj->b", qd, model.mass_matrix(qq), qd).sum(), qq)
    with torch.no_grad():
        assert _rel(model.coriolis(q, qd), torch.einsum("bij,bj->bi", mdot, qd) - dT) < 1e-12


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_inference_path_equals_the_differentiable_path(dtype):
    model = _model(n_q=18, n_u=12, hidden=(32, 32), head_std=0.05, q_feature_index=(2, 3, 4, *range(6, 18)),
                   substeps=2, dtype=dtype)
    q, qd, u = _states(model, batch=INFERENCE_PATH_MIN_BATCH, dtype=dtype)
    assert model._inference_path(q) is False  # grad mode on
    with torch.enable_grad():
        ref = model.forward_dynamics(q, qd, u).detach()
        ref_step = [t.detach() for t in model.step(q, qd, u)]
    with torch.no_grad():
        assert model._inference_path(q)
        for _ in range(2):  # the second call reuses the work buffers
            fast = model.forward_dynamics(q, qd, u)
            fast_step = model.step(q, qd, u)
    tol = 1e-11 if dtype == F64 else 2e-4
    assert _rel(fast, ref) < tol
    for a, b in zip(fast_step, ref_step):
        assert _rel(a, b) < tol


def test_gradients_reach_every_head_row_and_f_theta():
    model = _model()
    q, qd, u = _states(model, batch=16)
    with torch.no_grad():
        qd_next = qd + 0.02 * torch.randn_like(qd)
        batch = DynamicsBatch(q=q, qd=qd, u=u, q_next=q + 0.02 * qd_next, qd_next=qd_next)
    loss = model.loss(batch)
    loss.backward()
    n, nt = model.n_q, model.n_tril
    gw, gb = model.head.weight.grad, model.head.bias.grad
    assert gw is not None and gb is not None and bool(torch.isfinite(gw).all())
    assert float(gw[:nt].abs().sum(1).min()) > 0 and float(gw[nt].abs().sum()) > 0  # every head row and V
    for p in (*model.trunk.parameters(), *model.force.parameters()):
        assert p.grad is not None and float(p.grad.abs().sum()) > 0
    # the biases enter only through the primal values (lambda, the reflections): central differences
    h = 1e-6
    for k in (0, n - 1, n, n + 3, nt - 1):
        with torch.no_grad():
            b0 = float(model.head.bias[k])
            model.head.bias[k] = b0 + h
            lp = float(model.loss(batch))
            model.head.bias[k] = b0 - h
            lm = float(model.loss(batch))
            model.head.bias[k] = b0
        fd = (lp - lm) / (2 * h)
        assert abs(float(gb[k]) - fd) <= 1e-6 * max(abs(fd), 1e-3), (k, float(gb[k]), fd)
        assert abs(fd) > 1e-8


def test_physical_init_is_the_prior_and_same_capacity_as_lnn_fd():
    model = make_model("lnn_eig", default_config("lnn_eig")).to(F64)
    fd = make_model("lnn_fd", default_config("lnn_fd"))
    assert sum(p.numel() for p in model.parameters()) == sum(p.numel() for p in fd.parameters())
    M0 = prior_mass_matrix(model.cfg)
    q = torch.randn(4, 18, dtype=F64) * 0.3
    with torch.no_grad():
        M = model.mass_matrix(q)
    assert float((M - M0).abs().max()) < 1e-6 * float(M0.abs().max())  # float32 head biases


def test_householder_tails_rebuild_the_basis():
    Q = torch.linalg.qr(torch.randn(6, 6, dtype=F64, generator=torch.Generator().manual_seed(1)))[0]
    a = householder_tails(Q)
    P = torch.eye(6, dtype=F64)
    off = 0
    for i in range(5):  # P = H_1 ... H_5 applied from the left in turn
        v = torch.zeros(6, dtype=F64)
        v[i], v[i + 1 :] = 1.0, a[off : off + 5 - i]
        off += 5 - i
        P = P @ (torch.eye(6, dtype=F64) - 2.0 * torch.outer(v, v) / v.dot(v))
    D = P.T @ Q  # the column signs
    torch.testing.assert_close(D.abs(), torch.eye(6, dtype=F64), rtol=0, atol=1e-12)
