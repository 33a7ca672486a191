"""Physically scaled LNN (issue 17): MuJoCo mass prior, F_theta units, foot kinematics, lnn_contact."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from learners.models import GO1_Q_FEATURE_INDEX, LNNConfig, make_model
from learners.models.bnn import BNN, BNNConfig
from learners.models.go1_physics import _model as go1_model
from learners.models.go1_physics import mass_matrix_at, nominal_mass_matrix, nominal_q, total_mass
from learners.models.kinematics import FootKinematics
from learners.models.lagrangian import INFERENCE_PATH_MIN_BATCH, LEGACY_LNN
from pipeline.sim.state import q_to_qpos, velocity_map

F64 = torch.float64
#: M(q) = M0 holds to float32 rounding (the model is built in float32, then cast)
TOL = {"rtol": 1e-5, "atol": 1e-6}


def _go1_states(batch: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random Go1 states around the nominal pose (heading frame), float64."""
    g = torch.Generator().manual_seed(seed)
    q = torch.as_tensor(nominal_q()).repeat(batch, 1)
    q = q + 0.2 * torch.randn(batch, 18, generator=g, dtype=F64)
    q[:, [0, 1, 5]] = 0.0
    qd = torch.randn(batch, 18, generator=g, dtype=F64)
    u = 3.0 * torch.randn(batch, 12, generator=g, dtype=F64)
    return q, qd, u


def _stats(seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "q_mean": torch.as_tensor(nominal_q()), "q_std": torch.rand(18, generator=g, dtype=F64) * 0.2 + 0.05,
        "qd_mean": torch.zeros(18, dtype=F64), "qd_std": torch.rand(18, generator=g, dtype=F64) + 0.5,
        "u_mean": torch.zeros(12, dtype=F64), "u_std": torch.rand(12, generator=g, dtype=F64) * 3 + 1,
        "dq_mean": torch.zeros(18, dtype=F64), "dq_std": torch.rand(18, generator=g, dtype=F64) * 0.02 + 0.005,
        "dqd_mean": torch.randn(18, generator=g, dtype=F64) * 0.01,
        "dqd_std": torch.rand(18, generator=g, dtype=F64) * 0.5 + 0.1,
    }


def _scaled_model(variant: str = "lnn_fd", randomise: float = 0.0, seed: int = 0):
    torch.manual_seed(seed)
    model = make_model(variant, LNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX, hidden=(32, 32),
                                          force_hidden=(32, 32))).to(F64)
    model.set_normalization(_stats())
    if randomise:
        with torch.no_grad():
            model.head.weight.normal_(0.0, randomise)
    return model


def test_physically_initialised_mass_matrix_equals_mujoco_nominal():
    """At init the learned M(q) is MuJoCo's nominal-pose M_q (our coordinates) at every q."""
    M0 = torch.as_tensor(nominal_mass_matrix())
    assert M0[2, 2] == pytest.approx(total_mass(), rel=1e-9)  # base z block is the robot's mass
    for variant in ("lnn_fd", "lnn_diag", "lnn_id", "lnn_contact"):
        model = _scaled_model(variant)
        q, _, _ = _go1_states(8)
        M = model.mass_matrix(q)
        # the prior is stored in float32 buffers (the model is built in float32, then cast)
        assert float((M.detach() - M0).abs().max() / M0.abs().max()) < 1e-6, variant
    # and MuJoCo's own M at the nominal pose is what the prior holds (computed independently here)
    data = mujoco.MjData(go1_model())
    data.qpos[:] = q_to_qpos(nominal_q())
    mujoco.mj_forward(go1_model(), data)
    full = np.zeros((18, 18))
    mujoco.mj_fullM(go1_model(), data, full)
    T = velocity_map(nominal_q())
    np.testing.assert_allclose(T.T @ full @ T, M0.numpy(), rtol=0, atol=1e-12)


def test_com_model_prior_is_the_base_block():
    model = make_model("lnn_com").to(F64)
    M = model.mass_matrix(torch.zeros(3, 6, dtype=F64))
    np.testing.assert_allclose(M[0].detach().numpy(), nominal_mass_matrix()[:6, :6], rtol=1e-6, atol=1e-7)


