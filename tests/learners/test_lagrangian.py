"""Math tests of the DeLaN network: hand-written derivatives, structure, solver routes."""

from __future__ import annotations

import dataclasses
import threading

import pytest
import torch

from learners.models import GO1_Q_FEATURE_INDEX, LNNConfig, lagrangian, make_model
from learners.models.lagrangian import LagrangianDynamics, column_major_tril, tril_indices
from learners.models.toy import DoublePendulum, Pendulum

F64 = torch.float64


def _model(variant: str = "lnn_fd", seed: int = 0, force_scale: float = 0.0, **kw) -> LagrangianDynamics:
    """Small random LNN in float64; ``force_scale`` > 0 randomises F_theta's zero-init output layer."""
    torch.manual_seed(seed)
    cfg = LNNConfig(**{"n_q": 4, "n_u": 2, "hidden": (32, 32), "force_hidden": (16,), **kw})
    model = make_model(variant, cfg).to(F64)
    if force_scale and model.force is not None:
        with torch.no_grad():
            for p in model.force.layers[-1].parameters():
                p.normal_(0.0, force_scale)
    # non-trivial normalisation so the folded first layer is exercised
    n, m = model.n_q, len(model.feat_idx)
    g = torch.Generator().manual_seed(seed + 1)
    stats = {
        "q_mean": torch.randn(n, generator=g, dtype=F64) * 0.1,
        "q_std": torch.rand(n, generator=g, dtype=F64) + 0.5,
        "qd_mean": torch.randn(n, generator=g, dtype=F64) * 0.1,
        "qd_std": torch.rand(n, generator=g, dtype=F64) + 0.5,
        "u_mean": torch.randn(model.n_u, generator=g, dtype=F64) * 0.1,
        "u_std": torch.rand(model.n_u, generator=g, dtype=F64) + 0.5,
    }
    model.set_normalization(stats)
    assert len(model.q_in_std) == m
    return model


def _states(model: LagrangianDynamics, batch: int = 6, seed: int = 3) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(batch, model.n_q, generator=g, dtype=F64)
    qd = torch.randn(batch, model.n_q, generator=g, dtype=F64)
    u = torch.randn(batch, model.n_u, generator=g, dtype=F64)
    return q, qd, u


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-300))


def _fd_coriolis(mass_matrix, q: torch.Tensor, qd: torch.Tensor, h: float = 1e-5) -> torch.Tensor:
    """Central finite differences: ``Mdot qd`` along qd and ``d/dq 1/2 qd^T M qd`` per coordinate."""
    mdot = (mass_matrix(q + h * qd) - mass_matrix(q - h * qd)) / (2 * h)
    grad = torch.zeros_like(q)
    for k in range(q.shape[1]):
        e = torch.zeros_like(q)
        e[:, k] = h
        tp = 0.5 * torch.einsum("bi,bij,bj->b", qd, mass_matrix(q + e), qd)
        tm = 0.5 * torch.einsum("bi,bij,bj->b", qd, mass_matrix(q - e), qd)
        grad[:, k] = (tp - tm) / (2 * h)
    return torch.einsum("bij,bj->bi", mdot, qd) - grad


# ----------------------------------------------------------------------------- (a) derivatives
@pytest.mark.parametrize("feature_index", [None, (0, 2, 3)])
@pytest.mark.parametrize("activation", ["tanh", "softplus"])
def test_coriolis_matches_central_differences(feature_index, activation):
    model = _model(q_feature_index=feature_index, activation=activation)
    q, qd, _ = _states(model)
    with torch.no_grad():
        c = model.coriolis(q, qd)
        c_fd = _fd_coriolis(model.mass_matrix, q, qd)
    assert _rel(c, c_fd) < 1e-4


def test_mass_matrix_dot_matches_central_differences():
    model = _model(q_feature_index=(1, 2, 3))
    q, qd, _ = _states(model)
    h = 1e-5
    with torch.no_grad():
        mdot_fd = (model.mass_matrix(q + h * qd) - model.mass_matrix(q - h * qd)) / (2 * h)
        assert _rel(model.mass_matrix_dot(q, qd), mdot_fd) < 1e-4


