"""Frozen dataclass configs of the Go1 environment; ``default_config()`` gives the task defaults."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from pipeline.sim.scene import SceneConfig

# Observation layout: columns of the paper's 42-dim base observation (extras follow, see ObsConfig).
JOINT_POS_SLICE = slice(0, 12)
"""Joint angles minus nominal (12)."""
JOINT_VEL_SLICE = slice(12, 24)
"""Joint velocities (12)."""
GRAVITY_SLICE = slice(24, 27)
"""Projected gravity in the body frame (3)."""
PREV_ACTION_SLICE = slice(27, 39)
"""Previous action (12)."""
COMMAND_SLICE = slice(39, 42)
"""Columns of (vx, vy, wz) in the base 42-dim observation."""


def phase_from_obs(obs: np.ndarray) -> np.ndarray:
    """Gait phase (N,) in [0, 1) from the last two observation columns (sin, cos) of the clock
    (``ObsConfig.gait_phase`` puts the clock last)."""
    return (np.arctan2(obs[:, -2], obs[:, -1]) / (2 * np.pi)) % 1.0


@dataclass(frozen=True)
class ObsConfig:
    """Which optional extras follow the paper's 42-dim observation."""

    base_ang_vel: bool = False
    """Append the IMU's base angular velocity (body frame, 3)."""
    base_lin_vel: bool = False
    """Append the base linear velocity (body frame, 3): privileged, not measurable on hardware."""
    gait_phase: bool = False
    """Append (sin, cos) of a gait clock (2) that restarts with every episode; residual policies
    over the scripted trot read their phase from it."""
    gait_period_s: float = 0.5
    """Period of the gait clock (s); matches the scripted trot's default period."""

    def extras(self) -> tuple[str, ...]:
        """Names of the switched-on extras, in observation order."""
        names = ("base_ang_vel", "base_lin_vel", "gait_phase")
        return tuple(name for name in names if getattr(self, name))

    @property
    def dim(self) -> int:
        """Observation width: 12 + 12 + 3 + 12 + 3 = 42, plus 3 per velocity extra, 2 for the clock."""
        return 42 + sum(2 if name == "gait_phase" else 3 for name in self.extras())


@dataclass(frozen=True)
class CommandConfig:
    """Velocity commands sampled uniformly per env and resampled during episodes."""

    vx: tuple[float, float] = (-0.5, 1.0)
    """Forward velocity range (m/s)."""
    vy: tuple[float, float] = (-0.3, 0.3)
    """Lateral velocity range (m/s)."""
    wz: tuple[float, float] = (-1.0, 1.0)
    """Yaw-rate range (rad/s)."""
    resample_s: float = 5.0
    """Mean time between resamples (s); each env resamples with probability ctrl_dt/resample_s."""
    zero_prob: float = 0.05
    """Probability that a sampled command is zero (standing still)."""


@dataclass(frozen=True)
class RewardScales:
    """Scale of each reward term (multiplied by ctrl_dt inside the env, as in legged_gym)."""

    tracking_lin_vel: float = 1.5
    tracking_ang_vel: float = 0.75
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    orientation: float = -5.0
    base_height: float = -30.0
    torques: float = -2e-4
    energy: float = -1e-3
    action_rate: float = -0.01
    barrier: float = -0.2
    feet_air_time: float = 0.5
    termination: float = -10.0
    tracking_sigma: float = 0.25
    """Width of the exponential tracking kernels ((m/s)² and (rad/s)²)."""
    barrier_delta: float = 0.1
    """Relaxation point of the log barrier (fraction of the admissible margin)."""
    max_action_rate: float = 4.0
    """Action change per control step at which the action-rate barrier reaches zero margin."""
    base_height_target: float = 0.27


@dataclass(frozen=True)
class RandomizationConfig:
    """Optional domain randomisation; everything off by default."""

    friction: tuple[float, float] | None = None
    """Floor friction range, e.g. (0.4, 1.2)."""
    added_mass: tuple[float, float] | None = None
    """Mass added to the trunk (kg), e.g. (-0.5, 1.5)."""
    push_interval_s: float | None = None
    """Mean time between pushes (s); None disables pushes. Pushes start at random control steps,
    so at random gait phases."""
    push_kind: Literal["force", "kick"] = "force"
    """``force``: a horizontal force on the trunk held for ``push_duration_s`` (an impulse of up
    to ``push_force · push_duration_s``); ``kick``: an instantaneous change of the base's
    horizontal velocity (legged_gym's ``push_robots``)."""
    push_force: float = 40.0
    """Maximum horizontal push force on the trunk (N); each push draws uniform(0.3, 1) of it."""
    push_duration_s: float = 0.1
    """Duration of a force push (s)."""
    kick_speed: float = 1.0
    """Maximum base-velocity kick (m/s); each kick draws uniform(0.3, 1) of it, in a random
    horizontal direction."""


PushKind = Literal["none", "force", "kick"]
"""The ``--push`` option of the CLIs: no pushes, force impulses, or base-velocity kicks."""


def with_pushes(rand: RandomizationConfig, kind: PushKind, interval_s: float = 4.0) -> RandomizationConfig:
    """``rand`` with pushes of ``kind`` every ``interval_s`` on average (``none``: pushes off)."""
    if kind == "none":
        return replace(rand, push_interval_s=None)
    if interval_s <= 0:
        raise ValueError(f"push interval must be > 0 s, got {interval_s}")
    return replace(rand, push_interval_s=interval_s, push_kind=kind)


@dataclass(frozen=True)
class EnvConfig:
    """The batched Go1 locomotion task."""

    num_envs: int = 16
    """Number of robots stepped together."""
    ctrl_dt: float = 0.02
    """Control period (s); must be a multiple of ``scene.sim_dt``."""
    episode_s: float = 20.0
    """Episode length before truncation (s)."""
    seed: int = 0
    scene: SceneConfig = field(default_factory=SceneConfig)
    obs: ObsConfig = field(default_factory=ObsConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    rewards: RewardScales = field(default_factory=RewardScales)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    init_joint_noise: float = 0.05
    """Uniform noise on the initial joint angles (rad)."""
    max_tilt: float = 1.0
    """Terminate when the trunk tilts more than this from upright (rad)."""
    min_height: float = 0.12
    """Terminate when the trunk is lower than this (m)."""

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        n = round(self.ctrl_dt / self.scene.sim_dt)
        if n < 1 or abs(n * self.scene.sim_dt - self.ctrl_dt) > 1e-9:
            raise ValueError(f"ctrl_dt {self.ctrl_dt} is not a multiple of sim_dt {self.scene.sim_dt}")
        return n

    @property
    def episode_steps(self) -> int:
        return round(self.episode_s / self.ctrl_dt)


def default_config(**overrides: object) -> EnvConfig:
    """The default task, with top-level fields replaced by ``overrides``."""
    return EnvConfig(**overrides)  # type: ignore[arg-type]
