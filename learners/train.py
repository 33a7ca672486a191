"""Offline training of every learned component on an :class:`~learners.dataset.OfflineDataset`.

A *task* knows how to build one module (a dynamics variant or a head), its loss on a sampled
TensorDict batch, and its validation metrics; :class:`Trainer` runs Adam over a TorchRL replay
buffer, evaluates every ``eval_every`` iterations, and keeps the curve (``iteration, samples, wall_s,
train_loss, val_loss, val_loss_norm`` + task metrics) that ``loco learn`` writes as ``metrics.csv``.

Validation metrics shared by the dynamics variants (so that they compare across different losses):

* ``val_loss``: the variant's own training loss on the validation rows; ``val_loss_norm`` divides
  it by its value at iteration 0 (the paper's normalised dynamics loss).
* ``val_state_err``: one-step next-state error in normalised units,
  ``mean(((q' - q_next)/std(dq))^2) + mean(((qd' - qd_next)/std(dqd))^2)`` with the training
  split's delta stds (for ``lnn_com`` on the CoM state with the CoM stds).
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict
from torch import Tensor, nn

from learners import ddp
from learners.dataset import OfflineDataset, dynamics_batch, input_column, split_state
from learners.heads import (
    ActuatorConfig,
    ActuatorNet,
    DreamerConfig,
    DreamerHeads,
    EstimatorConfig,
    StateEstimator,
    discounted_returns,
    history_features,
    obs_context,
)
from learners.registry import (
    ALL_DYNAMICS,
    FULL_STATE_FORWARD,
    LEARN_VARIANTS,
    config_to_dict,
    default_config,
    make_model,
)
from pipeline.errors import UserError
from pipeline.sim.frames import start_frame_torch


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings shared by every task."""

    steps: int = 2000
    """Gradient steps."""
    batch_size: int = 256
    """Transitions per step (per rank)."""
    lr: float = 1e-3
    """Adam learning rate."""
    grad_clip: float = 10.0
    """Gradient-norm clip (0 disables)."""
    eval_every: int = 100
    """Iterations between validation evaluations."""
    val_rows: int = 4096
    """Validation rows used per evaluation (a fixed, evenly spaced subset)."""
    seed: int = 0
    """Seed of the weights and of the sampling."""
    device: str = "cpu"
    """Torch device (``cpu`` or ``cuda``)."""
    hidden: int = 256
    """Width of the two hidden layers of the dynamics models and the estimator / dreamer heads."""


def _chunks(td: TensorDict, size: int = 4096) -> list[TensorDict]:
    n = int(td.batch_size[0])
    return [td[i : i + size] for i in range(0, n, size)]


# ----------------------------------------------------------------------------- tasks


class Task:
    """Base class: one module, its loss and its validation metrics."""

    variant: str = ""
    model: nn.Module
    model_cfg: Any

    def set_dataset(self, ds: OfflineDataset) -> None:
        """Recompute per-row side tables after the data set changed (normalisation is kept)."""

    def loss(self, model: nn.Module, td: TensorDict) -> Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        """Validation metrics (``val_loss`` at least), averaged over rows."""
        n = int(td.batch_size[0])
        total = sum(float(self.loss(model, c)) * int(c.batch_size[0]) for c in _chunks(td))
        return {"val_loss": total / max(n, 1)}

    def refresh(self, model: nn.Module) -> None:
        """Hook called every so often during training (e.g. value bootstrap refresh)."""