def test_gravity_matches_potential_and_energy_gradient():
    model = _model(q_feature_index=(0, 1, 3))
    q, qd, _ = _states(model)
    h = 1e-5
    with torch.no_grad():
        g = model.gravity(q)
        eye = torch.eye(model.n_q, dtype=F64)
        g_fd = torch.stack(
            [(model.potential(q + h * eye[k]) - model.potential(q - h * eye[k])) / (2 * h) for k in range(model.n_q)],
            1,
        )
        assert _rel(g, g_fd) < 1e-4
        # the energy gradient carries the same kinetic term as the Coriolis vector
        dE = torch.stack(
            [(model.energy(q + h * eye[k], qd) - model.energy(q - h * eye[k], qd)) / (2 * h) for k in range(model.n_q)],
            1,
        )
        kin_grad = model.mass_matrix_dot(q, qd).bmm(qd.unsqueeze(2)).squeeze(2) - model.coriolis(q, qd)
        assert _rel(kin_grad + g, dE) < 1e-4


def test_hand_written_passes_match_autograd_exactly():
    """Tangent and adjoint propagation agree with plain autograd to float64 round-off."""
    model = _model(q_feature_index=(0, 2, 3))
    q, qd, _ = _states(model)
    mdot_ref = torch.autograd.functional.jvp(model.mass_matrix, q, qd)[1]
    qq = q.clone().requires_grad_()
    (dT,) = torch.autograd.grad(0.5 * torch.einsum("bi,bij,bj->b", qd, model.mass_matrix(qq), qd).sum(), qq)
    (g_ref,) = torch.autograd.grad(model.potential(qq).sum(), qq)
    c_ref = torch.einsum("bij,bj->bi", mdot_ref, qd) - dT
    with torch.no_grad():
        assert _rel(model.coriolis(q, qd), c_ref) < 1e-12
        assert _rel(model.gravity(q), g_ref) < 1e-12
        assert _rel(model.bias_force(q, qd), c_ref + g_ref) < 1e-12


def test_toy_systems_coriolis_consistent_with_their_mass_matrix():
    g = torch.Generator().manual_seed(0)
    for system in (Pendulum(), DoublePendulum(m1=1.3, m2=0.7, l1=0.9, l2=1.2)):
        q = torch.randn(8, system.n_q, generator=g, dtype=F64)
        qd = torch.randn(8, system.n_q, generator=g, dtype=F64)
        c_fd = _fd_coriolis(system.mass_matrix, q, qd)
        assert float((system.coriolis(q, qd) - c_fd).abs().max()) < 1e-6
        qq = q.clone().requires_grad_()
        (gv,) = torch.autograd.grad(system.potential(qq).sum(), qq)
        assert torch.allclose(system.gravity(q), gv, atol=1e-12)


# ----------------------------------------------------------------------------- structure
def test_power_balance_dE_dt_equals_input_power():
    """Along the model's flow dE/dt = qd^T (B u + F): c carries no power (Mdot - 2C skew)."""
    model = _model(force_scale=0.3, q_feature_index=(0, 1, 3))
    q, qd, u = _states(model)
    h = 1e-5
    with torch.no_grad():
        qdd = model.forward_dynamics(q, qd, u)
        dE = (model.energy(q + h * qd, qd + h * qdd) - model.energy(q - h * qd, qd - h * qdd)) / (2 * h)
        power = (qd * (model.actuation(u) + model.external_force(q, qd, u))).sum(1)
    assert _rel(dE, power) < 1e-5


@pytest.mark.parametrize("n", [1, 3, 18])
def test_mass_matrix_symmetric_positive_definite(n):
    torch.manual_seed(n)
    model = make_model("lnn_fd", LNNConfig(n_q=n, n_u=min(n, 2), hidden=(32,))).to(F64)
    q = torch.randn(64, n, dtype=F64) * 3.0
    with torch.no_grad():
        M = model.mass_matrix(q)
        L = model.mass_factor(q)
    assert float((M - M.transpose(1, 2)).abs().max()) <= 1e-14 * float(M.abs().max())
    assert float(torch.linalg.eigvalsh(M).min()) >= model.eps * (1 - 1e-9)
    assert torch.equal(L, L.tril())
    assert bool((L.diagonal(dim1=1, dim2=2) > model.diag_shift * (1 - 1e-9)).all())


