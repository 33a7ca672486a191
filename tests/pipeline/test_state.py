"""State conventions: round trips, velocity maps against finite differences, mass matrix energy."""

import mujoco
import numpy as np
import pytest

from pipeline.sim import state
from pipeline.sim.scene import build_model


def random_qpos(rng: np.random.Generator, n: int) -> np.ndarray:
    rpy = rng.uniform([-1.2, -1.2, -np.pi], [1.2, 1.2, np.pi], (n, 3))
    pos = rng.uniform(-1, 1, (n, 3))
    joints = rng.uniform(-1, 1, (n, 12))
    return np.concatenate([pos, state.rpy_to_quat(rpy), joints], axis=1)


def test_rpy_quat_round_trip_and_matrix_matches_mujoco() -> None:
    rng = np.random.default_rng(0)
    rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], (200, 3))
    assert np.allclose(state.quat_to_rpy(state.rpy_to_quat(rpy)), rpy, atol=1e-9)
    mat = np.zeros(9)
    for r in rpy[:20]:
        mujoco.mju_quat2Mat(mat, state.rpy_to_quat(r))
        assert np.allclose(mat.reshape(3, 3), state.rpy_to_matrix(r), atol=1e-12)


def test_generalized_round_trips() -> None:
    rng = np.random.default_rng(1)
    qpos = random_qpos(rng, 50)
    qvel = rng.normal(size=(50, 18))
    qacc = rng.normal(size=(50, 18))
    q, qd, qdd = state.mujoco_to_generalized(qpos, qvel, qacc)
    assert q.shape == qd.shape == qdd.shape == (50, 18)
    assert np.allclose(state.q_to_qpos(q), qpos, atol=1e-9)
    assert np.allclose(state.qd_to_qvel(q, qd), qvel, atol=1e-9)
    assert np.allclose(state.qdd_to_qacc(q, qd, qdd), qacc, atol=1e-9)


def test_rpy_rates_match_finite_differences_of_mujoco_integration() -> None:
    """Integrating qvel with MuJoCo for a tiny dt changes rpy by qd[3:6] * dt."""
    model = build_model()
    rng = np.random.default_rng(2)
    for qpos in random_qpos(rng, 10):
        qvel = rng.normal(size=18)
        _q, qd = state.mujoco_to_generalized(qpos, qvel)
        h = 1e-6
        plus, minus = qpos.copy(), qpos.copy()
        mujoco.mj_integratePos(model, plus, qvel, h)
        mujoco.mj_integratePos(model, minus, qvel, -h)
        fd = (state.qpos_to_q(plus) - state.qpos_to_q(minus)) / (2 * h)
        assert np.allclose(fd, qd, atol=1e-5), np.abs(fd - qd).max()


def test_qdd_matches_finite_differences_of_qd() -> None:
    """qd(t) along a constant-acceleration path: d/dt qd = qdd from qacc_to_qdd."""
    model = build_model()
    rng = np.random.default_rng(3)
    qpos, qvel, qacc = random_qpos(rng, 1)[0], rng.normal(size=18), rng.normal(size=18)
    h = 1e-5

    def qd_at(t: float) -> np.ndarray:
        p = qpos.copy()
        mujoco.mj_integratePos(model, p, qvel * t + 0.5 * qacc * t * t, 1.0)
        return state.mujoco_to_generalized(p, qvel + qacc * t)[1]

    _q, _qd, qdd = state.mujoco_to_generalized(qpos, qvel, qacc)
    fd = (qd_at(h) - qd_at(-h)) / (2 * h)
    assert np.allclose(fd, qdd, atol=1e-4), np.abs(fd - qdd).max()


def test_kinetic_energy_in_q_coordinates_equals_mujoco() -> None:
    model = build_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(4)
    for qpos in random_qpos(rng, 10):
        qvel = rng.normal(size=18)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mq = state.mass_matrix_q(model, data)
        full = np.zeros((18, 18))
        mujoco.mj_fullM(model, data, full)
        _, qd = state.mujoco_to_generalized(qpos, qvel)
        assert np.allclose(mq, mq.T)
        assert 0.5 * qd @ mq @ qd == pytest.approx(0.5 * qvel @ full @ qvel, rel=1e-9)
        assert np.all(np.linalg.eigvalsh(mq) > 0)


def test_com_state_round_trip_and_velocity_is_derivative() -> None:
    rng = np.random.default_rng(5)
    qpos = random_qpos(rng, 20)
    qvel = rng.normal(size=(20, 18))
    q, qd = state.mujoco_to_generalized(qpos, qvel)
    x = state.com_state(q, qd)
    base_q, base_qd = state.com_state_to_base(x)
    assert np.allclose(base_q, q[:, :6]) and np.allclose(base_qd, qd[:, :6])
    h = 1e-6
    xp = state.com_state(q + h * qd, qd)
    xm = state.com_state(q - h * qd, qd)
    assert np.allclose((xp[:, :6] - xm[:, :6]) / (2 * h), x[:, 6:], atol=1e-5)