def test_legacy_config_restores_the_unscaled_model():
    model = make_model("lnn_fd", LNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX, **LEGACY_LNN))
    assert not model._scaled and not model._force_mapped and not model._grav
    assert torch.equal(model.l_scale, torch.ones(18)) and torch.equal(model.eps_diag, torch.full((18,), 1e-3))
    assert model.force.layers[0].out_features == 128


def test_zero_force_output_in_normalised_units_matches_the_bnn():
    """F_theta's output unit: at init (M = M0), setting F_theta's normalised output to z moves the
    predicted next velocity by exactly ``std(dqd) * z`` and the next position by ``dt * std(dqd) * z``:
    the same change a BNN's normalised output z on its velocity delta makes (the BNN's q delta is
    its own output, so only the velocity part is compared). With z = 0 (the zero-initialised output
    layer) F_theta contributes nothing."""
    model = _scaled_model()
    q, qd, u = _go1_states(5)
    z = torch.randn(5, 18, dtype=F64)
    last = model.force.layers[-1]
    with torch.no_grad():
        assert torch.equal(last.weight, torch.zeros_like(last.weight))
        assert torch.count_nonzero(model.external_force(q, qd, u)) == 0
        q0, qd0 = model.step(q, qd, u)
        # make F_theta's normalised output the constant z (per row: bias only, one row at a time)
        for i in range(5):
            last.bias.copy_(z[i])
            qi, qdi = model.step(q[i : i + 1], qd[i : i + 1], u[i : i + 1])
            dqd_std = model.force_map.diagonal() / model.mass_prior.diagonal() * model.dt
            torch.testing.assert_close(qdi - qd0[i : i + 1], (dqd_std * z[i]).unsqueeze(0), **TOL)
            torch.testing.assert_close(qi - q0[i : i + 1], (model.dt * dqd_std * z[i]).unsqueeze(0),
                                       rtol=1e-5, atol=1e-6)  # M = M0 to float32 rounding
        torch.testing.assert_close(dqd_std, _stats()["dqd_std"], rtol=1e-12, atol=0)
        bnn = BNN(BNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX, hidden=(32, 32))).to(F64)
        bnn.set_normalization(_stats())
        bl = bnn.net.layers[-1]
        bl.weight.zero_()
        bl.bias.zero_()
        _, b0 = bnn.step(q, qd, u)
        bl.bias[18:] = z[0]
        _, b1 = bnn.step(q[:1], qd[:1], u[:1])
        torch.testing.assert_close(b1 - b0[:1], (dqd_std * z[0]).unsqueeze(0), **TOL)


@pytest.mark.parametrize("variant", ["lnn_fd", "lnn_contact"])
def test_scaled_model_passes_match_autograd_and_inference_path(variant):
    """With a prior and random head weights: hand-written c + g equals autograd's Euler-Lagrange terms,
    and the no-grad inference path equals the differentiable path."""
    model = _scaled_model(variant, randomise=0.05)
    with torch.no_grad():
        for p in model.force.layers[-1].parameters():
            p.normal_(0.0, 0.3)
    q, qd, u = _go1_states(300)
    mdot = torch.autograd.functional.jvp(model.mass_matrix, q[:6], qd[:6])[1]
    qq = q[:6].clone().requires_grad_()
    (dT,) = torch.autograd.grad(0.5 * torch.einsum("bi,bij,bj->b", qd[:6], model.mass_matrix(qq), qd[:6]).sum(), qq)
    (g_ref,) = torch.autograd.grad(model.potential(qq).sum(), qq)
    c_ref = torch.einsum("bij,bj->bi", mdot, qd[:6]) - dT
    with torch.no_grad():
        torch.testing.assert_close(model.bias_force(q[:6], qd[:6]), c_ref + g_ref, rtol=1e-10, atol=1e-10)
        assert float(g_ref[:, 2].mean()) == pytest.approx(total_mass() * 9.81, rel=0.2)
    ref = model.forward_dynamics(q, qd, u)
    with torch.no_grad():
        out = model.forward_dynamics(q, qd, u)
    torch.testing.assert_close(out, ref.detach(), rtol=1e-9, atol=1e-9)


