"""Frozen dataclass configs of the PPO expert trainer; tyro turns the field docstrings into ``--help``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pipeline.sim.config import CommandConfig, EnvConfig, ObsConfig, RewardScales

DEFAULT_OUT = Path("checkpoints")
"""Default checkpoint-store root of ``loco train-expert`` (it writes ``<root>/expert/<iteration>/``)."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (rsl_rl defaults, adapted to a CPU with ~100 envs)."""

    clip_epsilon: float = 0.2
    """Clip range of the probability ratio."""
    entropy_coef: float = 0.005
    """Entropy bonus at the start of training."""
    entropy_coef_final: float = 0.001
    """Entropy bonus at the end of training (linear decay over ``total_steps``)."""
    critic_coef: float = 1.0
    """Weight of the value loss."""
    epochs: int = 5
    """Passes over each collected batch."""
    minibatches: int = 4
    """Minibatches per pass (sampled without replacement)."""
    lr: float = 1e-3
    """Initial Adam learning rate (adapted to the KL target)."""
    desired_kl: float = 0.01
    """Target KL per minibatch of the adaptive learning rate; 0 keeps ``lr`` fixed."""
    lr_bounds: tuple[float, float] = (1e-5, 1e-2)
    """Bounds of the adaptive learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    lmbda: float = 0.95
    """GAE lambda."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip."""


def expert_obs_config() -> ObsConfig:
    """The expert's observation: the paper's 42 dims + IMU angular velocity (3) + gait clock (2) = 47."""
    return ObsConfig(base_ang_vel=True, gait_phase=True)


def expert_rewards() -> RewardScales:
    """Reward scales of the expert's task: the env defaults with stronger, narrower velocity tracking."""
    return RewardScales(tracking_lin_vel=2.0, tracking_ang_vel=1.0, tracking_sigma=0.15)


@dataclass(frozen=True)
class TrainConfig:
    """``loco train-expert``: train the PPO expert on flat ground into the store (``<out>/expert/<iteration>/``)."""

    total_steps: int = 20_000_000
    """Environment transitions to train for (all envs together)."""
    envs: int = 96
    """Robots simulated together in the collector."""
    steps_per_env: int = 24
    """Rollout length per env and iteration (frames per batch = envs * steps_per_env)."""
    out: Path = DEFAULT_OUT
    """Checkpoint-store root: ``expert/<iteration>/`` versions, ``expert/{latest,best}`` tags,
    ``expert/{metrics.csv,curve.png,train_state.pt}``; versions no tag points at are pruned."""
    seed: int = 0
    """Seed of the env, the policy's sampling and the network initialisation."""
    resume: bool = False
    """Continue from ``<out>/expert/latest`` and ``<out>/expert/train_state.pt``."""
    residual: bool = True
    """Learn a residual over the scripted trot (action = trot(command, phase) + MLP); else plain PPO."""
    init_std: float = 0.3
    """Initial action standard deviation (action units; 1 unit = ACTION_SCALE rad)."""
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths of the actor MLP (tanh)."""
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths of the critic MLP (tanh)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    obs: ObsConfig = field(default_factory=expert_obs_config)
    """Observation extras of the expert (recorded in the checkpoint; collectors rebuild it)."""
    commands: CommandConfig = field(default_factory=CommandConfig)
    rewards: RewardScales = field(default_factory=expert_rewards)
    episode_s: float = 20.0
    """Training episode length (s)."""
    save_every: int = 20
    """Write a ``latest`` version (and metrics, curve) every this many iterations."""
    eval_every: int = 40
    """Run a quick command-sweep evaluation every this many iterations; the best is tagged ``best``."""
    max_minutes: float = 0.0
    """Stop after this much wall time (minutes) and save; 0 means no limit."""
    threads: int = 1
    """torch intra-op threads."""
    progress: bool = True
    """Show a tqdm progress bar."""

    def env_config(self) -> EnvConfig:
        """The training env of this config (``envs`` robots, seeded with ``seed``)."""
        return EnvConfig(
            num_envs=self.envs,
            episode_s=self.episode_s,
            seed=self.seed,
            obs=self.obs,
            commands=self.commands,
            rewards=self.rewards,
        )
