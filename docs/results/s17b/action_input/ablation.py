"""Ablation: is bnn_obs's long-horizon advantage its *action* input? The state BNN (``bnn``, same class, config and
training recipe: 1500 Adam steps, batch 256, lr 1e-3, the project's Trainer) fed the policy's action a_t (the PD
targets, 12 wide like the torque) instead of the logged torque, evaluated with the same k-step functions on the same
test windows (state error, and obs_err on the observation like bnn_obs), 3 seeds.

    PYTHONPATH=. OMP_NUM_THREADS=1 python docs/results/s17b/action_input/ablation.py \
        > docs/results/s17b/action_input/result.json
"""

from __future__ import annotations

import dataclasses
import json

import torch

from learners.dataset import OfflineDataset, dynamics_batch
from learners.eval_dynamics import _mean_std, kstep_errors, obs_scales, state_scales, true_windows
from learners.train import DynamicsTask, TrainConfig, Trainer

torch.set_num_threads(1)
ARCHIVE = "/work/shared_runs/s17/paper17"
HORIZONS = (1, 5, 10, 25, 50)


class ActionInputTask(DynamicsTask):
    """``bnn`` with u = the logged action instead of the torque (input normalised by the action's stats)."""

    def __init__(self, ds: OfflineDataset) -> None:
        super().__init__("bnn", ds)
        self.stats = dict(self.stats, u_mean=ds.stats["act_mean"], u_std=ds.stats["act_std"])
        self.model.set_normalization(self.stats)

    def loss(self, model, td):  # type: ignore[override]
        return model.loss(dataclasses.replace(dynamics_batch(td, "bnn"), u=td["action"].float()))

    def _metrics(self, model, td):  # type: ignore[override]
        return {"val_loss": float(self.loss(model, td))}


ds = OfflineDataset.from_archive(ARCHIVE)
win = true_windows(ds, max(HORIZONS), 256)
q_std, qd_std = state_scales(ds)
sc = obs_scales(ds)
win_a = dict(win, u=win["action"])
rows = []
for seed in (0, 1, 2):
    torch.manual_seed(seed)
    task = ActionInputTask(ds)
    torch.manual_seed(seed * 1000)
    Trainer(task, ds, TrainConfig(steps=1500, batch_size=256, eval_every=1500, seed=seed)).run(1500, progress=False)
    for r in kstep_errors(task.model.eval(), "bnn", win_a, HORIZONS, q_std, qd_std, sc):
        rows.append({"seed": seed, **r})
out = {"variant": "bnn fed actions (1500 steps)", "rows": rows,
       "summary": {f"k{k}": {m: _mean_std([r[m] for r in rows if r["k"] == k])
                             for m in ("state_err", "obs_err", "joint_rmse", "base_pos_err", "diverged")}
                   for k in HORIZONS}}
print(json.dumps(out, indent=1, default=float))
