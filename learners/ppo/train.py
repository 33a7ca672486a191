"""``loco train-expert``: train the PPO expert with a TorchRL ``Collector`` over ``Go1TorchEnv``.

Writes under ``--out``: ``latest/`` (actor weights + manifest, every ``save_every`` iterations and
at the end), ``best/`` (the best quick command-sweep evaluation so far), ``metrics.csv``,
``curve.png`` and ``train_state.pt`` (critic, optimiser and counters for ``--resume``; not needed
to use the expert).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.collectors import Collector
from tqdm import tqdm

from learners.ppo.checkpoint import BEST, VARIANT, ActorSpec, load_expert_checkpoint, prune, save_expert
from learners.ppo.config import TrainConfig
from learners.ppo.evaluate import command_sweep, run_sweep
from learners.ppo.networks import Actor, Critic
from learners.ppo.ppo import PPOAgent
from learners.ppo.torchrl_env import Go1TorchEnv
from pipeline.cliutil import entry_point, parse
from pipeline.errors import UserError
from pipeline.provenance import git_rev, to_jsonable
from pipeline.sim.env import PRIVILEGED_DIM

TRAIN_STATE = "train_state.pt"
CSV_FIELDS = (
    "iteration", "samples", "wall_s", "fps", "return", "episode_s", "lin_err", "yaw_err", "fall_frac",
    "loss_objective", "loss_critic", "loss_entropy", "kl", "clip_fraction", "lr", "std", "entropy_coef",
    "eval_lin_vel_rmse", "eval_yaw_rate_rmse", "eval_fall_rate",
)
QUICK_EVAL_EPISODES = 24
QUICK_EVAL_SECONDS = 6.0


def eval_score(metrics: dict[str, float]) -> float:
    """Lower is better: each metric relative to its target (0.15 m/s, 0.3 rad/s, 2 % falls)."""
    return metrics["lin_vel_rmse"] / 0.15 + metrics["yaw_rate_rmse"] / 0.3 + metrics["fall_rate"] / 0.02


class EpisodeTracker:
    """Running per-env returns and lengths across collector batches; N envs."""

    def __init__(self, num_envs: int) -> None:
        self.ret = torch.zeros(num_envs)
        self.len = torch.zeros(num_envs)
        self.returns: list[float] = []
        self.lengths: list[float] = []
        self.falls = 0

    def add(self, reward: torch.Tensor, done: torch.Tensor, terminated: torch.Tensor) -> None:
        """reward, done, terminated: Shape (N, T, 1) from a collector batch."""
        for t in range(reward.shape[1]):
            self.ret += reward[:, t, 0]
            self.len += 1
            d = done[:, t, 0]
            if d.any():
                self.returns += self.ret[d].tolist()
                self.lengths += self.len[d].tolist()
                self.falls += int(terminated[:, t, 0].sum())
                self.ret[d] = 0.0
                self.len[d] = 0.0

    def pop(self) -> tuple[float, float, float]:
        """(mean return, mean length in steps, fraction of finished episodes that fell) since the last pop."""
        if not self.returns:
            return math.nan, math.nan, math.nan
        out = (float(np.mean(self.returns)), float(np.mean(self.lengths)), self.falls / len(self.returns))
        self.returns, self.lengths, self.falls = [], [], 0
        return out


def plot_curve(rows: list[dict[str, Any]], path: Path) -> None:
    """Write the learning curve PNG (return, episode length, tracking errors, policy std)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def col(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r.get(name) not in (None, "") else np.nan for r in rows])

    x = col("samples") / 1e6

    def finite(name: str) -> tuple[np.ndarray, np.ndarray]:
        """Points of a column where it is finite (iterations without a finished episode are NaN)."""
        y = col(name)
        ok = np.isfinite(y)
        return x[ok], y[ok]

    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    axes[0, 0].plot(*finite("return"))
    axes[0, 0].set_title("episode return (finished episodes)")
    axes[0, 1].plot(*finite("episode_s"))
    axes[0, 1].set_title("episode length (s)")
    axes[1, 0].plot(x, col("lin_err"), label="train lin (m/s)")
    axes[1, 0].plot(x, col("yaw_err"), label="train yaw (rad/s)")
    for name, label in (("eval_lin_vel_rmse", "eval lin"), ("eval_yaw_rate_rmse", "eval yaw")):
        axes[1, 0].plot(*finite(name), "o-", label=label)
    axes[1, 0].set_title("tracking RMSE")
    axes[1, 0].legend()
    axes[1, 1].plot(x, col("std"))
    axes[1, 1].set_title("policy std")
    for ax in axes.flat:
        ax.set_xlabel("samples (M)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


class Trainer:
    """Builds env, networks, agent and collector from a :class:`TrainConfig`; ``run()`` trains."""

    def __init__(self, cfg: TrainConfig) -> None:
        if cfg.residual and not cfg.obs.gait_phase:
            raise UserError("--residual needs the gait-phase observation (--obs.gait-phase)")
        self.cfg = cfg
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.root = Path(cfg.out)
        self.out = self.root / VARIANT
        """The expert's store directory: versions, tags, ``metrics.csv``, ``curve.png``, ``train_state.pt``."""
        self.obs_dim = cfg.obs.dim
        self.spec = ActorSpec(self.obs_dim, tuple(cfg.actor_hidden), cfg.residual, cfg.init_std, cfg.obs)
        self.actor = Actor(self.obs_dim, cfg.actor_hidden, cfg.residual, cfg.init_std)
        self.critic = Critic(self.obs_dim, PRIVILEGED_DIM, cfg.critic_hidden)
        self.frames = cfg.envs * cfg.steps_per_env
        self.agent = PPOAgent(self.actor, self.critic, cfg.ppo, self.frames)
        self.iteration, self.samples, self.wall = 0, 0, 0.0
        self.best_score = math.inf
        self.last_eval: dict[str, float] = {}
        self.rows: list[dict[str, Any]] = []
        self.revision = git_rev(mark_dirty=True)
        """Revision of the code at the start of this training session (recorded in every manifest)."""
        if cfg.resume:
            self._resume()
        env_cfg = dataclasses.replace(cfg.env_config(), seed=cfg.seed + 7919 * self.iteration)
        self.env = Go1TorchEnv(env_cfg)
        self.collector = Collector(self.env, self.agent.policy, frames_per_batch=self.frames, total_frames=-1,
            auto_register_policy_transforms=False,
        )
        self.tracker = EpisodeTracker(cfg.envs)

    # ------------------------------------------------------------------ persistence
    def _resume(self) -> None:
        state_path = self.out / TRAIN_STATE
        if not state_path.is_file():
            raise UserError(f"--resume: no {state_path}")
        ckpt, spec = load_expert_checkpoint(self.out)
        if spec != self.spec:
            raise UserError(f"--resume: checkpoint architecture {spec} differs from the config {self.spec}")
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        if int(state["iteration"]) != ckpt.manifest.version:
            raise UserError(f"--resume: {state_path} is at iteration {state['iteration']}, "
                            f"{ckpt.path} at {ckpt.manifest.version}")
        self.actor.load_state_dict(ckpt.state_dict)
        self.critic.load_state_dict(state["critic"])
        self.agent.optim.load_state_dict(state["optim"])
        self.agent._set_lr(float(state["lr"]))
        self.iteration, self.samples = int(state["iteration"]), int(state["samples"])
        self.wall, self.best_score = float(state["wall_s"]), float(state["best_score"])
        csv_path = self.out / "metrics.csv"
        if csv_path.is_file():
            with open(csv_path) as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= self.iteration]

    def config_json(self) -> dict[str, Any]:
        return to_jsonable(self.cfg)

    def save(self, tag: str, metrics: dict[str, float]) -> Path:
        """Write the actor as store version ``<iteration>`` and point ``tag`` (``latest``/``best``) at it."""
        return save_expert(
            self.root, self.actor, self.spec, version=self.iteration, config=self.config_json(),
            samples=self.samples, wall_time_s=self.wall, metrics=metrics, revision=self.revision, tag=tag,
        )

    def save_all(self) -> None:
        """A ``latest`` version, ``train_state.pt``, ``metrics.csv`` and ``curve.png``; untagged versions pruned."""
        self.out.mkdir(parents=True, exist_ok=True)
        last = self.rows[-1] if self.rows else {}
        metrics = {k: float(v) for k, v in last.items() if k in ("return", "episode_s", "lin_err", "yaw_err")
                   and v not in ("", None) and math.isfinite(float(v))}
        metrics.update({f"quick_{k}": v for k, v in self.last_eval.items()})
        self.save("latest", metrics)
        state = {
            "critic": self.critic.state_dict(), "optim": self.agent.optim.state_dict(), "lr": self.agent.lr,
            "iteration": self.iteration, "samples": self.samples, "wall_s": self.wall,
            "best_score": self.best_score,
        }
        tmp = self.out / (TRAIN_STATE + ".tmp")
        torch.save(state, tmp)
        tmp.replace(self.out / TRAIN_STATE)
        with open(self.out / "metrics.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            writer.writeheader()
            writer.writerows(self.rows)
        if self.rows:
            plot_curve(self.rows, self.out / "curve.png")
        prune(self.root)

    # ------------------------------------------------------------------ evaluation
    @torch.no_grad()
    def quick_eval(self) -> dict[str, float]:
        """A short command sweep with the deterministic policy."""
        def policy(obs: np.ndarray) -> np.ndarray:
            return self.actor.mean_action(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

        commands = command_sweep(QUICK_EVAL_EPISODES, seed=1234)
        return run_sweep(policy, self.cfg.obs, commands, seconds=QUICK_EVAL_SECONDS, seed=1234)

    # ------------------------------------------------------------------ loop
    def entropy_coef(self) -> float:
        p = self.cfg.ppo
        frac = min(self.samples / max(self.cfg.total_steps, 1), 1.0)
        return p.entropy_coef + (p.entropy_coef_final - p.entropy_coef) * frac

    def step(self, batch: Any) -> dict[str, Any]:
        """One iteration on a collector batch (envs, steps): PPO update and statistics."""
        t0 = time.perf_counter()
        cmd = batch["observation"][..., 39:42]
        priv = batch["next", "privileged"]
        live = ~batch["next", "terminated"][..., 0]
        lin_err = ((priv[..., 0:2] - cmd[..., 0:2]) ** 2).sum(-1)[live].mean().sqrt()
        yaw_err = ((priv[..., 5] - cmd[..., 2]) ** 2)[live].mean().sqrt()
        self.tracker.add(batch["next", "reward"], batch["next", "done"], batch["next", "terminated"])
        coef = self.entropy_coef()
        self.agent.set_entropy_coef(coef)
        stats = self.agent.update(batch)
        self.collector.update_policy_weights_()
        self.iteration += 1
        self.samples += batch.numel()
        ret, length, falls = self.tracker.pop()
        row: dict[str, Any] = {
            "iteration": self.iteration, "samples": self.samples, "return": ret,
            "episode_s": length * self.env.cfg.ctrl_dt, "lin_err": float(lin_err), "yaw_err": float(yaw_err),
            "fall_frac": falls, "entropy_coef": coef, **{k: stats[k] for k in CSV_FIELDS if k in stats},
        }
        row["update_s"] = time.perf_counter() - t0
        return row

    def run(self) -> Path:
        """Train until ``total_steps`` (or ``max_minutes``); returns the ``latest`` version directory."""
        cfg = self.cfg
        bar = tqdm(total=cfg.total_steps, initial=min(self.samples, cfg.total_steps), unit="step",
                   disable=not cfg.progress, dynamic_ncols=True, smoothing=0.05)
        session_start = time.perf_counter()
        tick = time.perf_counter()
        ret_ema = math.nan
        try:
            for batch in self.collector:
                row = self.step(batch)
                now = time.perf_counter()
                self.wall += now - tick
                row["fps"] = batch.numel() / max(now - tick, 1e-9)
                tick = now
                row["wall_s"] = self.wall
                if self.iteration % cfg.eval_every == 0:
                    self.last_eval = self.quick_eval()
                    row.update({f"eval_{k}": v for k, v in self.last_eval.items() if f"eval_{k}" in CSV_FIELDS})
                    score = eval_score(self.last_eval)
                    if score < self.best_score:
                        self.best_score = score
                        self.save(BEST, {f"quick_{k}": v for k, v in self.last_eval.items()})
                    tick = time.perf_counter()
                self.rows.append({k: row.get(k, "") for k in CSV_FIELDS})
                if math.isfinite(row["return"]):
                    ret_ema = row["return"] if math.isnan(ret_ema) else 0.8 * ret_ema + 0.2 * row["return"]
                bar.update(batch.numel())
                bar.set_postfix(
                    it=self.iteration, ret=f"{ret_ema:.2f}", ep_s=f"{row['episode_s']:.1f}",
                    lin=f"{row['lin_err']:.3f}", yaw=f"{row['yaw_err']:.3f}", std=f"{row['std']:.3f}",
                    lr=f"{row['lr']:.1e}", refresh=False,
                )
                if self.iteration % cfg.save_every == 0:
                    self.save_all()
                    tick = time.perf_counter()
                out_of_time = cfg.max_minutes > 0 and time.perf_counter() - session_start > 60 * cfg.max_minutes
                if self.samples >= cfg.total_steps or out_of_time:
                    break
        finally:
            bar.close()
            self.collector.shutdown()
            if self.iteration > 0:
                self.save_all()
        latest = self.out / "latest"
        return self.out / latest.read_text().strip() if latest.is_file() else self.out


@entry_point("loco train-expert")
def main(argv: list[str]) -> int:
    """Entry point of ``loco train-expert``."""
    cfg = parse(TrainConfig, argv, prog="loco train-expert")
    if cfg.envs < 1 or cfg.steps_per_env < 1 or cfg.total_steps < 1:
        raise UserError("--envs, --steps-per-env and --total-steps must be positive")
    trainer = Trainer(cfg)
    path = trainer.run()
    print(f"loco train-expert: {trainer.iteration} iterations, {trainer.samples} samples, "
          f"{trainer.wall:.0f} s; checkpoint {path}")
    return 0
