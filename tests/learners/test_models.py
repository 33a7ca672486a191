"""Model-level tests: registry, shapes, normalisation, and small training runs on toy systems."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import pytest
import torch

from learners.models import (
    BNN,
    VARIANTS,
    BNNConfig,
    DynamicsBatch,
    DynamicsModel,
    LNNCoM,
    LNNConfig,
    ObsBNN,
    ObsBNNConfig,
    compute_stats,
    make_model,
)
from learners.models.bench import bench_dynamics
from learners.models.toy import DoublePendulum, Pendulum, make_transitions, simulate
from learners.registry import GO1_ONLY


@contextlib.contextmanager
def _threads(n: int) -> Iterator[None]:
    """Small nets train faster (and reproducibly) on one thread; restore the setting after."""
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _train(
    model: DynamicsModel, data: DynamicsBatch, steps: int, lr: float, batch: int, seed: int = 0, clip: float = 1.0
) -> float:
    """Adam + cosine decay + gradient-norm clipping on random minibatches; returns the last loss."""
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    loss = torch.tensor(float("nan"))
    for _ in range(steps):
        idx = torch.randint(0, len(data), (batch,), generator=g)
        loss = model.loss(data[idx])
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        opt.step()
        sched.step()
    return float(loss.detach())


# ----------------------------------------------------------------------------- registry / shapes
@pytest.mark.parametrize("variant", VARIANTS)
def test_make_model_defaults_are_go1_sized(variant):
    model = make_model(variant)
    assert isinstance(model, DynamicsModel)
    assert model.dt == 0.02
    if variant == "lnn_com":
        assert (model.n_q, model.n_u) == (6, 36) and not model.cfg.actuated
    else:
        assert (model.n_q, model.n_u) == (18, 12)
    if variant == "lnn_diag":
        assert model.cfg.solve == "eig"


def test_make_model_unknown_variant_and_config_coercion():
    with pytest.raises(ValueError, match="unknown dynamics variant"):
        make_model("lnn_xyz")
    cfg = LNNConfig(n_q=4, n_u=2, hidden=(16, 8), dt=0.01, q_feature_index=(1, 2))
    bnn = make_model("bnn", cfg)
    assert isinstance(bnn, BNN) and bnn.cfg == BNNConfig(n_q=4, n_u=2, hidden=(16, 8), dt=0.01, q_feature_index=(1, 2))
    com = make_model("lnn_com", cfg)
    assert not com.cfg.actuated and com.n_q == 4
    assert make_model("lnn_fd", {"n_q": 3, "n_u": 1, "hidden": (8,)}).n_q == 3


@pytest.mark.parametrize("variant", [v for v in VARIANTS if v not in GO1_ONLY])
@pytest.mark.parametrize("horizon", [0, 1, 5])
def test_rollout_shapes(variant, horizon):
    cfg = LNNConfig(n_q=5, n_u=3, hidden=(16, 16), force_hidden=(8,))
    model = make_model(variant, cfg)
    b = 4
    q0, qd0 = torch.randn(b, 5), torch.randn(b, 5)
    u = torch.randn(b, horizon, model.n_u)
    with torch.no_grad():
        qs, qds = model.rollout(q0, qd0, u)
        q1, qd1 = model.step(q0, qd0, u[:, 0] if horizon else torch.randn(b, model.n_u))
    assert qs.shape == qds.shape == (b, horizon, 5)
    assert q1.shape == qd1.shape == (b, 5)
    if horizon:
        assert torch.allclose(qs[:, 0], q1) and torch.allclose(qds[:, 0], qd1)
        assert bool(torch.isfinite(qs).all() and torch.isfinite(qds).all())


def test_rollout_rejects_2d_inputs_and_handles_unactuated():
    model = make_model("lnn_fd", LNNConfig(n_q=2, n_u=0, hidden=(8,)))
    with pytest.raises(ValueError):
        model.rollout(torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2))
    qs, _ = model.rollout(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 7, 0))
    assert qs.shape == (3, 7, 2)


def test_semi_implicit_euler_step():
    model = make_model("lnn_fd", LNNConfig(n_q=3, n_u=3, hidden=(8,), dt=0.05)).double()
    q, qd, u = torch.randn(2, 3).double(), torch.randn(2, 3).double(), torch.randn(2, 3).double()
    with torch.no_grad():
        qdd = model.forward_dynamics(q, qd, u)
        q1, qd1 = model.step(q, qd, u)
    assert torch.allclose(qd1, qd + 0.05 * qdd)
    assert torch.allclose(q1, q + 0.05 * qd1)


def test_lnn_com_is_driven_only_through_force_context():
    model = make_model("lnn_com", LNNCoM.default_config(n_context=7, hidden=(16,), force_hidden=(8,)))
    assert model.n_u == 7 and model.cfg.q_feature_index == (2, 3, 4)
    q, qd = torch.randn(5, 6), torch.randn(5, 6)
    u1, u2 = torch.randn(5, 7), torch.randn(5, 7)
    with torch.no_grad():
        # F_theta starts at zero: the context has no effect, and there is no B u term
        assert torch.equal(model.forward_dynamics(q, qd, u1), model.forward_dynamics(q, qd, u2))
        assert torch.equal(model.actuation(u1), torch.zeros(5, 6))
        for p in model.force.layers[-1].parameters():
            p.normal_()
        assert not torch.allclose(model.forward_dynamics(q, qd, u1), model.forward_dynamics(q, qd, u2))


def test_state_dict_moves_between_lnn_variants_and_reloads():
    cfg = LNNConfig(n_q=4, n_u=2, hidden=(16,), force_hidden=(8,))
    a = make_model("lnn_fd", cfg)
    stats = {"q_mean": torch.randn(4), "q_std": torch.rand(4) + 0.5, "dq_std": torch.rand(4) + 0.1}
    a.set_normalization(stats)
    for v in ("lnn_diag", "lnn_id", "lnn_fd"):
        b = make_model(v, cfg)
        b.load_state_dict(a.state_dict())
        assert torch.equal(b.q_in_std, a.q_in_std) and torch.equal(b.q_scale, a.q_scale)


# ----------------------------------------------------------------------------- normalisation
def test_compute_stats_and_batch_helpers():
    g = torch.Generator().manual_seed(0)
    batch = DynamicsBatch(
        q=torch.randn(100, 3, generator=g), qd=torch.randn(100, 3, generator=g), u=torch.randn(100, 2, generator=g),
        q_next=torch.randn(100, 3, generator=g), qd_next=torch.randn(100, 3, generator=g),
    )
    stats = compute_stats(batch, dt=0.1)
    for k in ("q", "qd", "u", "dq", "dqd", "qdd"):
        assert stats[f"{k}_mean"].shape == stats[f"{k}_std"].shape
    assert torch.allclose(stats["qdd_std"], ((batch.qd_next - batch.qd) / 0.1).std(0))
    sub = batch[torch.arange(10)]
    assert len(sub) == 10 and sub.qdd is None
    assert batch.to(torch.float64).q.dtype == torch.float64
    const = DynamicsBatch(*(torch.zeros(5, 2) for _ in range(5)))
    assert bool((compute_stats(const)["q_std"] > 0).all())


def test_bnn_normalisation_round_trip():
    torch.manual_seed(0)
    model = make_model("bnn", BNNConfig(n_q=3, n_u=2, hidden=(16,), q_feature_index=(0, 2)))
    q, qd, u = torch.randn(8, 3), torch.randn(8, 3), torch.randn(8, 2)
    stats = {}
    for key, width in (("q", 3), ("qd", 3), ("u", 2), ("dq", 3), ("dqd", 3)):
        stats[f"{key}_mean"] = torch.randn(width)
        stats[f"{key}_std"] = torch.rand(width) + 0.5
    model.set_normalization(stats)
    x = torch.cat([q[:, [0, 2]], qd, u], 1)
    mean = torch.cat([stats["q_mean"][[0, 2]], stats["qd_mean"], stats["u_mean"]])
    std = torch.cat([stats["q_std"][[0, 2]], stats["qd_std"], stats["u_std"]])
    h = (x - mean) / std
    layers = model.net.layers
    h = torch.tanh(layers[0](h))
    y = layers[1](h)
    expect = y * torch.cat([stats["dq_std"], stats["dqd_std"]]) + torch.cat([stats["dq_mean"], stats["dqd_mean"]])
    with torch.no_grad():
        dq, dqd = model(q, qd, u)
        q1, qd1 = model.step(q, qd, u)
    assert torch.allclose(torch.cat([dq, dqd], 1), expect.detach(), atol=1e-5)
    assert torch.allclose(q1, q + dq) and torch.allclose(qd1, qd + dqd)


def test_obs_bnn_shapes_loss_and_training():
    torch.manual_seed(0)
    model = ObsBNN(ObsBNNConfig(n_obs=6, n_act=2, hidden=(32,)))
    A = torch.randn(8, 6) * 0.1
    obs, act = torch.randn(256, 6), torch.randn(256, 2)
    nxt = obs + torch.cat([obs, act], 1) @ A
    model.set_normalization(ObsBNN.compute_stats(obs, act, nxt))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    with torch.no_grad():
        first = float(model.loss(obs, act, nxt))
    with _threads(1):
        for _ in range(100):
            loss = model.loss(obs, act, nxt)
            opt.zero_grad()
            loss.backward()
            opt.step()
    assert float(loss.detach()) < 0.1 * first
    assert model(obs, act).shape == (256, 6)
    assert model.rollout(obs[:3], torch.randn(3, 4, 2)).shape == (3, 4, 6)
    free = ObsBNN(ObsBNNConfig(n_obs=5, n_act=0, hidden=(8,)))
    assert free(torch.randn(2, 5)).shape == (2, 5)


# ----------------------------------------------------------------------------- (b) mass matrix
def _mass_matrix_recovery(
    steps: int, train_range: float, eval_range: float, seed: int = 0, lr: float = 1e-2, batch: int = 512,
    hidden: tuple[int, ...] = (64, 64), qd_range: float = 3.0, u_std: float = 10.0,
) -> float:
    """Train lnn_fd on actuated double-pendulum transitions (RK4 ground truth); return the
    relative Frobenius error ||M_hat - M||_F / ||M||_F over held-out q in the eval box."""
    system = DoublePendulum()
    dt = 0.01
    g = torch.Generator().manual_seed(seed)
    data = make_transitions(system, 4096, dt, q_range=train_range, qd_range=qd_range, u_std=u_std, substeps=4,
                            dtype=torch.float32, generator=g)
    q_test = (torch.rand(2048, 2, generator=g) * 2 - 1) * eval_range
    # torques fix the scale of M; F_theta(q, qd, u) could absorb a rescaling of B u, so it is off
    cfg = LNNConfig(n_q=2, n_u=2, hidden=hidden, dt=dt, use_force=False)
    torch.manual_seed(seed)
    model = make_model("lnn_fd", cfg)
    model.set_normalization(compute_stats(data))
    with _threads(1):
        _train(model, data, steps=steps, lr=lr, batch=batch, seed=seed)
    with torch.no_grad():
        M_hat, M = model.mass_matrix(q_test), system.mass_matrix(q_test)
    return float((M_hat - M).norm() / M.norm())


def test_lnn_fd_recovers_double_pendulum_mass_matrix_fast():
    err = _mass_matrix_recovery(steps=500, train_range=2.0, eval_range=1.5, lr=2e-2)
    assert err < 0.05, err


@pytest.mark.slow
def test_lnn_fd_recovers_double_pendulum_mass_matrix_full_circle():
    err = _mass_matrix_recovery(steps=2500, train_range=math.pi, eval_range=0.85 * math.pi, lr=2e-2)
    assert err < 0.03, err


# ----------------------------------------------------------------------------- (c) energy drift
def _energy_drift(system, steps: int, n_rollout: int = 1000, seed: int = 0) -> dict[str, float]:
    """Train lnn_fd and bnn on the same unactuated, undamped transitions; roll each out for
    ``n_rollout`` steps and measure the drift of the *true* energy (|mean of the last 100 steps
    minus mean of the first 100|, averaged over initial states)."""
    dt = 0.02
    g = torch.Generator().manual_seed(seed)
    data = make_transitions(system, 4096, dt, q_range=1.5, qd_range=4.0, u_std=0.0, substeps=10,
                            dtype=torch.float32, generator=g)
    stats = compute_stats(data)
    if system.n_q == 1:
        q0 = torch.tensor([[1.0], [0.5], [-0.8], [0.2]])
        qd0 = torch.tensor([[0.0], [1.5], [0.5], [-2.0]])
    else:
        q0 = torch.tensor([[0.4, -0.3], [0.2, 0.4], [-0.3, 0.0]])
        qd0 = torch.zeros(3, 2)
    drift = {}
    for variant, lr in (("lnn_fd", 1e-2), ("bnn", 3e-3)):
        # F_theta is for contact/external forces; a conservative system is modelled without it
        cfg = LNNConfig(n_q=system.n_q, n_u=0, hidden=(64, 64), dt=dt, use_force=False)
        torch.manual_seed(seed)
        model = make_model(variant, cfg)
        model.set_normalization(stats)
        with _threads(1):
            _train(model, data, steps=steps, lr=lr, batch=512, seed=seed)
            with torch.no_grad():
                qs, qds = model.rollout(q0, qd0, torch.zeros(q0.shape[0], n_rollout, 0))
        E = system.energy(qs.reshape(-1, system.n_q), qds.reshape(-1, system.n_q)).reshape(q0.shape[0], -1)
        assert bool(torch.isfinite(E).all()), variant
        drift[variant] = float((E[:, -100:].mean(1) - E[:, :100].mean(1)).abs().mean())
    # sanity: the accurate integrator conserves the true energy
    qs, qds = simulate(system, q0.double(), qd0.double(), torch.zeros(q0.shape[0], 50, 0, dtype=torch.float64), dt)
    E_true = system.energy(qs[:, -1], qds[:, -1])
    assert float((E_true - system.energy(q0.double(), qd0.double())).abs().max()) < 1e-6
    return drift


def test_lnn_energy_drift_10x_smaller_than_bnn_pendulum():
    drift = _energy_drift(Pendulum(), steps=300)
    assert drift["lnn_fd"] * 10 <= drift["bnn"], drift


@pytest.mark.slow
def test_lnn_energy_drift_10x_smaller_than_bnn_double_pendulum():
    drift = _energy_drift(DoublePendulum(), steps=1500)
    assert drift["lnn_fd"] * 10 <= drift["bnn"], drift


# ----------------------------------------------------------------------------- lnn_id
def test_lnn_id_trains_to_forward_consistent_model():
    """Inverse-dynamics training (finite-difference qdd) gives usable forward predictions."""
    system = DoublePendulum()
    dt = 0.01
    g = torch.Generator().manual_seed(1)
    data = make_transitions(system, 2048, dt, q_range=1.5, qd_range=2.0, u_std=10.0, substeps=4,
                            dtype=torch.float32, generator=g)
    data = DynamicsBatch(data.q, data.qd, data.u, data.q_next, data.qd_next)  # no measured qdd
    cfg = LNNConfig(n_q=2, n_u=2, hidden=(32, 32), dt=dt, use_force=False)
    model = make_model("lnn_id", cfg)
    stats = compute_stats(data, dt)
    stats["tau_std"] = data.u.std(0)
    model.set_normalization(stats)
    with torch.no_grad():
        before = float(((model.forward_dynamics(data.q, data.qd, data.u) - stats["qdd_mean"]) / stats["qdd_std"])
                       .square().mean())
    with _threads(1):
        _train(model, data, steps=200, lr=1e-2, batch=512, seed=1)
    with torch.no_grad():
        qdd_fd = (data.qd_next - data.qd) / dt
        err = float(((model.forward_dynamics(data.q, data.qd, data.u) - qdd_fd) / stats["qdd_std"]).square().mean())
    assert err < 0.05 and err < 0.1 * before, (before, err)


# ----------------------------------------------------------------------------- bench
def test_bench_smoke():
    cfg = LNNConfig(n_q=4, n_u=2, hidden=(16,), force_hidden=(8,))
    rows = bench_dynamics(batches=(1, 8), cfg=cfg, rounds=1, round_time=0.0, warmup=1)
    summary = rows[-1]
    assert "ratio_lnn_fd_to_bnn" in summary and summary["ratio_lnn_fd_to_bnn"] > 0
    per = rows[:-1]
    assert {r["variant"] for r in per} == set(VARIANTS) - set(GO1_ONLY)
    assert all(r["samples_per_s"] > 0 and r["latency_ms"] > 0 for r in per)