def test_tril_packing_layout():
    rows, cols = tril_indices(4)
    assert rows[:4].tolist() == cols[:4].tolist() == [0, 1, 2, 3]
    assert bool((rows >= cols).all())
    assert len({(int(r), int(c)) for r, c in zip(rows, cols)}) == 10


def test_inverse_dynamics_inverts_forward_dynamics():
    model = _model(force_scale=0.5)
    q, qd, u = _states(model)
    with torch.no_grad():
        qdd = model.forward_dynamics(q, qd, u)
        tau = model.inverse_dynamics(q, qd, qdd, u)
        M = model.mass_matrix(q)
        c, g, F = model.coriolis(q, qd), model.gravity(q), model.external_force(q, qd, u)
    assert _rel(tau, model.actuation(u)) < 1e-10
    assert _rel(torch.einsum("bij,bj->bi", M, qdd) + c + g - F, model.actuation(u)) < 1e-10


def test_input_matrix_actuates_last_coordinates():
    model = make_model("lnn_fd", LNNConfig(n_q=18, n_u=12, hidden=(8,)))
    B = model.input_matrix
    assert B.shape == (18, 12)
    assert torch.equal(B[:6], torch.zeros(6, 12)) and torch.equal(B[6:], torch.eye(12))
    u = torch.randn(3, 12)
    assert torch.equal(model.actuation(u), u @ B.T)


def test_features_outside_q_feature_index_do_not_matter():
    model = _model(q_feature_index=(1, 2), force_scale=0.3)
    q, qd, u = _states(model)
    q2 = q.clone()
    q2[:, 0] += 5.0
    q2[:, 3] -= 2.0
    with torch.no_grad():
        assert torch.equal(model.mass_matrix(q), model.mass_matrix(q2))
        assert torch.equal(model.forward_dynamics(q, qd, u), model.forward_dynamics(q2, qd, u))
        assert model.gravity(q)[:, [0, 3]].abs().max() == 0


# ----------------------------------------------------------------------------- (d) routes
def test_variants_with_same_weights_give_same_qdd_float64():
    model = _model("lnn_fd", force_scale=0.3, q_feature_index=(0, 1, 3))
    q, qd, u = _states(model, batch=32)
    cfg = model.cfg
    others = [make_model(v, cfg).to(F64) for v in ("lnn_diag", "lnn_id")]
    for other in others:
        other.load_state_dict(model.state_dict())
    with torch.no_grad():
        ref = model.forward_dynamics(q, qd, u)
        assert model.cfg.solve == "cholesky" and others[0].cfg.solve == "eig"
        for other in others:
            out = other.forward_dynamics(q, qd, u)
            assert float((out - ref).abs().max()) <= 1e-5 * max(1.0, float(ref.abs().max()))
            s1, s2 = model.step(q, qd, u), other.step(q, qd, u)
            assert torch.allclose(s1[0], s2[0], atol=1e-8) and torch.allclose(s1[1], s2[1], atol=1e-8)


def test_variants_with_same_weights_give_same_qdd_float32_go1_size():
    torch.manual_seed(0)
    cfg = LNNConfig(hidden=(64, 64), force_hidden=(32,), q_feature_index=GO1_Q_FEATURE_INDEX, eps=1e-2)
    fd, diag, inv = (make_model(v, cfg) for v in ("lnn_fd", "lnn_diag", "lnn_id"))
    diag.load_state_dict(fd.state_dict())
    inv.load_state_dict(fd.state_dict())
    q, qd, u = torch.randn(64, 18) * 0.3, torch.randn(64, 18), torch.randn(64, 12)
    with torch.no_grad():
        ref = fd.forward_dynamics(q, qd, u)
        ref64 = fd.to(F64).forward_dynamics(q.double(), qd.double(), u.double()).float()
        scale = float(ref64.abs().max())
        assert float((ref - ref64).abs().max()) < 1e-4 * scale
        for other in (diag, inv):  # each against the float64 reference, not against lnn_fd's own output
            assert float((other.forward_dynamics(q, qd, u) - ref64).abs().max()) < 1e-4 * scale
        # and the reference solves its equation of motion: M qdd = B u + F - c - g (float64)
        fd64 = fd.to(F64)
        q64, qd64, u64 = q.double(), qd.double(), u.double()
        tau = fd64.actuation(u64) + fd64.external_force(q64, qd64, u64) - fd64.bias_force(q64, qd64)
        lhs = torch.einsum("bij,bj->bi", fd64.mass_matrix(q64), ref64.double())
        assert float((lhs - tau).abs().max()) < 1e-4 * float(tau.abs().max())


