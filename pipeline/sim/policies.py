"""Policies that need no training: a scripted trot gait and a smoothed random policy.

Both map observations (N, obs_dim) to actions (N, 12) in the environment's action space
(``q_cmd = nominal + ACTION_SCALE * action``) and read the velocity command from the observation,
so they plug into collectors exactly like a learned policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import COMMAND_SLICE


@dataclass(frozen=True)
class TrotConfig:
    """Trajectory generator of the scripted trot."""

    period_s: float = 0.5
    """Gait period (s); diagonal leg pairs alternate, duty factor 0.5."""
    swing_height: float = 0.1
    """Foot lift at mid-swing (m)."""
    stance_depth: float = 0.26
    """Foot depth below the hip in stance (m)."""
    max_stride: float = 0.3
    """Stride length limit (m)."""
    stride_gain: float = 1.6
    """Stride per unit commanded speed, relative to the no-slip stride ``v * stance_time``."""
    x_offset: float = -0.08
    """Forward offset of every foot from below its hip (m)."""
    lateral_gain: float = 1.0
    """Lateral stride per unit lateral speed, as a fraction of the forward gain."""


def leg_ik(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Joint angles (..., 3) putting the foot at (x, y, z) relative to its nominal hip frame.

    ``x`` forward, ``y`` lateral displacement from the nominal foot, ``z`` < 0 down. The sagittal
    2-link solution gives thigh and knee; abduction tilts the leg plane by ``asin(y / depth)``.
    """
    l1, l2 = go1.THIGH_LENGTH, go1.CALF_LENGTH
    depth = np.sqrt(y**2 + z**2)
    abduction = np.arcsin(np.clip(y / np.maximum(depth, 1e-6), -1, 1))
    dist = np.clip(np.sqrt(x**2 + depth**2), 0.05, l1 + l2 - 1e-3)
    cos_knee = (l1**2 + l2**2 - dist**2) / (2 * l1 * l2)
    knee = -(np.pi - np.arccos(np.clip(cos_knee, -1, 1)))
    alpha = np.arctan2(-x, depth)
    cos_inner = (l1**2 + dist**2 - l2**2) / (2 * l1 * dist)
    thigh = alpha + np.arccos(np.clip(cos_inner, -1, 1))
    return np.stack([abduction, thigh, knee], axis=-1)


def trot_targets(command: np.ndarray, phase: np.ndarray, cfg: TrotConfig = TrotConfig()) -> np.ndarray:
    """Joint targets (N, 12) of the trot for commands (N, 3) at gait phases (N,) in [0, 1).

    A pure function of its inputs: residual policies call it with the phase read from the
    observation's ``gait_phase`` extra.
    """
    c = cfg
    stance_time = 0.5 * c.period_s
    hips = go1.HIP_OFFSETS  # (4, 2)
    v_leg_x = command[:, :1] - command[:, 2:3] * hips[None, :, 1]
    v_leg_y = (command[:, 1:2] + command[:, 2:3] * hips[None, :, 0]) * c.lateral_gain
    stride_x = np.clip(v_leg_x * stance_time * c.stride_gain, -c.max_stride, c.max_stride)
    stride_y = np.clip(v_leg_y * stance_time * c.stride_gain, -c.max_stride / 2, c.max_stride / 2)
    p = (phase[:, None] + ScriptedTrot.phase_offsets[None, :]) % 1.0  # (N, 4)
    stance = p < 0.5
    s = np.where(stance, p / 0.5, (p - 0.5) / 0.5)
    # stance: foot slides from +stride/2 to -stride/2; swing: returns along a smooth curve
    progress = np.where(stance, 0.5 - s, -0.5 + (s - np.sin(2 * np.pi * s) / (2 * np.pi)))
    lift = np.where(stance, 0.0, c.swing_height * np.sin(np.pi * s))
    x = stride_x * progress + c.x_offset
    y = stride_y * progress
    z = -c.stance_depth + lift
    return leg_ik(x, y, z).reshape(len(command), 12)


class ScriptedTrot:
    """An open-loop trot that follows (vx, vy, wz) commands read from the observation.

    Args:
        num_envs: N.
        ctrl_dt: control period (s).
        cfg: gait parameters.
    """

    phase_offsets = np.array([0.0, 0.5, 0.5, 0.0])  # FL, FR, RL, RR: diagonal pairs together

    def __init__(self, num_envs: int, ctrl_dt: float, cfg: TrotConfig = TrotConfig()) -> None:
        self.cfg = cfg
        self.ctrl_dt = ctrl_dt
        self.phase = np.zeros(num_envs)

    def reset(self, ids: np.ndarray | None = None) -> None:
        """Restart the gait clock of some (or all) envs."""
        if ids is None:
            self.phase[:] = 0.0
        else:
            self.phase[ids] = 0.0

    def targets(self, command: np.ndarray) -> np.ndarray:
        """Joint targets (N, 12) for commands (N, 3) at the current phase; advances the clock."""
        joints = trot_targets(command, self.phase, self.cfg)
        self.phase = (self.phase + self.ctrl_dt / self.cfg.period_s) % 1.0
        return joints

    def __call__(self, obs: np.ndarray, command: np.ndarray | None = None) -> np.ndarray:
        """Actions (N, 12) for observations (N, obs_dim)."""
        cmd = obs[:, COMMAND_SLICE] if command is None else command
        return (self.targets(cmd) - go1.NOMINAL_JOINTS) / go1.ACTION_SCALE


class RandomPolicy:
    """Temporally smoothed Gaussian actions (an Ornstein-Uhlenbeck process) around the nominal pose.

    Args:
        num_envs: N.
        std: stationary standard deviation of each action.
        smoothing: AR(1) coefficient in [0, 1): higher means smoother.
        seed: seed of its own generator.
    """

    def __init__(self, num_envs: int, std: float = 0.5, smoothing: float = 0.8, seed: int = 0) -> None:
        self.std, self.smoothing = std, smoothing
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros((num_envs, go1.NUM_JOINTS))

    def reset(self, ids: np.ndarray | None = None) -> None:
        if ids is None:
            self.state[:] = 0.0
        else:
            self.state[ids] = 0.0

    def __call__(self, obs: np.ndarray, command: np.ndarray | None = None) -> np.ndarray:
        noise = self.rng.standard_normal(self.state.shape) * self.std * np.sqrt(1 - self.smoothing**2)
        self.state = self.smoothing * self.state + noise
        return self.state.copy()
