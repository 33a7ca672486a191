"""Which part of learned MPPI is short? Candidate ranking against MuJoCo, and the model's open-loop error.

On the paired kicked states of ``loco eval-push`` (trial i: the expert walks, then the kick; seeds as in
eval-push), one candidate set per state (π_θ's noiseless MuJoCo rollout of H steps + Gaussian noise of
std ``--sigma``, clipped, plus hold-targets and nominal stance) is scored by

* ``oracle``: MuJoCo, the expert rolled out N steps as the terminal value (``oracle-rollout``), fall-aware;
* ``learned_V``: the learned model with r_θ and V_θ(s_H) (the ``realtime`` preset's objective);
* ``model_rollout``: the learned model, π_θ N more steps in it with r_θ, V_θ at the end (``learned_value``);
* ``mujoco_heads``: MuJoCo dynamics (:class:`planners.mujoco_model.MujocoDynamics`) with r_θ, π_θ N steps and
  V_θ: the same objective with a perfect model, so the gap to ``oracle`` is the heads' and the gap to
  ``model_rollout`` the dynamics model's;
* ``model_tracking``: the learned model with the closed-form tracking reward and π_θ N steps, no V_θ.

Each is ranked fall-aware (:func:`planners.mppi.objective_scores`); the Spearman ρ of each against ``oracle``
per state, and the oracle-regret of each one's top pick (oracle score of the best minus of the pick, in
units of the oracle's spread), are averaged over states. The model's open-loop error along π_θ's MuJoCo
rollout (H + N steps, same actions) is reported at k = 1, 10, 25 for base height, roll/pitch and base
linear velocity.

    python docs/results/p22/ranking.py --checkpoints /work/shared_runs/p22/ckpt --variant bnn --states 16 \
        --out docs/results/p22/ranking.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from planners.adapters import DreamerPolicy, DreamerReward, DreamerValue, ExpertAdapter
from planners.components import ObsLayout, TrackingReward
from planners.controller import Controller, expert_reward_scales, true_canonical
from planners.loading import LocalSource, load_components
from planners.mppi import MPPIConfig, discounted_returns, objective_scores
from planners.mujoco_model import MujocoDynamics
from planners.oracle import MujocoWorld, OracleRoot
from planners.push_eval import PushEvalConfig, trial_env, trial_rng, walk_to_kick
from planners.world import LearnedWorld, Root, input_kind_of


def scores(r, gamma: float) -> torch.Tensor:
    return objective_scores(discounted_returns(r.rewards, r.terminal_value, gamma), r.fall_step, r.window)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoints", type=Path, required=True)
    ap.add_argument("--variant", default="bnn")
    ap.add_argument("--states", type=int, default=16)
    ap.add_argument("--horizon", type=int, default=3)
    ap.add_argument("--value-steps", type=int, default=25)
    ap.add_argument("--candidates", type=int, default=24)
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--kick", type=float, default=0.8)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = PushEvalConfig(checkpoints=args.checkpoints, kicks=(args.kick,))
    comps = load_components(args.variant, LocalSource(args.checkpoints), want_estimator=False)
    assert comps.dreamer is not None and comps.expert is not None
    gamma, h, n = 0.99, args.horizon, args.value_steps
    mppi = MPPIConfig.preset("realtime")
    names = ["learned_V", "model_rollout", "mujoco_heads", "model_tracking"]
    rho: dict[str, list[float]] = {k: [] for k in names}
    regret: dict[str, list[float]] = {k: [] for k in names}
    err: dict[str, dict[int, list[float]]] = {k: {1: [], 10: [], 25: []} for k in ("height", "roll_pitch", "lin_vel")}
    fall_share: list[float] = []
    gen = torch.Generator().manual_seed(0)
    for i in range(args.states):
        env = trial_env(cfg, i, comps)
        expert = Controller("expert", comps, mppi, env)
        k = walk_to_kick(env, expert, expert, cfg, args.kick, trial_rng(cfg, i, args.kick))
        if k.fell_before:
            continue
        layout = ObsLayout(env.cfg.obs, env.ctrl_dt)
        pi, ex = DreamerPolicy(comps.dreamer), ExpertAdapter(comps.expert)
        reward = TrackingReward(scales=expert_reward_scales(comps), ctrl_dt=env.ctrl_dt)
        o_root = OracleRoot.capture(env.models[0], env.datas[0], k.command, env.action[0], float(env.phase[0]))
        q, qd, _ = true_canonical(env.qpos[0], env.qvel[0])
        l_root = Root.from_numpy(q, qd, k.command, env.action[0], expert.err_hist, expert.vel_hist,
                                 float(env.phase[0]))
        oracle = MujocoWorld(env.models[0], env.substeps, reward=reward, policy=pi, layout=layout,
                             value_policy=ex, value_steps=n, gamma=gamma)
        plain = MujocoWorld(env.models[0], env.substeps, reward=reward, policy=pi, layout=layout)
        base = plain.policy_rollout(o_root, 1, h + n, 0.0, gen)
        assert base is not None
        noise = torch.randn(args.candidates - 2, h, 12, generator=gen) * args.sigma
        cand = torch.cat([base.actions[:, :h], (base.actions[:, :h] + noise).clamp(-4, 4),
                          torch.zeros(1, h, 12)], 0)
        cand[-1] = 0.0
        cand = torch.cat([cand, torch.as_tensor(env.action[0], dtype=torch.float32).expand(1, h, 12)], 0)
        kind = input_kind_of(args.variant)  # action-fed variants take the action, as the planner feeds them
        heads = dict(actuator=comps.actuator, reward=DreamerReward(comps.dreamer), policy=pi, layout=layout,
                     gamma=gamma, input_kind=kind)
        worlds = {
            "learned_V": LearnedWorld(comps.dynamics, value=DreamerValue(comps.dreamer), **heads),
            "model_rollout": LearnedWorld(comps.dynamics, value=DreamerValue(comps.dreamer),
                                          bootstrap="policy_value", bootstrap_steps=n, **heads),
            "mujoco_heads": LearnedWorld(MujocoDynamics(env.models[0], env.substeps),
                                         value=DreamerValue(comps.dreamer),
                                         bootstrap="policy_value", bootstrap_steps=n,
                                         **{**heads, "actuator": None, "input_kind": "action"}),
            "model_tracking": LearnedWorld(comps.dynamics, actuator=comps.actuator, reward=reward, policy=pi,
                                           layout=layout, bootstrap="policy", bootstrap_steps=n, gamma=gamma,
                                           input_kind=kind),
        }
        truth = oracle.rollout(o_root, cand)
        s_o = scores(truth, gamma)
        fall_share.append(float((truth.fall_step < truth.window).float().mean()))
        spread = float(s_o.std()) or 1.0
        for name, world in worlds.items():
            s = scores(world.rollout(l_root, cand), gamma)
            rho[name].append(float(spearmanr(s.numpy(), s_o.numpy()).statistic))
            regret[name].append(float((s_o.max() - s_o[int(s.argmax())]) / spread))
        # open-loop model error along π_θ's MuJoCo rollout (the same actions)
        pred = worlds["learned_V"].rollout(l_root, base.actions)
        true_s, pred_s = base.states[0], pred.states[0]  # (h + n, 36): q (18), qd (18)
        for kk in (k_ for k_ in (1, 10, 25) if k_ <= true_s.shape[0]):
            j = kk - 1
            err["height"][kk].append(float(abs(pred_s[j, 2] - true_s[j, 2])))
            err["roll_pitch"][kk].append(float((pred_s[j, 3:5] - true_s[j, 3:5]).norm()))
            err["lin_vel"][kk].append(float((pred_s[j, 18:21] - true_s[j, 18:21]).norm()))
        oracle.close()
        plain.close()
        print(i, {k: round(v[-1], 3) for k, v in rho.items()}, flush=True)
    out = {
        "variant": args.variant, "states": len(rho["learned_V"]), "horizon": h, "value_steps": n,
        "candidates": args.candidates, "sigma": args.sigma, "kick": args.kick,
        "oracle_fall_share": float(np.mean(fall_share)),
        "spearman_rho_vs_oracle": {k: {"mean": float(np.nanmean(v)), "std": float(np.nanstd(v))}
                                   for k, v in rho.items()},
        "top_pick_regret": {k: {"mean": float(np.mean(v)), "std": float(np.std(v))} for k, v in regret.items()},
        "open_loop_error": {q: {str(kk): float(np.mean(v)) for kk, v in d.items() if v} for q, d in err.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