def test_eps_zero_skips_factorisation_but_matches_cholesky():
    m0 = _model(eps=0.0, force_scale=0.2)
    q, qd, u = _states(m0)
    with torch.no_grad():
        a = m0.forward_dynamics(q, qd, u)
        b = m0.forward_dynamics(q, qd, u, route="eig")
        M = m0.mass_matrix(q)
        rhs = torch.einsum("bij,bj->bi", M, a)
        tau = m0.actuation(u) + m0.external_force(q, qd, u) - m0.bias_force(q, qd)
    assert _rel(a, b) < 1e-9
    assert _rel(rhs, tau) < 1e-10


# ----------------------------------------------------------------------------- autograd
def test_grad_mode_and_inference_mode_agree():
    """``step`` and ``forward_dynamics`` under ``no_grad`` (the inference path: the batch is at least
    ``INFERENCE_PATH_MIN_BATCH``) equal the differentiable autograd path, entry by entry."""
    model = _model(force_scale=0.3, q_feature_index=(0, 2, 3))
    q, qd, u = _states(model, batch=lagrangian.INFERENCE_PATH_MIN_BATCH)
    with torch.no_grad():
        assert model._inference_path(q)  # else this compares the autograd path with itself
        a = model.step(q, qd, u)
        qdd_inf = model.forward_dynamics(q, qd, u)
    assert not model._inference_path(q)
    b = model.step(q, qd, u)
    qdd_ref = model.forward_dynamics(q, qd, u).detach()
    torch.testing.assert_close(qdd_inf, qdd_ref, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(a[0], b[0].detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(a[1], b[1].detach(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 3])
def test_inference_path_step_is_semi_implicit_euler_by_hand(substeps):
    """``step`` is ``substeps`` semi-implicit Euler steps of ``h = dt / substeps`` with u held,
    ``qd' = qd + h qdd(q, qd, u)`` then ``q' = q + h qd'``: composed here by hand from
    ``forward_dynamics`` on the autograd path, and compared with ``step`` on the inference path (a
    batch of ``INFERENCE_PATH_MIN_BATCH`` under no_grad) and on the autograd path."""
    model = _model(force_scale=0.3, substeps=substeps)
    q, qd, u = _states(model, batch=lagrangian.INFERENCE_PATH_MIN_BATCH)
    h = model.dt / substeps
    qq, vv = q, qd
    for _ in range(substeps):
        vv = vv + h * model.forward_dynamics(qq, vv, u).detach()
        qq = qq + h * vv
    with torch.no_grad():
        assert model._inference_path(q)
        got = model.step(q, qd, u)
    for path in (got, tuple(x.detach() for x in model.step(q, qd, u))):
        torch.testing.assert_close(path[0], qq, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(path[1], vv, rtol=1e-10, atol=1e-12)
    assert float((qq - q).abs().max()) > 1e-4 and float((vv - qd).abs().max()) > 1e-4  # it moved


@pytest.mark.parametrize("route", ["cholesky", "eig"])
def test_forward_dynamics_gradcheck(route):
    torch.manual_seed(0)
    model = make_model("lnn_fd", LNNConfig(n_q=3, n_u=2, hidden=(6, 5), force_hidden=(4,), q_feature_index=(0, 2)))
    model = model.to(F64)
    with torch.no_grad():
        for p in model.force.layers[-1].parameters():
            p.normal_()
    q, qd, u = (torch.randn(3, k, dtype=F64, requires_grad=True) for k in (3, 3, 2))
    assert torch.autograd.gradcheck(lambda a, b, c: model.forward_dynamics(a, b, c, route=route), (q, qd, u))


def test_parameter_gradients_of_losses_are_finite_and_nonzero():
    from learners.models.base import DynamicsBatch

    for variant in ("lnn_fd", "lnn_diag", "lnn_id", "lnn_com"):
        torch.manual_seed(1)
        model = make_model(variant, LNNConfig(n_q=4, n_u=3, hidden=(16, 16), force_hidden=(8,)))
        n, nu = model.n_q, model.n_u
        batch = DynamicsBatch(
            q=torch.randn(32, n), qd=torch.randn(32, n), u=torch.randn(32, nu),
            q_next=torch.randn(32, n), qd_next=torch.randn(32, n),
        )
        loss = model.loss(batch)
        loss.backward()
        grads = {k: p.grad for k, p in model.named_parameters()}
        assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads.values()), variant
        assert float(grads["trunk.0.weight"].abs().sum()) > 0 and float(grads["head.weight"].abs().sum()) > 0


# ----------------------------------------------------------------------------- inference path
# Under no_grad and from INFERENCE_PATH_MIN_BATCH rows, forward_dynamics/step take a separate path
# (batch-last heads, a vectorised Cholesky, reused work buffers); it must compute the same numbers
# as the differentiable path. ``all_batches`` lowers the threshold so small batches take it too.
@pytest.fixture
def all_batches(monkeypatch):
    monkeypatch.setattr(lagrangian, "INFERENCE_PATH_MIN_BATCH", 0)


def test_inference_path_dispatch():
    model = _model()
    q = torch.zeros(lagrangian.INFERENCE_PATH_MIN_BATCH, model.n_q, dtype=F64)
    assert not model._inference_path(q)  # grad mode
    with torch.no_grad():
        assert model._inference_path(q) and not model._inference_path(q[1:])
    with torch.inference_mode():
        assert model._inference_path(q)


@pytest.mark.usefixtures("all_batches")
@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"q_feature_index": (0, 2, 3)},
        {"eps": 0.0},
        {"use_force": False, "hidden": (8,)},
        {"activation": "softplus", "hidden": (16, 8, 12)},
        {"n_u": 4},
        {"actuated": False},
        {"n_q": 1, "n_u": 0},
        {"force_inputs": ("qd",)},
        {"force_inputs": ("u", "q"), "q_feature_index": (1, 3)},
    ],
)
@pytest.mark.parametrize("route", ["cholesky", "eig"])
def test_inference_path_matches_autograd_path(kw, route):
    model = _model(force_scale=0.3, **kw)
    q, qd, u = _states(model, batch=16)
    ref = model.forward_dynamics(q, qd, u, route=route)
    assert ref.requires_grad  # the reference really is the differentiable path
    with torch.no_grad():
        out = model.forward_dynamics(q, qd, u, route=route)
        s_out = model.step(q, qd, u)
    s_ref = model.step(q, qd, u)
    assert _rel(out, ref.detach()) < 1e-12
    assert _rel(s_out[1], s_ref[1].detach()) < 1e-12 and _rel(s_out[0], s_ref[0].detach()) < 1e-12