class DynamicsTask(Task):
    """A dynamics variant (``bnn``, ``lnn_fd``, ``lnn_diag``, ``lnn_id``, ``lnn_com``, the action-fed ones).

    Every batch feeds the model what the variant is registered to take (``learners.registry.input_of``:
    the logged torque or the logged action, :func:`learners.dataset.dynamics_batch`). With
    ``rollout_horizon`` H > 1 (full-state forward models only) the training loss is the open-loop
    rollout loss on H-step windows (SliceSampler): from the true start state, feed the logged inputs,
    and average ``mean(((q_k - q*_k)/std(dq))^2) + mean(((qd_k - qd*_k)/std(dqd))^2)`` over k = 1..H,
    all in the heading frame of the window start. Validation stays one-step.
    """

    def __init__(self, variant: str, ds: OfflineDataset, model_cfg: Any = None, hidden: int = 256,
                 rollout_horizon: int = 1) -> None:
        if rollout_horizon > 1 and variant not in FULL_STATE_FORWARD:
            raise UserError(f"--rollout-horizon > 1 needs a full-state forward model "
                            f"({', '.join(FULL_STATE_FORWARD)}), not {variant}")
        self.variant = variant
        self.horizon = rollout_horizon if rollout_horizon > 1 else None
        self.model_cfg = model_cfg or default_config(variant, hidden)
        self.model = make_model(variant, self.model_cfg)
        self.stats = ds.model_stats(variant)
        self.model.set_normalization(self.stats)

    def loss(self, model: nn.Module, td: TensorDict) -> Tensor:
        if self.horizon is None or self._one_step:
            return model.loss(dynamics_batch(td, self.variant))
        w = td.reshape(-1, self.horizon)
        ws = torch.cat([w["world_state"][:, :1], w["next", "world_state"]], dim=1).float()
        q, qd = start_frame_torch(*split_state(ws))
        pq, pqd = model.rollout(q[:, 0], qd[:, 0], w[input_column(self.variant)].float())
        dq, dqd = self.stats["dq_std"].to(q.device), self.stats["dqd_std"].to(q.device)
        return ((pq - q[:, 1:]) / dq).square().mean() + ((pqd - qd[:, 1:]) / dqd).square().mean()

    _one_step = False

    @torch.no_grad()
    def metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        self._one_step = True  # validation rows are single transitions
        try:
            return self._metrics(model, td)
        finally:
            self._one_step = False

    def _metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        out = Task.metrics(self, model, td)
        dq = self.stats["dq_std"].to(td.device)
        dqd = self.stats["dqd_std"].to(td.device)
        total, n = 0.0, 0
        for c in _chunks(td):
            b = dynamics_batch(c, self.variant)
            qn, qdn = model.step(b.q, b.qd, b.u)
            err = ((qn - b.q_next) / dq).square().mean(1) + ((qdn - b.qd_next) / dqd).square().mean(1)
            total += float(err.sum())
            n += len(b)
        out["val_state_err"] = total / max(n, 1)
        return out


class ObsDynamicsTask(Task):
    """``bnn_obs``: the paper's observation-space BNN, ``(o_t, a_t) -> o_{t+1}``.

    It predicts the dynamic columns of the observation (:mod:`learners.obs_space`: joints, joint
    velocities, projected gravity, body velocity extras; the layout is inferred from the data and
    checked against the logged states); the previous-action block of ``o_{t+1}`` is the applied
    action, the command and the gait clock are carried over. The loss is the MSE of the per-column
    normalised delta (the BNN's loss, on the observation). ``a_t`` is the logged action (the policy's
    output), not the torque: that is the paper's model, which has no actuator model in front of it.

    Validation adds ``val_obs_err``: ``mean(((o' - o_next)/std(do))^2)`` over the predicted columns.
    """

    variant = "bnn_obs"

    def __init__(self, ds: OfflineDataset, model_cfg: Any = None, hidden: int = 256) -> None:
        from dataclasses import replace

        from learners.models.bnn import ObsBNN
        from learners.obs_space import infer_layout

        tr = ds.split("train")
        self.layout = infer_layout(tr["observation"][:4096], tr["state"][:4096])
        cfg = model_cfg or default_config("bnn_obs", hidden)
        self.model_cfg = replace(cfg, n_obs=ds.obs_dim, n_act=int(tr["action"].shape[1]),
                                 predict=self.layout.dynamic, action_start=self.layout.action_start)
        self.model = ObsBNN(self.model_cfg)
        obs, nxt = tr["observation"].float(), tr["next", "observation"].float()
        stats = ObsBNN.compute_stats(obs, tr["action"].float(), nxt)
        self.model.set_normalization(stats)
        self.dobs_std = self.model.net.out_std.detach().clone()

    def loss(self, model: nn.Module, td: TensorDict) -> Tensor:
        return model.loss(td["observation"].float(), td["action"].float(), td["next", "observation"].float())

    @torch.no_grad()
    def metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        out = super().metrics(model, td)
        idx = list(self.layout.dynamic)
        total, n = 0.0, 0
        for c in _chunks(td):
            pred = model(c["observation"].float(), c["action"].float())
            err = ((pred[:, idx] - c["next", "observation"].float()[:, idx]) / self.dobs_std.to(pred.device))
            total += float(err.square().mean(1).sum())
            n += int(c.batch_size[0])
        out["val_obs_err"] = total / max(n, 1)
        return out


