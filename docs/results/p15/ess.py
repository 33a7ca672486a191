"""Effective sample size of MPPI's elite weights: the old raw exp(τ (R − max R)) vs the scale-free scores.

Runs the realtime preset over ``variant`` for 60 closed-loop steps (true state) and, at each step,
scores one fresh candidate set (16 π_θ rollouts + 32 samples around π_θ's rollout with its spread)
both ways. Usage: ``python docs/results/p15/ess.py [variant] [checkpoint root]``; prints one JSON line.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from planners.controller import Controller, obs_config_for, true_canonical
from planners.loading import LocalSource, load_components
from planners.mppi import MPPIConfig, discounted_returns, elite_scores
from planners.world import Root


def main() -> None:
    torch.set_num_threads(1)
    variant = sys.argv[1] if len(sys.argv) > 1 else "lnn_fd"
    root_dir = Path(sys.argv[2] if len(sys.argv) > 2 else "/work/shared_runs/p15/ckpt2")
    comps = load_components(variant, LocalSource(root_dir), want_estimator=False)
    cfg = MPPIConfig.preset("realtime")
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=0, obs=obs_config_for(comps),
                                commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
    ctrl = Controller(variant, comps, cfg, env, privileged=True)
    env.reset()
    cmd = np.array([0.5, 0.0, 0.0])
    ess_old, ess_new, spread = [], [], []
    bounds = (cfg.action_low, cfg.action_high)
    for k in range(60):
        env.set_commands(cmd)
        env.obs[:, COMMAND_SLICE] = cmd
        q, qd, _ = true_canonical(env.qpos[0], env.qvel[0])
        root = Root.from_numpy(q, qd, cmd, env.action[0], ctrl.err_hist, ctrl.vel_hist, float(env.phase[0]))
        g = torch.Generator().manual_seed(k)
        pi = ctrl.world.policy_rollout(root, 16, cfg.horizon, cfg.policy_noise, g, bounds)
        noise = torch.randn(32, cfg.horizon, 12, generator=g)
        rnd = ctrl.world.rollout(root, (pi.actions[0] + pi.actions.std(0) * noise).clamp(*bounds))
        returns = torch.cat([discounted_returns(r.rewards, r.terminal_value, cfg.gamma) for r in (pi, rnd)])
        elite, _ = torch.topk(returns, cfg.elites)
        w_old = torch.exp(0.5 * (elite - elite.max()))
        w_old = w_old / w_old.sum()
        w_new = elite_scores(elite, 0.5)
        ess_old.append(float(1 / (w_old**2).sum()))
        ess_new.append(float(1 / (w_new**2).sum()))
        spread.append(float(elite.max() - elite.min()))
        info = ctrl.act()
        q0, v0 = env.qpos[0].copy(), env.qvel[0].copy()
        out = env.step(info.action[None])
        ctrl.observe(q0, v0, info.action)
        if out.terminated[0]:
            break
    print(json.dumps({
        "variant": variant, "elites": cfg.elites, "steps": len(ess_old),
        "ess_old_tau0.5_raw": float(np.mean(ess_old)), "ess_scale_free_tau0.5": float(np.mean(ess_new)),
        "elite_return_range_median": float(np.median(spread)),
    }))


if __name__ == "__main__":
    main()