def test_inference_path_bias_force_matches_autograd():
    """c + g of the inference path (batch-last) against plain autograd."""
    model = _model(q_feature_index=(0, 2, 3))
    q, qd, _ = _states(model)
    mdot_ref = torch.autograd.functional.jvp(model.mass_matrix, q, qd)[1]
    qq = q.clone().requires_grad_()
    (dT,) = torch.autograd.grad(0.5 * torch.einsum("bi,bij,bj->b", qd, model.mass_matrix(qq), qd).sum(), qq)
    (g_ref,) = torch.autograd.grad(model.potential(qq).sum(), qq)
    with torch.no_grad():
        P, bias = model._bias_force_t(q, qd)
        L = model.mass_factor(q)
    assert _rel(bias.t(), torch.einsum("bij,bj->bi", mdot_ref, qd) - dT + g_ref) < 1e-12
    r, c = column_major_tril(model.n_q)
    assert _rel(P.t(), L[:, r, c]) < 1e-14


def test_column_major_tril_layout():
    r, c = column_major_tril(4)
    expected = [(0, 0), (1, 0), (2, 0), (3, 0), (1, 1), (2, 1), (3, 1), (2, 2), (3, 2), (3, 3)]
    assert list(zip(r.tolist(), c.tolist())) == expected
    model = make_model("lnn_fd", LNNConfig(n_q=4, n_u=2, hidden=(8,)))
    assert model.cm_offsets == (0, 4, 7, 9)
    assert torch.equal(r[list(model.cm_offsets)], c[list(model.cm_offsets)])