class EstimatorTask(Task):
    """``E_theta``: observation -> canonical (q, qd)."""

    variant = "estimator"

    def __init__(self, ds: OfflineDataset, model_cfg: EstimatorConfig | None = None, hidden: int = 256) -> None:
        self.model_cfg = model_cfg or EstimatorConfig(n_obs=ds.obs_dim, hidden=(hidden, hidden))
        if self.model_cfg.n_obs != ds.obs_dim:
            from dataclasses import replace

            self.model_cfg = replace(self.model_cfg, n_obs=ds.obs_dim)
        self.model = StateEstimator(self.model_cfg)
        self.model.set_normalization(ds.stats)

    def loss(self, model: nn.Module, td: TensorDict) -> Tensor:
        q, qd = split_state(td["state"])
        return model.loss(td["observation"], q, qd)

    @torch.no_grad()
    def metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        out = super().metrics(model, td)
        q, qd = split_state(td["state"])
        qh, qdh = model(td["observation"])
        out["val_height_rmse"] = float((qh[:, 2] - q[:, 2]).square().mean().sqrt())
        out["val_linvel_rmse"] = float((qdh[:, :3] - qd[:, :3]).square().mean().sqrt())
        out["val_joint_vel_rmse"] = float((qdh[:, 6:] - qd[:, 6:]).square().mean().sqrt())
        return out


class ActuatorTask(Task):
    """Actuator network on (position error, velocity) histories -> logged torque."""

    variant = "actuator"

    def __init__(self, ds: OfflineDataset, model_cfg: ActuatorConfig | None = None, hidden: int = 256) -> None:
        self.model_cfg = model_cfg or ActuatorConfig()
        self.model = ActuatorNet(self.model_cfg)
        self.set_dataset(ds)
        tr = ds.index["train"]
        self.model.set_scales(self.pos_err[tr], self.vel[tr], ds.td["torque"][tr])

    def set_dataset(self, ds: OfflineDataset) -> None:
        q, qd = split_state(ds.td["state"])
        self.pos_err, self.vel = history_features(ds.td["episode"], ds.td["action"], q[:, 6:], qd[:, 6:],
                                                  self.model_cfg.history)

    def _inputs(self, td: TensorDict) -> tuple[Tensor, Tensor]:
        rows = td["row"].cpu()
        return self.pos_err[rows].to(td.device), self.vel[rows].to(td.device)

    def loss(self, model: nn.Module, td: TensorDict) -> Tensor:
        e, v = self._inputs(td)
        return model.loss(e, v, td["torque"])

    @torch.no_grad()
    def metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        out = super().metrics(model, td)
        e, v = self._inputs(td)
        out["val_torque_rmse"] = float((model(e, v) - td["torque"]).square().mean().sqrt())
        return out


def check_value_fall_cost(value: float) -> float:
    """``value`` as the fall cost C of the dreamer's value targets; a :class:`UserError` unless finite and >= 0."""
    if not math.isfinite(value) or value < 0:
        raise UserError(f"--value-fall-cost must be a finite number >= 0, got {value}")
    return float(value)


