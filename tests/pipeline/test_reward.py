"""Reward terms against hand-computed values."""

import numpy as np
import pytest

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import RewardScales
from pipeline.sim.reward import TERM_NAMES, RewardInputs, compute_reward, relaxed_log_barrier


def inputs(**over: np.ndarray) -> RewardInputs:
    base = dict(
        lin_vel_body=np.array([[0.5, 0.1, 0.2]]),
        ang_vel_body=np.array([[0.1, -0.2, 0.3]]),
        command=np.array([[1.0, 0.0, 0.5]]),
        projected_gravity=np.array([[0.1, 0.0, -0.995]]),
        height=np.array([0.25]),
        joint_pos=go1.NOMINAL_JOINTS[None].copy(),
        joint_vel=np.full((1, 12), 0.5),
        torque=np.full((1, 12), 2.0),
        action=np.full((1, 12), 0.2),
        prev_action=np.zeros((1, 12)),
        air_time_reward=np.array([0.3]),
        terminated=np.array([False]),
    )
    base.update(over)
    return RewardInputs(**base)


def term(terms: np.ndarray, name: str) -> float:
    return float(terms[0, TERM_NAMES.index(name)])


def test_terms_match_hand_computed_values() -> None:
    s, dt = RewardScales(), 0.02
    total, terms = compute_reward(inputs(), s, dt)
    assert term(terms, "tracking_lin_vel") == pytest.approx(s.tracking_lin_vel * np.exp(-(0.25 + 0.01) / 0.25) * dt)
    assert term(terms, "tracking_ang_vel") == pytest.approx(s.tracking_ang_vel * np.exp(-0.04 / 0.25) * dt)
    assert term(terms, "lin_vel_z") == pytest.approx(s.lin_vel_z * 0.04 * dt)
    assert term(terms, "ang_vel_xy") == pytest.approx(s.ang_vel_xy * 0.05 * dt)
    assert term(terms, "orientation") == pytest.approx(s.orientation * 0.01 * dt)
    assert term(terms, "base_height") == pytest.approx(s.base_height * 0.02**2 * dt)
    assert term(terms, "torques") == pytest.approx(s.torques * 12 * 4.0 * dt)
    assert term(terms, "energy") == pytest.approx(s.energy * 12 * 1.0 * dt)
    assert term(terms, "action_rate") == pytest.approx(s.action_rate * 12 * 0.04 * dt)
    assert term(terms, "feet_air_time") == pytest.approx(s.feet_air_time * 0.3 * dt)
    assert term(terms, "termination") == 0.0
    assert total[0] == pytest.approx(terms.sum())


def test_barrier_term_matches_hand_computation() -> None:
    s, dt = RewardScales(), 0.02
    _, terms = compute_reward(inputs(), s, dt)
    half = 0.5 * (go1.JOINT_UPPER - go1.JOINT_LOWER)
    margin = np.minimum(go1.NOMINAL_JOINTS - go1.JOINT_LOWER, go1.JOINT_UPPER - go1.NOMINAL_JOINTS) / half
    expected = -np.log(margin).sum() + 12 * -np.log(1 - (0.2 / s.max_action_rate) ** 2)
    assert term(terms, "barrier") == pytest.approx(s.barrier * expected * dt)


def test_relaxed_log_barrier_is_continuous_and_finite_past_the_limit() -> None:
    d = 0.1
    assert relaxed_log_barrier(np.array(d), d) == pytest.approx(-np.log(d))
    left = relaxed_log_barrier(np.array(d - 1e-7), d)
    assert left == pytest.approx(-np.log(d), abs=1e-5)
    assert np.isfinite(relaxed_log_barrier(np.array([-1.0, 0.0]), d)).all()
    assert relaxed_log_barrier(np.array(-1.0), d) > relaxed_log_barrier(np.array(0.0), d)


def test_no_air_time_reward_when_standing_command_and_termination_penalty() -> None:
    s, dt = RewardScales(), 0.02
    _, terms = compute_reward(inputs(command=np.array([[0.0, 0.0, 0.5]]), terminated=np.array([True])), s, dt)
    assert term(terms, "feet_air_time") == 0.0
    assert term(terms, "termination") == pytest.approx(s.termination * dt)
