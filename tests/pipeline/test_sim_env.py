"""The batched Go1 environment: shapes, successor pairing, termination, seeds, the scripted gait."""

import itertools

import numpy as np
import pytest

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import CommandConfig, EnvConfig, ObsConfig, RandomizationConfig
from pipeline.sim.env import PRIVILEGED_DIM, Go1BatchEnv
from pipeline.sim.policies import RandomPolicy, ScriptedTrot, leg_ik
from pipeline.sim.state import quat_to_rpy


def rollout(cfg: EnvConfig, steps: int, policy_seed: int = 0) -> list:
    env = Go1BatchEnv(cfg)
    obs = env.reset()
    policy = RandomPolicy(cfg.num_envs, std=1.0, seed=policy_seed)
    outs = []
    for _ in range(steps):
        outs.append(env.step(policy(obs)))
        obs = env.obs
    return outs


def test_shapes_and_standing_forces() -> None:
    env = Go1BatchEnv(EnvConfig(num_envs=3, obs=ObsConfig(base_ang_vel=True)))
    obs = env.reset()
    assert obs.shape == (3, 45) and env.obs_dim == 45
    for _ in range(50):
        out = env.step(np.zeros((3, 12)))
    assert out.obs.shape == out.next_obs.shape == (3, 45)
    assert out.qpos.shape == (3, 19) and out.qacc.shape == (3, 18) and out.tau.shape == (3, 12)
    assert out.reward_terms.shape == (3, len(env.reward_terms))
    assert out.privileged.shape == (3, PRIVILEGED_DIM)
    total_mass = env.model.body_subtreemass[env.model.body("trunk").id]
    # standing still: the feet carry the robot's weight
    assert out.foot_force.reshape(3, 4, 3)[:, :, 2].sum(1) == pytest.approx(total_mass * 9.81, rel=0.05)
    assert out.foot_contact.all()
    assert np.all(np.abs(out.tau) <= go1.TORQUE_LIMITS + 1e-9)


def test_successor_pairing_holds_across_steps() -> None:
    outs = rollout(EnvConfig(num_envs=4, episode_s=0.3), 40)
    for prev, nxt in itertools.pairwise(outs):
        cont = ~prev.done
        assert np.array_equal(prev.next_qpos[cont], nxt.qpos[cont])
        assert np.array_equal(prev.episode_id[cont], nxt.episode_id[cont])
        assert np.array_equal(nxt.step[cont], prev.step[cont] + 1)
        # a finished env starts a new episode at step 0
        assert np.all(nxt.step[prev.done] == 0)
        assert np.all(nxt.episode_id[prev.done] > prev.episode_id[prev.done])
    assert any(o.truncated.any() for o in outs)


def test_torque_limits_and_pd_law() -> None:
    env = Go1BatchEnv(EnvConfig(num_envs=1))
    env.reset()
    out = env.step(np.full((1, 12), go1.ACTION_CLIP))
    assert np.all(np.abs(out.tau) <= go1.TORQUE_LIMITS + 1e-9)
    assert np.any(np.isclose(np.abs(out.tau), go1.TORQUE_LIMITS))


def test_same_seed_identical_and_other_seed_differs() -> None:
    cfg = EnvConfig(num_envs=2, seed=7, randomization=RandomizationConfig(friction=(0.5, 1.0), push_interval_s=0.5))
    a, b = rollout(cfg, 30), rollout(cfg, 30)
    for x, y in zip(a, b):
        assert np.array_equal(x.next_qpos, y.next_qpos) and np.array_equal(x.reward, y.reward)
    c = rollout(EnvConfig(num_envs=2, seed=8), 30)
    assert not np.array_equal(a[-1].next_qpos, c[-1].next_qpos)


def test_falls_terminate() -> None:
    env = Go1BatchEnv(EnvConfig(num_envs=1))
    env.reset()
    d = env.datas[0]
    d.qpos[3:7] = [np.cos(0.8), np.sin(0.8), 0, 0]  # rolled 1.6 rad
    d.qpos[2] = 0.4
    env.qpos[0] = d.qpos
    terminated = False
    for _ in range(50):
        out = env.step(np.zeros((1, 12)))
        if out.terminated[0]:
            terminated = True
            break
    assert terminated
    assert out.reward_terms[0, env.reward_terms.index("termination")] < 0