class DreamerTask(Task):
    """Cloned policy, reward model and value function, trained together (sum of the three losses).

    ``clone_collectors`` (names of ``ds.collectors``): π_θ imitates only these collectors' rows (e.g.
    the expert's, not the planner's); None: every row. Reward and value train on every row.
    """

    variant = "dreamer"

    def __init__(self, ds: OfflineDataset, model_cfg: DreamerConfig | None = None, hidden: int = 256,
                 clone_collectors: tuple[str, ...] | None = None, value_fall_cost: float | None = None) -> None:
        from dataclasses import replace

        cfg = model_cfg or DreamerConfig(hidden=(hidden, hidden), context=True)
        if value_fall_cost is not None:
            cfg = replace(cfg, value_fall_cost=check_value_fall_cost(value_fall_cost))
        self.model_cfg = replace(cfg, n_obs=ds.obs_dim)
        self.model = DreamerHeads(self.model_cfg)
        self.ds = ds
        self.clone_collectors = clone_collectors
        self.bootstrap: Tensor | None = None
        self.set_dataset(ds)
        self.model.set_normalization(ds.stats, self.value_target[ds.index["train"]])

    def set_dataset(self, ds: OfflineDataset) -> None:
        self.ds = ds
        self.bootstrap = None
        self.clone_weight: Tensor | None = None
        """Per row of ``ds.td``: 1 where π_θ imitates the row's policy_action, else 0 (None: all rows)."""
        if self.clone_collectors is not None:
            chosen = [i for i, name in enumerate(ds.collectors) if name in set(self.clone_collectors)]
            if not chosen:
                raise UserError("the cloned policy would imitate no collector (--no-clone-extra with only extra rows)")
            self.clone_weight = torch.isin(ds.td["collector"], torch.tensor(chosen)).float()
        self._returns()

    def _returns(self) -> None:
        td = self.ds.td
        self.value_target = discounted_returns(td["next", "reward"].reshape(-1), td["episode"],
                                               td["next", "terminated"].reshape(-1), self.model_cfg.gamma,
                                               self.bootstrap, self.model_cfg.value_fall_cost).float()

    @torch.no_grad()
    def refresh(self, model: nn.Module) -> None:
        """Re-estimate ``V(s')`` at the last row of every trajectory (the bootstrap of truncated tails)."""
        td = self.ds.td
        ep = td["episode"]
        last = torch.ones_like(ep, dtype=torch.bool)
        last[:-1] = ep[1:] != ep[:-1]
        rows = torch.nonzero(last).squeeze(1)
        dev = next(model.parameters()).device
        q, qd = split_state(td["next", "state"][rows].to(dev))
        prev, phase = obs_context(td["next", "observation"][rows].to(dev))  # the successor's context
        boot = torch.zeros(len(ep))
        boot[rows] = model.value(q, qd, td["command"][rows].to(dev), prev, phase).float().cpu()
        self.bootstrap = boot
        self._returns()

    def _parts(self, model: nn.Module, td: TensorDict) -> dict[str, Tensor]:
        q, qd = split_state(td["state"])
        rows = td["row"].cpu()
        target = self.value_target[rows].to(td.device)
        weight = None if self.clone_weight is None else self.clone_weight[rows].to(td.device)
        return model.losses(td["observation"], q, qd, td["action"], td["command"], td["policy_action"],
                            td["next", "reward"].reshape(-1), target, policy_weight=weight)

    def loss(self, model: nn.Module, td: TensorDict) -> Tensor:
        p = self._parts(model, td)
        return p["policy"] + p["reward"] + p["value"]

    @torch.no_grad()
    def metrics(self, model: nn.Module, td: TensorDict) -> dict[str, float]:
        sums: dict[str, float] = {}
        n = int(td.batch_size[0])
        for c in _chunks(td):
            for k, v in self._parts(model, c).items():
                sums[k] = sums.get(k, 0.0) + float(v) * int(c.batch_size[0])
        out = {f"val_{k}_loss": v / max(n, 1) for k, v in sums.items()}
        out["val_loss"] = sum(out.values())
        return out


def make_task(variant: str, ds: OfflineDataset, hidden: int = 256, rollout_horizon: int = 1,
              clone_collectors: tuple[str, ...] | None = None, value_fall_cost: float | None = None) -> Task:
    """The task for a variant name (dynamics variants and heads); ``rollout_horizon`` > 1 trains a
    forward dynamics model on H-step open-loop rollouts (see :class:`DynamicsTask`); ``clone_collectors``
    limits the dreamer's cloned policy to those collectors' rows and ``value_fall_cost`` sets its value
    targets' fall cost (:class:`DreamerTask`; None: the config's default)."""
    if variant in ALL_DYNAMICS:
        return DynamicsTask(variant, ds, hidden=hidden, rollout_horizon=rollout_horizon)
    if variant == "bnn_obs":
        if rollout_horizon > 1:
            raise UserError("--rollout-horizon > 1 is for the state-space models, not bnn_obs")
        return ObsDynamicsTask(ds, hidden=hidden)
    if variant == "estimator":
        return EstimatorTask(ds, hidden=hidden)
    if variant == "actuator":
        return ActuatorTask(ds, hidden=hidden)
    if variant == "dreamer":
        return DreamerTask(ds, hidden=hidden, clone_collectors=clone_collectors, value_fall_cost=value_fall_cost)
    raise ValueError(f"unknown variant {variant!r}; choose one of {LEARN_VARIANTS}")


# ----------------------------------------------------------------------------- trainer