def test_inference_path_float32_go1_size_matches_autograd():
    torch.manual_seed(0)
    model = make_model("lnn_fd", LNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX))
    batch = lagrangian.INFERENCE_PATH_MIN_BATCH  # the default threshold: no fixture here
    q, qd, u = torch.randn(batch, 18) * 0.3, torch.randn(batch, 18), torch.randn(batch, 12)
    ref = model.to(F64).forward_dynamics(q.double(), qd.double(), u.double()).detach().float()
    model = model.float()
    with torch.no_grad():
        assert model._inference_path(q)
        out = model.forward_dynamics(q, qd, u)
    assert float((out - ref).abs().max()) < 1e-4 * float(ref.abs().max())


@pytest.mark.usefixtures("all_batches")
@pytest.mark.parametrize("n_q, n_u", [(1, 0), (4, 2)])
def test_inference_path_outputs_do_not_alias_work_buffers(n_q, n_u):
    model = _model(n_q=n_q, n_u=n_u, force_scale=0.3)
    q, qd, u = _states(model)
    with torch.no_grad():
        qdd = model.forward_dynamics(q, qd, u)
        q1, qd1 = model.step(q, qd, u)
        kept = [t.clone() for t in (qdd, q1, qd1)]
        model.forward_dynamics(2 * q, -qd, u)
        model.step(2 * q, -qd, u)
    assert all(torch.equal(a, b) for a, b in zip((qdd, q1, qd1), kept))


@pytest.mark.usefixtures("all_batches")
def test_inference_path_work_buffers_modes_threads_and_cap(monkeypatch):
    model = _model(force_scale=0.3)
    q, qd, u = _states(model, batch=8)
    ref = model.forward_dynamics(q, qd, u).detach()
    with torch.inference_mode():  # buffers made here are inference tensors ...
        a = model.forward_dynamics(q, qd, u)
    with torch.no_grad():  # ... and must not be written to outside inference mode
        b = model.forward_dynamics(q, qd, u)
    assert _rel(a, ref) < 1e-12 and _rel(b, ref) < 1e-12
    model.free_inference_buffers()
    with monkeypatch.context() as mp:
        mp.setattr(lagrangian, "WORK_CACHE_BYTES", 0)  # nothing cached: fresh buffers each call
        with torch.no_grad():
            assert _rel(model.forward_dynamics(q, qd, u), ref) < 1e-12

    with torch.no_grad():
        refs = [model.forward_dynamics(q * (k + 1), qd, u) for k in range(3)]
    bad: list[int] = []

    def worker(k: int) -> None:
        with torch.no_grad():
            for _ in range(30):
                if not torch.equal(model.forward_dynamics(q * (k + 1), qd, u), refs[k]):
                    bad.append(k)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad


def test_config_validation():
    with pytest.raises(ValueError):
        LNNConfig(n_q=2, n_u=3)
    with pytest.raises(ValueError):
        LNNConfig(solve="lu")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        LNNConfig(n_q=3, q_feature_index=(0, 3))
    with pytest.raises(ValueError):
        LNNConfig(activation="gelu")
    with pytest.raises(ValueError):
        LNNConfig(force_inputs=("q", "qdd"))
    cfg = LNNConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.eps = 1.0  # type: ignore[misc]
    LNNConfig(n_q=6, n_u=36, actuated=False)  # context wider than q is fine when unactuated