def test_foot_jacobian_matches_mujoco_at_random_states():
    """J_foot (our coordinates) against MuJoCo's mj_jacGeom (qvel coordinates) times T(q)."""
    m = go1_model()
    data = mujoco.MjData(m)
    fk = FootKinematics().to(F64)
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = np.r_[rng.normal(0, 0.5, 3), rng.uniform(-0.8, 0.8, 3), nominal_q()[6:] + rng.normal(0, 0.5, 12)]
        data.qpos[:] = q_to_qpos(q)
        mujoco.mj_forward(m, data)
        qt = torch.as_tensor(q)[None]
        J = fk.jacobian(qt)[0].numpy()
        p = fk.positions(qt)[0].numpy()
        T = velocity_map(q)
        for f, leg in enumerate(("FL", "FR", "RL", "RR")):
            gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, leg)
            jac = np.zeros((3, 18))
            mujoco.mj_jacGeom(m, data, jac, None, gid)
            np.testing.assert_allclose(p[f], data.geom_xpos[gid], atol=1e-7)  # float32 constants
            np.testing.assert_allclose(J[f], jac @ T, atol=1e-7)
        # J^T lambda and J qd agree with the dense Jacobian
        lam = torch.randn(1, 4, 3, dtype=F64)
        qd = torch.randn(1, 18, dtype=F64)
        terms = fk.terms(qt)
        Jd = fk.jacobian(qt)
        torch.testing.assert_close(fk.transpose_apply(terms, lam), torch.einsum("bfiq,bfi->bq", Jd, lam))
        torch.testing.assert_close(fk.velocities(terms, qd), torch.einsum("bfiq,bq->bfi", Jd, qd))


def test_mass_prior_is_pose_dependent_truth_at_nominal_only():
    """The prior is exact at the nominal pose and not elsewhere (it is a prior, not the answer)."""
    q = nominal_q().copy()
    q[6:9] += 0.5
    assert np.abs(mass_matrix_at(q) - nominal_mass_matrix()).max() > 1e-3


def test_lnn_id_loss_is_invariant_to_base_row_units():
    """The physical ID loss: rescaling a coordinate's unit (m -> cm on base position, rad -> degrees on
    rpy) scales its generalized force by 1/k, its inertia by 1/k^2 and its acceleration by k, and the
    loss does not change; the legacy ``tau_std`` normalisation (one fixed N m unit on every base row)
    does."""
    from learners.models.lagrangian import id_residual_loss

    g = torch.Generator().manual_seed(0)
    resid = torch.randn(64, 18, generator=g, dtype=F64) * 10
    m_diag = torch.as_tensor(nominal_mass_matrix()).diagonal()
    acc_std = torch.rand(18, generator=g, dtype=F64) * 5 + 0.5
    k = torch.ones(18, dtype=F64)
    k[0:3], k[3:6] = 100.0, 180.0 / np.pi
    ref = id_residual_loss(resid, m_diag, acc_std)
    torch.testing.assert_close(id_residual_loss(resid / k, m_diag / k**2, acc_std * k), ref, rtol=1e-12, atol=0)
    tau_std = torch.full((18,), 4.0, dtype=F64)
    legacy = ((resid / tau_std).square().mean(), ((resid / k) / tau_std).square().mean())
    assert abs(float(legacy[1] / legacy[0]) - 1) > 0.2  # the base rows (1/3 of the terms) all but vanish


def test_lnn_id_joint_loss_mass_pin_and_gradients():
    """lnn_id (joint mode): the total-mass pin is zero at init (M0's base block is m I) and positive
    once M moves; the loss back-propagates into the M/V head and F_theta."""
    model = _scaled_model("lnn_id")
    q, qd, u = _go1_states(32)
    assert float(model.mass_pin_loss(q).detach()) < 1e-12
    from learners.models.base import DynamicsBatch

    batch = DynamicsBatch(q, qd, u, q + 0.02 * qd, qd + 0.01 * torch.randn_like(qd))
    loss = model.loss(batch)
    loss.backward()
    assert torch.isfinite(loss) and float(model.head.bias.grad.abs().sum()) > 0
    assert float(model.force.layers[-1].weight.grad.abs().sum()) > 0
    with torch.no_grad():
        model.head.bias[:3] += 0.5
    assert float(model.mass_pin_loss(q)) > 1e-3


