"""The paper's reward, vectorised over envs, with every term returned separately.

Terms: velocity tracking (linear xy, yaw rate), base height, orientation, a barrier-function term
(relaxed log barriers on joint limits and on the action rate, keeping motion smooth and inside
limits), torque and energy penalties, vertical and roll/pitch velocity penalties, feet air time
and a termination penalty. Each term is ``scale * value * ctrl_dt`` (legged_gym's convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import RewardScales

TERM_NAMES: tuple[str, ...] = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "lin_vel_z",
    "ang_vel_xy",
    "orientation",
    "base_height",
    "torques",
    "energy",
    "action_rate",
    "barrier",
    "feet_air_time",
    "termination",
)


@dataclass(frozen=True)
class RewardInputs:
    """Per-env quantities the reward needs; ``N`` envs.

    Attributes:
        lin_vel_body: Shape (N, 3), base linear velocity in the body frame (m/s).
        ang_vel_body: Shape (N, 3), base angular velocity in the body frame (rad/s).
        command: Shape (N, 3), commanded (vx, vy, wz).
        projected_gravity: Shape (N, 3), gravity direction in the body frame (unit vector).
        height: Shape (N,), trunk height (m).
        joint_pos: Shape (N, 12), joint angles (rad).
        joint_vel: Shape (N, 12), joint velocities (rad/s).
        torque: Shape (N, 12), actuator torques (N·m).
        action: Shape (N, 12), this step's action.
        prev_action: Shape (N, 12), the previous step's action.
        air_time_reward: Shape (N,), sum over feet of (air time - 0.5 s) at touchdown.
        terminated: Shape (N,), fell this step.
    """

    lin_vel_body: np.ndarray
    ang_vel_body: np.ndarray
    command: np.ndarray
    projected_gravity: np.ndarray
    height: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    torque: np.ndarray
    action: np.ndarray
    prev_action: np.ndarray
    air_time_reward: np.ndarray
    terminated: np.ndarray


def relaxed_log_barrier(z: np.ndarray, delta: float) -> np.ndarray:
    """Relaxed log barrier: ``-ln z`` for ``z >= delta``, a quadratic extension below.

    It is C¹ at ``z = delta`` and finite for ``z <= 0``, so violations are penalised smoothly
    instead of producing infinities. Shape preserved.
    """
    z = np.asarray(z, dtype=np.float64)
    inside = -np.log(np.maximum(z, delta))
    outside = 0.5 * (((z - 2.0 * delta) / delta) ** 2 - 1.0) - np.log(delta)
    return np.where(z >= delta, inside, outside)


def joint_limit_margin(joint_pos: np.ndarray) -> np.ndarray:
    """Distance to the nearer joint limit over half the range: 1 at mid-range, 0 at a limit. (N, 12)."""
    half = 0.5 * (go1.JOINT_UPPER - go1.JOINT_LOWER)
    return np.minimum(joint_pos - go1.JOINT_LOWER, go1.JOINT_UPPER - joint_pos) / half


def compute_reward(
    x: RewardInputs, scales: RewardScales, ctrl_dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Total reward (N,) and the terms (N, len(TERM_NAMES)), already scaled and times ``ctrl_dt``."""
    sigma = scales.tracking_sigma
    lin_err = np.sum((x.command[:, :2] - x.lin_vel_body[:, :2]) ** 2, axis=1)
    ang_err = (x.command[:, 2] - x.ang_vel_body[:, 2]) ** 2
    rate = x.action - x.prev_action
    rate_margin = 1.0 - (rate / scales.max_action_rate) ** 2
    barrier = relaxed_log_barrier(joint_limit_margin(x.joint_pos), scales.barrier_delta).sum(axis=1)
    barrier += relaxed_log_barrier(rate_margin, scales.barrier_delta).sum(axis=1)
    moving = np.linalg.norm(x.command[:, :2], axis=1) > 0.1
    raw = {
        "tracking_lin_vel": np.exp(-lin_err / sigma),
        "tracking_ang_vel": np.exp(-ang_err / sigma),
        "lin_vel_z": x.lin_vel_body[:, 2] ** 2,
        "ang_vel_xy": np.sum(x.ang_vel_body[:, :2] ** 2, axis=1),
        "orientation": np.sum(x.projected_gravity[:, :2] ** 2, axis=1),
        "base_height": (x.height - scales.base_height_target) ** 2,
        "torques": np.sum(x.torque**2, axis=1),
        "energy": np.sum(np.abs(x.torque * x.joint_vel), axis=1),
        "action_rate": np.sum(rate**2, axis=1),
        "barrier": barrier,
        "feet_air_time": x.air_time_reward * moving,
        "termination": x.terminated.astype(np.float64),
    }
    terms = np.stack([raw[name] * getattr(scales, name) * ctrl_dt for name in TERM_NAMES], axis=1)
    return terms.sum(axis=1), terms