class Trainer:
    """Adam over a replay buffer of the training split, with periodic validation.

    Args:
        task: what to train.
        ds: the data set.
        cfg: optimisation settings.
        ctx: DDP context (``ddp.init()``); each rank samples its own trajectory shard.
    """

    def __init__(self, task: Task, ds: OfflineDataset, cfg: TrainConfig, ctx: ddp.DistContext | None = None) -> None:
        self.task, self.cfg, self.ctx = task, cfg, ctx or ddp.DistContext()
        self.device = torch.device(cfg.device)
        task.model.to(self.device)
        self.module = ddp.wrap(self.ctx, ddp.LossModule(task.model, task.loss))
        self.opt = torch.optim.Adam(task.model.parameters(), lr=cfg.lr)
        self.iteration = 0
        self.samples = 0
        self.skipped = 0
        self.history: list[dict[str, float]] = []
        self.val0: float | None = None
        self._train_losses: list[float] = []
        self._t0 = time.monotonic()
        self.set_dataset(ds)

    def set_dataset(self, ds: OfflineDataset) -> None:
        """Use a new (grown) data set from the next step on; normalisation stays as built."""
        self.ds = ds
        if ds is not getattr(self.task, "ds", None):
            self.task.set_dataset(ds)
        self.buffer = ds.replay_buffer("train", self.cfg.batch_size, horizon=getattr(self.task, "horizon", None),
                                       rank=self.ctx.rank, world_size=self.ctx.world_size)
        val_name = "val" if len(ds.index["val"]) else "train"
        val = ds.split(val_name)
        n = int(val.batch_size[0])
        if n > self.cfg.val_rows:
            val = val[torch.linspace(0, n - 1, self.cfg.val_rows).round().long()]
        self.val = val.to(self.device)

    def step(self) -> float:
        """One gradient step; returns the training loss. A batch whose loss is non-finite, or whose
        forward pass fails numerically (e.g. a Cholesky of a blown-up rollout), is skipped and counted
        in ``skipped_steps`` (under DDP every rank must fail alike, or the gradient sync would hang)."""
        batch = self.buffer.sample().to(self.device)
        self.task.model.train()
        self.opt.zero_grad(set_to_none=True)
        try:
            loss = self.module(batch)
        except torch.linalg.LinAlgError:
            loss = None
        if loss is None or not torch.isfinite(loss):
            self.skipped += 1
            self.iteration += 1
            return float("nan")
        loss.backward()
        if self.cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.task.model.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.iteration += 1
        self.samples += int(batch.batch_size[0]) * self.ctx.world_size
        value = float(loss.detach())
        self._train_losses.append(value)
        return value

    def evaluate(self) -> dict[str, float]:
        """Validation metrics now; appends a row to :attr:`history`."""
        self.task.model.eval()
        m = self.task.metrics(self.task.model, self.val)
        train = sum(self._train_losses) / len(self._train_losses) if self._train_losses else m["val_loss"]
        train = ddp.all_reduce_mean(self.ctx, train)
        self._train_losses.clear()
        if self.val0 is None:
            self.val0 = m["val_loss"] if m["val_loss"] > 0 else 1.0
        row = {"iteration": float(self.iteration), "samples": float(self.samples),
               "wall_s": time.monotonic() - self._t0, "train_loss": train, "val_loss": m["val_loss"],
               "val_loss_norm": m["val_loss"] / self.val0, "skipped_steps": float(self.skipped)}
        row.update({k: v for k, v in m.items() if k != "val_loss"})
        self.history.append(row)
        return row

    def run(self, steps: int, progress: bool = True, should_stop: Callable[[], bool] | None = None,
            refresh_every: int | None = None) -> dict[str, float]:
        """Train ``steps`` more iterations (evaluating at 0 if nothing was evaluated yet)."""
        from tqdm import tqdm

        if not self.history:
            self.evaluate()
        bar = tqdm(total=steps, desc=self.task.variant, disable=not (progress and self.ctx.is_main),
                   dynamic_ncols=True, leave=False)
        refresh_every = refresh_every or getattr(self.task.model_cfg, "refresh_every", None)
        try:
            for _ in range(steps):
                loss = self.step()
                bar.update(1)
                if refresh_every and self.iteration % refresh_every == 0:
                    self.task.refresh(self.task.model)
                if self.iteration % self.cfg.eval_every == 0:
                    row = self.evaluate()
                    bar.set_postfix(loss=f"{loss:.3g}", val=f"{row['val_loss']:.3g}")
                if should_stop is not None and should_stop():
                    break
        finally:
            bar.close()
        if self.history[-1]["iteration"] != self.iteration:
            self.evaluate()
        return self.history[-1]

    def csv_bytes(self) -> bytes:
        """The curve as CSV (columns: iteration, samples, wall_s, train_loss, val_loss, val_loss_norm, ...)."""
        keys: list[str] = []
        for row in self.history:
            keys += [k for k in row if k not in keys]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        for row in self.history:
            w.writerow({k: (int(v) if k in ("iteration", "samples", "skipped_steps") else f"{v:.6g}")
                        for k, v in row.items()})
        return buf.getvalue().encode()

    def model_cfg_dict(self) -> dict[str, Any]:
        return config_to_dict(self.task.model_cfg)


__all__ = [
    "ActuatorTask",
    "DreamerTask",
    "DynamicsTask",
    "EstimatorTask",
    "ObsDynamicsTask",
    "Task",
    "TrainConfig",
    "Trainer",
    "make_task",
]