@pytest.mark.parametrize("prior_weight", [0.0, 1.0])
def test_lnn_id_shared_terms_loss_equals_the_composed_loss(prior_weight):
    """lnn_id's joint loss shares one network pass between its terms; its value and gradients equal
    ``fd_loss + id_weight * physical_id_loss + mass_pin_loss(q[:PIN_ROWS])`` (+ prior pin), each of
    which runs the network itself, on a perturbed (non-initial) model and a batch larger than PIN_ROWS."""
    import dataclasses

    from learners.models.base import DynamicsBatch
    from learners.models.lnn import PIN_ROWS

    model = _scaled_model("lnn_id", randomise=0.05)
    model.cfg = dataclasses.replace(model.cfg, mass_prior_weight=prior_weight)
    with torch.no_grad():
        model.force.layers[-1].weight.normal_(0.0, 0.1)
    q, qd, u = _go1_states(3 * PIN_ROWS, seed=3)
    batch = DynamicsBatch(q, qd, u, q + 0.02 * qd, qd + 0.05 * torch.randn_like(qd))
    shared = model.loss(batch)
    g_shared = torch.autograd.grad(shared, list(model.parameters()), allow_unused=True)
    composed = (model.fd_loss(batch) + model.cfg.id_weight * model.physical_id_loss(batch)
                + model.mass_pin_loss(q[:PIN_ROWS]))
    if prior_weight:
        composed = composed + prior_weight * model.prior_pin_loss(q[:PIN_ROWS])
    g_comp = torch.autograd.grad(composed, list(model.parameters()), allow_unused=True)
    assert float(model.mass_pin_loss(q[:PIN_ROWS])) > 1e-6  # every term is live
    torch.testing.assert_close(shared, composed, rtol=1e-10, atol=0)
    for a, b in zip(g_shared, g_comp):
        if a is None or b is None:
            assert a is None and b is None
            continue
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-12)


def test_bnn_si_zero_output_matches_bnn_and_uses_semi_implicit_euler():
    from learners.models.bnn import BNNSI

    torch.manual_seed(0)
    si = BNNSI(BNNConfig(q_feature_index=GO1_Q_FEATURE_INDEX, hidden=(16, 16))).to(F64)
    si.set_normalization(_stats())
    q, qd, u = _go1_states(4)
    with torch.no_grad():
        for p in si.net.layers[-1].parameters():
            p.zero_()
        qn, qdn = si.step(q, qd, u)
    st = _stats()
    torch.testing.assert_close(qdn, qd + st["dqd_mean"])  # = a zero-output BNN's velocity
    torch.testing.assert_close(qn, q + qdn * si.dt)


def test_lnn_contact_init_carries_the_weight():
    """At init every foot carries m g / 4 upward: the base z generalized force is m g (cancelling the
    m g z prior), the joints get J^T lambda (the stance torques), and the mass matrix is M0."""
    model = _scaled_model("lnn_contact")
    q, qd, u = _go1_states(6)
    with torch.no_grad():
        F = model.external_force(q, qd, u)
        lam, resid, _terms = model.contact_forces(q, qd, u)
    torch.testing.assert_close(F[:, 2], torch.full((6,), total_mass() * 9.81, dtype=F64), rtol=1e-6, atol=1e-6)
    assert float(resid.abs().max()) == 0.0
    J = model.feet.jacobian(q)
    torch.testing.assert_close(F, torch.einsum("bfiq,bfi->bq", J, lam))


def test_ood_mass_check_reports_the_prior_at_init():
    """At init the learned M is the prior, so the OOD check's model and prior errors coincide, and
    the prior is wrong away from the nominal pose (the check can fail)."""
    from learners.eval_dynamics import ood_mass_checks

    out = ood_mass_checks(_scaled_model(), n_per_pose=3)
    for pose in ("crouched", "leg_lifted", "large_roll"):
        assert out[f"ood_{pose}_mass_rel_frob"] == pytest.approx(out[f"ood_{pose}_prior_rel_frob"], abs=1e-5)
    assert out["ood_crouched_prior_rel_frob_joints"] > 0.05