def test_randomization_changes_friction_and_mass() -> None:
    cfg = EnvConfig(num_envs=3, randomization=RandomizationConfig(friction=(0.3, 1.2), added_mass=(0.5, 1.0)))
    env = Go1BatchEnv(cfg)
    floor, trunk = env.model.geom("floor").id, env.model.body("trunk").id
    assert len({m.geom_friction[floor, 0] for m in env.models}) == 3
    assert all(m.body_mass[trunk] > env.model.body_mass[trunk] for m in env.models)
    assert env.model.body_mass[trunk] == pytest.approx(5.204)


def test_commands_resample_within_ranges() -> None:
    cfg = EnvConfig(num_envs=64, commands=CommandConfig(resample_s=0.1, zero_prob=0.0))
    env = Go1BatchEnv(cfg)
    env.reset()
    first = env.command.copy()
    for _ in range(10):
        env.step(np.zeros((64, 12)))
    assert not np.array_equal(first, env.command)
    lo = np.array([r[0] for r in (cfg.commands.vx, cfg.commands.vy, cfg.commands.wz)])
    hi = np.array([r[1] for r in (cfg.commands.vx, cfg.commands.vy, cfg.commands.wz)])
    assert np.all(env.command >= lo) and np.all(env.command <= hi)


def test_leg_ik_nominal_pose() -> None:
    joints = leg_ik(np.array(0.0), np.array(0.0), np.array(-2 * go1.THIGH_LENGTH * np.cos(0.9)))
    assert joints == pytest.approx([0.0, 0.9, -1.8], abs=1e-9)


def test_scripted_trot_walks_ten_seconds_forward() -> None:
    n = 4
    cfg = EnvConfig(num_envs=n, episode_s=30.0, commands=CommandConfig(resample_s=1e12, zero_prob=0.0))
    env = Go1BatchEnv(cfg)
    env.reset()
    env.set_commands(np.array([0.5, 0.0, 0.0]))
    obs = env._observe()
    policy = ScriptedTrot(n, env.ctrl_dt)
    start = env.qpos[:, :2].copy()
    yaw0 = quat_to_rpy(env.qpos[:, 3:7])[:, 2]
    for _ in range(500):
        out = env.step(policy(obs))
        obs = env.obs
        assert not out.terminated.any(), "scripted trot fell"
    disp = env.qpos[:, :2] - start
    forward = (disp[:, 0] * np.cos(yaw0) + disp[:, 1] * np.sin(yaw0)) / 10.0
    assert np.all(forward >= 0.2), forward


def test_pushed_steps_terminate_only_on_trunk_contact() -> None:
    """A 100 N push every step (xfrc_applied on the trunk) is not a trunk contact."""
    rand = RandomizationConfig(push_interval_s=0.02, push_force=100.0, push_duration_s=0.02)
    env = Go1BatchEnv(EnvConfig(num_envs=2, seed=3, randomization=rand))
    env.reset()
    pushed = 0
    for _ in range(35):
        out = env.step(np.zeros((2, 12)))
        pushed += int((np.linalg.norm(out.push_force, axis=1) > 1.0).sum())
        assert not out.terminated.any(), "a push ended an episode without the trunk touching the floor"
        assert (env.trunk_force <= 1.0).all()
    assert pushed >= 30  # the pushes were applied


def test_trunk_on_floor_terminates_by_contact_alone() -> None:
    """Upside down on the floor with the tilt and height tests switched off: the touch sensor ends it."""
    env = Go1BatchEnv(EnvConfig(num_envs=1, max_tilt=4.0, min_height=-1.0))
    env.reset()
    d = env.datas[0]
    d.qpos[2] = 0.15
    d.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # rolled by pi
    env.qpos[0] = d.qpos
    for _ in range(50):
        out = env.step(np.zeros((1, 12)))
        if out.terminated[0]:
            break
    assert out.terminated[0] and env.trunk_force[0] > 1.0


def test_kicks_change_the_base_velocity_without_terminating() -> None:
    rand = RandomizationConfig(push_interval_s=0.1, push_kind="kick", kick_speed=0.5)
    env = Go1BatchEnv(EnvConfig(num_envs=4, seed=1, randomization=rand))
    env.reset()
    jumps = 0
    for _ in range(40):
        out = env.step(np.zeros((4, 12)))
        jumps += int((np.linalg.norm(env.qvel[:, :2] - out.next_qvel[:, :2], axis=1) > 0.1).sum())
        assert not out.terminated.any()
    assert jumps >= 2
    env.kick(np.array([0]), np.array([[0.0, 0.7, 0.0]]))
    assert env.qvel[0, 1] > 0.6
