"""Do the dreamers rank the planner's candidates as MuJoCo does? Old vs retrained V_θ, same candidates.

Usage (repository root, ``PYTHONPATH=$PWD``)::

    python docs/results/p15p/ranking.py --checkpoints /work/shared_runs/p15/ckpt2 \
        --dreamer old=/work/shared_runs/p15/ckpt2/dreamer --dreamer retrained=/work/shared_runs/p15p/ckptR/dreamer \
        --trials 6 --out docs/results/p15p/ranking.json

The bnn realtime planner with the *old* dreamer walks at 0.5 m/s and gets a sideways kick of
``--kick`` m/s at a random gait phase (as ``loco eval-push``). Every ``--every`` steps during the
1.5 s after the kick, ``--candidates`` action sequences of the planner's horizon H are drawn around
π_θ's rollout in the bnn model (π_θ + Gaussian noise of ``--noise``, row 0 noiseless). Each is scored
(a) by every dreamer: the learned world's Σ γ^k r_θ + γ^H V_θ over the same bnn rollout, and (b) by
MuJoCo from the true state: the H actions, then π_θ closed loop for ``--tail`` more steps, with the
expert's tracking reward and the env's fall test (−0.2 once, 0 after), Σ γ^k r over H + tail. Per
decision, Spearman ρ between (a) and (b) (and between (a) without the γ^H V_θ term and (b)); the JSON
has ρ per decision and its mean ± std per dreamer, how often each dreamer's best candidate is in
MuJoCo's top quarter, and the share of |γ^H V_θ| in |learned return|.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from learners.store import load_checkpoint
from pipeline.sim.config import COMMAND_SLICE, CommandConfig, EnvConfig
from pipeline.sim.env import Go1BatchEnv
from planners.adapters import DreamerReward, DreamerValue
from planners.components import TrackingReward, noisy_policy_actions
from planners.controller import Controller, expert_reward_scales, obs_config_for
from planners.loading import LocalSource, load_components
from planners.mppi import MPPIConfig, discounted_returns
from planners.oracle import MujocoWorld, OracleRoot
from planners.world import LearnedWorld, Root


def mujoco_returns(world: MujocoWorld, root: OracleRoot, actions: torch.Tensor, tail: int, gamma: float) -> np.ndarray:
    """Σ γ^k r over the H candidate actions (S, H, 12) then ``tail`` closed-loop π_θ steps, in MuJoCo. (S,)."""
    acts = actions.double().numpy()
    s = acts.shape[0]
    states, trunk = world._simulate(np.repeat(root.state[None], s, axis=0), acts)
    all_acts, all_states, all_trunk = [acts], [states], [trunk]
    cur = states[:, -1]
    prev = actions[:, -1].float()
    command = torch.as_tensor(root.command, dtype=torch.float32).expand(s, 3)
    phase = torch.full((s,), (root.phase + acts.shape[1] * world.layout.ctrl_dt / world.layout.obs.gait_period_s) % 1.0)
    gen = torch.Generator().manual_seed(0)
    for _ in range(tail):
        q, qd = world._canonical(root, cur)
        assert world.policy is not None
        a = noisy_policy_actions(world.policy, world.layout.build(q, qd, prev, command, phase), 0.0, gen, (-4.0, 4.0))
        nxt, force = world._simulate(cur, a.double().numpy()[:, None])
        cur = nxt[:, 0]
        all_acts.append(a.double().numpy()[:, None])
        all_states.append(nxt)
        all_trunk.append(force)
        prev, phase = a, world.layout.advance_phase(phase)
    r = world._score(root, np.concatenate(all_acts, 1), np.concatenate(all_states, 1), np.concatenate(all_trunk, 1))
    return discounted_returns(r.rewards.double(), torch.zeros(s, dtype=torch.float64), gamma).numpy()


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoints", type=Path, required=True)
    ap.add_argument("--dreamer", action="append", required=True, help="NAME=CHECKPOINT_DIR (the first drives)")
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--kick", type=float, default=0.8)
    ap.add_argument("--every", type=int, default=5)
    ap.add_argument("--candidates", type=int, default=48)
    ap.add_argument("--noise", type=float, default=0.3)
    ap.add_argument("--tail", type=int, default=47)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(1)
    comps = load_components("bnn", LocalSource(a.checkpoints))
    dreamers = {}
    for spec in a.dreamer:
        name, path = spec.split("=", 1)
        dreamers[name] = load_checkpoint(Path(path)).build().eval()
    first = next(iter(dreamers))
    comps.dreamer = dreamers[first]
    mppi = MPPIConfig.preset("realtime", seed=a.seed)
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=a.seed, episode_s=4.0, obs=obs_config_for(comps),
                                commands=CommandConfig(resample_s=1e12, zero_prob=0.0)))
    ctrl = Controller("bnn", comps, mppi, env)
    worlds = {n: LearnedWorld(comps.dynamics, actuator=comps.actuator, reward=DreamerReward(d),  # type: ignore[arg-type]
                              value=DreamerValue(d), policy=ctrl.policy, layout=ctrl.layout, gamma=mppi.gamma)
              for n, d in dreamers.items()}
    oracle = MujocoWorld(env.models[0], env.substeps, policy=ctrl.policy, layout=ctrl.layout,
                         reward=TrackingReward(scales=expert_reward_scales(comps), ctrl_dt=env.ctrl_dt),
                         max_tilt=env.cfg.max_tilt, min_height=env.cfg.min_height)
    rng = np.random.default_rng(a.seed)
    gen = torch.Generator().manual_seed(a.seed)
    cmd = np.array([0.5, 0.0, 0.0])
    decisions = []
    for trial in range(a.trials):
        env.reset()
        ctrl.reset()
        before = round((1.0 + rng.uniform(0.0, env.cfg.obs.gait_period_s)) / env.ctrl_dt)
        after = round(1.5 / env.ctrl_dt)
        for k in range(before + after):
            if k == before:
                quat = env.qpos[0, 3:7]
                yaw = float(np.arctan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]),
                                       1 - 2 * (quat[2] ** 2 + quat[3] ** 2)))
                side = rng.choice([-1.0, 1.0])
                env.kick(np.array([0]), (a.kick * side * np.array([-np.sin(yaw), np.cos(yaw), 0.0]))[None])
            env.set_commands(cmd)
            env.obs[:, COMMAND_SLICE] = cmd
            if k >= before and (k - before) % a.every == 0:
                assert ctrl.estimator is not None
                q, qd = ctrl.estimator(env.obs[0])
                root = Root.from_numpy(q, qd, env.command[0], env.action[0], ctrl.err_hist, ctrl.vel_hist,
                                       float(env.phase[0]))
                base = worlds[first].policy_rollout(root, a.candidates, mppi.horizon, a.noise, gen)
                assert base is not None
                actions = base.actions
                true = mujoco_returns(oracle, OracleRoot.capture(env.models[0], env.datas[0], env.command[0],
                                                                 env.action[0], float(env.phase[0])),
                                      actions, a.tail, mppi.gamma)
                row = {"trial": trial, "step_after_kick": k - before}
                top = set(np.argsort(-true)[: max(1, len(true) // 4)].tolist())
                for name, world in worlds.items():
                    r = world.rollout(root, actions)
                    learned = discounted_returns(r.rewards.double(), r.terminal_value.double(), mppi.gamma).numpy()
                    row[f"rho_{name}"] = float(spearmanr(learned, true).statistic)
                    row[f"top_{name}"] = int(int(np.argmax(learned)) in top)
                    no_value = discounted_returns(r.rewards.double(), torch.zeros(len(true), dtype=torch.float64),
                                                  mppi.gamma).numpy()
                    row[f"rho_{name}_rewards_only"] = float(spearmanr(no_value, true).statistic)
                    row[f"value_share_{name}"] = float(np.mean(np.abs(mppi.gamma ** mppi.horizon
                                                                      * r.terminal_value.double().numpy())
                                                               / np.maximum(np.abs(learned), 1e-9)))
                row["true_range"] = float(true.max() - true.min())
                decisions.append(row)
                print(json.dumps(row), flush=True)
            info = ctrl.act()
            qpos0, qvel0 = env.qpos[0].copy(), env.qvel[0].copy()
            out = env.step(info.action[None])
            ctrl.observe(qpos0, qvel0, info.action)
            if out.terminated[0]:
                break
    oracle.close()
    summary = {"decisions": len(decisions), "kick": a.kick, "candidates": a.candidates, "noise": a.noise,
               "tail": a.tail, "trials": a.trials}
    for name in dreamers:
        rho = np.array([d[f"rho_{name}"] for d in decisions])
        rho_r = np.array([d[f"rho_{name}_rewards_only"] for d in decisions])
        summary[name] = {"rho_mean": float(np.nanmean(rho)), "rho_std": float(np.nanstd(rho)),
                         "rho_rewards_only_mean": float(np.nanmean(rho_r)),
                         "rho_rewards_only_std": float(np.nanstd(rho_r)),
                         "best_in_true_top_quarter": float(np.mean([d[f"top_{name}"] for d in decisions])),
                         "value_share_mean": float(np.mean([d[f"value_share_{name}"] for d in decisions]))}
    print(json.dumps(summary))
    if a.out is not None:
        tmp = a.out.with_name(f".{a.out.name}.tmp")
        tmp.write_text(json.dumps({"summary": summary, "decisions": decisions}, indent=1))
        tmp.replace(a.out)


if __name__ == "__main__":
    main()