def test_prior_pin_loss_zero_at_init_and_in_the_fd_loss():
    model = _scaled_model()
    q, qd, u = _go1_states(8)
    assert float(model.prior_pin_loss(q).detach()) < 1e-10
    with torch.no_grad():
        model.head.weight.normal_(0.0, 0.1)
    pin = float(model.prior_pin_loss(q).detach())
    assert pin > 1e-4
    from dataclasses import replace

    from learners.models.base import DynamicsBatch

    batch = DynamicsBatch(q, qd, u, q + 0.02 * qd, qd)
    pinned = type(model)(replace(model.cfg, mass_prior_weight=2.0)).to(F64)
    pinned.load_state_dict(model.state_dict())
    torch.testing.assert_close(pinned.loss(batch) - model.loss(batch),
                               2.0 * model.prior_pin_loss(q[:32]), rtol=1e-9, atol=1e-12)


def test_lnn_diag_trains_like_lnn_fd():
    """lnn_diag differs from lnn_fd only in how M is inverted (eigendecomposition vs Cholesky): same loss,
    same gradients in exact arithmetic. From the same seed on the same batches the validation error of
    the two stays equal to float rounding (1e-3 relative) over 60 Adam steps (why the study does not repeat lnn_fd's
    sample-efficiency grid for lnn_diag)."""
    from learners.dataset import OfflineDataset
    from learners.train import TrainConfig, Trainer, make_task
    from tests.go1_data import columns_from_env

    ds = OfflineDataset.from_columns(columns_from_env(num_envs=4, steps=60, episode_s=0.6, seed=3))
    curves = {}
    for v in ("lnn_fd", "lnn_diag"):
        torch.manual_seed(0)
        task = make_task(v, ds, hidden=32)
        torch.manual_seed(0)
        tr = Trainer(task, ds, TrainConfig(steps=60, batch_size=64, eval_every=30, seed=0))
        tr.run(60, progress=False)
        curves[v] = torch.tensor([r["val_state_err"] for r in tr.history], dtype=F64)
    assert curves["lnn_fd"][-1] < 0.5 * curves["lnn_fd"][0]  # it trained
    torch.testing.assert_close(curves["lnn_diag"], curves["lnn_fd"], rtol=1e-3, atol=0)


@pytest.mark.parametrize("variant", ["lnn_fd", "lnn_contact"])
def test_substeps_compose_the_step_and_converge(variant):
    """``substeps=n`` is n semi-implicit Euler steps of dt/n with u held (composed by hand from the
    one-step model with dt/n, grad and no-grad paths alike); the 20 ms step error against a fine
    reference shrinks as n grows; lnn_id's shared-pass loss refuses sub-steps."""
    import dataclasses

    base = _scaled_model(variant, randomise=0.05)
    with torch.no_grad():
        for p in base.force.layers[-1].parameters():
            p.normal_(0.0, 0.3)
    q, qd, u = _go1_states(INFERENCE_PATH_MIN_BATCH, seed=3)  # no_grad below takes the inference path
    qd = 0.3 * qd

    def with_cfg(**kw):
        m = make_model(variant, dataclasses.replace(base.cfg, **kw)).to(F64)
        m.load_state_dict(base.state_dict())
        return m

    m4, fine = with_cfg(substeps=4), with_cfg(substeps=64)
    quarter = with_cfg(dt=base.cfg.dt / 4)
    qq, vv = q, qd
    for _ in range(4):
        qq, vv = quarter.step(qq, vv, u)
    q4, v4 = m4.step(q, qd, u)
    torch.testing.assert_close(q4, qq, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(v4, vv, rtol=1e-10, atol=1e-12)
    with torch.no_grad():  # the inference path composes the same way
        assert m4._inference_path(q)
        q4n, v4n = m4.step(q, qd, u)
    torch.testing.assert_close(q4n, q4.detach(), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(v4n, v4.detach(), rtol=1e-9, atol=1e-9)
    with torch.no_grad():
        _, vf = fine.step(q, qd, u)
        err = [float((base.step(q, qd, u)[1] - vf).norm()), float((v4n - vf).norm())]
    assert err[1] < 0.5 * err[0]
    with pytest.raises(ValueError, match="substeps"):
        make_model("lnn_id", dataclasses.replace(base.cfg, substeps=2))
    with pytest.raises(ValueError, match="substeps"):
        LNNConfig(substeps=0)
