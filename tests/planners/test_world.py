"""The learned world: rollout shapes, the actuator history carried in the rollout, torch maths."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import Tensor

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv, quat_rotate_inverse
from pipeline.sim.state import q_to_qpos, qd_to_qvel
from planners.components import TrackingReward, body_velocities
from planners.controller import Controller
from planners.loading import Components, random_dynamics, random_heads
from planners.mppi import MPPIConfig
from planners.world import LearnedWorld, Root

rng = np.random.default_rng(0)


def standing() -> tuple[np.ndarray, np.ndarray]:
    q = np.zeros(18)
    q[2] = 0.27
    q[6:] = go1.NOMINAL_JOINTS
    return q, np.zeros(18)


class Frozen:
    """Stand-in dynamics that keep the state: joint errors are then known by hand."""

    n_q, n_u = 18, 12

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        return q, qd


class SpyActuator:
    def __init__(self) -> None:
        self.calls: list[tuple[Tensor, Tensor]] = []

    def __call__(self, pos_err: Tensor, vel: Tensor) -> Tensor:
        self.calls.append((pos_err.clone(), vel.clone()))
        return torch.zeros(pos_err.shape[0], 12)


@pytest.mark.parametrize("variant", ["lnn_fd", "bnn", "lnn_com"])
def test_rollout_shapes_with_untrained_models(variant: str) -> None:
    heads = random_heads()
    world = LearnedWorld(random_dynamics(variant), actuator=heads["actuator"],
                         input_kind="com_context" if variant == "lnn_com" else "torque")
    q, qd = standing()
    out = world.rollout(Root.from_numpy(q, qd, [0.5, 0, 0]), torch.zeros(5, 3, 12))
    assert out.rewards.shape == (5, 3) and out.terminal_value.shape == (5,)
    assert out.base_xyz.shape == (5, 4, 3) and out.states.shape == (5, 3, 36)
    assert torch.isfinite(out.rewards).all()
    np.testing.assert_allclose(out.base_xyz[:, 0].numpy(), np.broadcast_to(q[:3], (5, 3)), atol=1e-6)


def test_actuator_history_is_carried_through_the_rollout() -> None:
    spy = SpyActuator()
    world = LearnedWorld(Frozen(), actuator=spy)
    q, qd = standing()
    qd[6:] = 0.5
    past_err, past_vel = rng.normal(size=(2, 12)), rng.normal(size=(2, 12))
    root = Root.from_numpy(q, qd, [0, 0, 0], err_hist=past_err, vel_hist=past_vel)
    actions = torch.tensor([[[1.0] * 12, [2.0] * 12]])  # (1, 2, 12): targets nominal + 0.25, + 0.5
    world.rollout(root, actions)
    (e0, v0), (e1, v1) = spy.calls
    err_now0, err_now1 = np.full(12, 0.25), np.full(12, 0.5)  # target − joints, joints frozen at nominal
    np.testing.assert_allclose(e0[0].numpy(), np.stack([err_now0, past_err[0], past_err[1]]), atol=1e-6)
    np.testing.assert_allclose(e1[0].numpy(), np.stack([err_now1, err_now0, past_err[0]]), atol=1e-6)
    np.testing.assert_allclose(v0[0].numpy(), np.stack([qd[6:], past_vel[0], past_vel[1]]), atol=1e-6)
    np.testing.assert_allclose(v1[0].numpy(), np.stack([qd[6:], qd[6:], past_vel[0]]), atol=1e-6)


def test_fresh_history_repeats_the_first_step() -> None:
    spy = SpyActuator()
    q, qd = standing()
    LearnedWorld(Frozen(), actuator=spy).rollout(Root.from_numpy(q, qd, [0, 0, 0]), torch.ones(1, 1, 12))
    e0 = spy.calls[0][0][0].numpy()
    np.testing.assert_allclose(e0, np.full((3, 12), 0.25), atol=1e-6)


def test_controller_keeps_the_real_actuator_history() -> None:
    env = Go1BatchEnv(EnvConfig(num_envs=1))
    env.reset()
    ctrl = Controller("lnn_fd", Components(dynamics=random_dynamics("lnn_fd")), MPPIConfig.preset("test"), env,
                      privileged=True)
    qpos, qvel = env.qpos[0].copy(), env.qvel[0].copy()
    a1, a2 = np.full(12, 0.4), np.full(12, -0.4)
    ctrl.observe(qpos, qvel, a1)
    err1 = go1.NOMINAL_JOINTS + 0.1 - qpos[7:]
    np.testing.assert_allclose(ctrl.err_hist, [err1, err1])
    ctrl.observe(qpos, qvel, a2)
    np.testing.assert_allclose(ctrl.err_hist, [go1.NOMINAL_JOINTS - 0.1 - qpos[7:], err1])
    np.testing.assert_allclose(ctrl.vel_hist, [qvel[6:], qvel[6:]])
    ctrl.reset()
    assert ctrl.err_hist is None


def test_body_velocities_match_mujoco_conventions() -> None:
    q, qd = rng.normal(size=18) * 0.3, rng.normal(size=18)
    qpos, qvel = q_to_qpos(q), qd_to_qvel(q, qd)
    v, w, g = body_velocities(torch.as_tensor(q)[None], torch.as_tensor(qd)[None])
    quat = qpos[None, 3:7]
    np.testing.assert_allclose(v[0].numpy(), quat_rotate_inverse(quat, qvel[None, :3])[0], atol=1e-9)
    np.testing.assert_allclose(w[0].numpy(), qvel[3:6], atol=1e-9)  # MuJoCo's body angular velocity
    np.testing.assert_allclose(g[0].numpy(), quat_rotate_inverse(quat, np.array([[0, 0, -1.0]]))[0], atol=1e-9)


def test_tracking_reward_at_perfect_tracking_by_hand() -> None:
    q, qd = standing()
    qd[0], qd[5] = 0.5, 0.3  # forward 0.5 m/s, yaw rate 0.3: exactly the command
    r = TrackingReward().of_state(torch.as_tensor(q)[None], torch.as_tensor(qd)[None],
                                  torch.tensor([[0.5, 0.0, 0.3]], dtype=torch.float64))
    assert float(r) == pytest.approx((1.5 + 0.75) * 0.02)


def test_reward_head_is_called_on_its_training_pairs() -> None:
    """r_θ is trained on (s_t, a_t, prev_action_t, phase_t) -> r_{t+1}; the world must call it with the
    same inputs: on a real env transition, the world's first-step reward equals the training call."""
    from learners.heads import DreamerConfig, DreamerHeads, obs_context
    from pipeline.sim.config import ObsConfig
    from pipeline.sim.frames import canonicalize
    from planners.adapters import DreamerReward
    from planners.components import ObsLayout

    torch.manual_seed(0)
    obs_cfg = ObsConfig(base_ang_vel=True, gait_phase=True)
    heads = DreamerHeads(DreamerConfig(n_obs=obs_cfg.dim, hidden=(16,), context=True)).eval()
    env = Go1BatchEnv(EnvConfig(num_envs=1, obs=obs_cfg, seed=2))
    env.reset()
    for _ in range(7):  # a few steps in: a non-zero previous action and clock
        env.step(rng.normal(size=(1, 12)) * 0.3)
    action = rng.normal(size=(1, 12)) * 0.3
    phase = float(env.phase[0])
    out = env.step(action)
    c = canonicalize(out.qpos, out.qvel, out.next_qpos, out.next_qvel)
    q, qd = torch.as_tensor(c.q, dtype=torch.float32), torch.as_tensor(c.qd, dtype=torch.float32)
    obs = torch.as_tensor(out.obs, dtype=torch.float32)
    prev, ph = obs_context(obs)  # the training path reads the context from the observation
    assert ph.item() == pytest.approx(phase, abs=1e-5)
    a = torch.as_tensor(action, dtype=torch.float32)
    command = torch.as_tensor(out.command, dtype=torch.float32)
    trained = heads.reward(q, qd, a, command, prev, ph)  # exactly DreamerHeads.losses' call
    world = LearnedWorld(random_dynamics("lnn_fd"), reward=DreamerReward(heads), layout=ObsLayout(obs_cfg))
    root = Root.from_numpy(c.q[0], c.qd[0], out.command[0], prev[0].numpy(), phase=phase)
    planned = world.rollout(root, a[None])
    torch.testing.assert_close(planned.rewards[0, 0], trained[0], atol=1e-5, rtol=1e-5)
    # the old call, on the predicted successor state without the context, is a different input
    with pytest.raises(ValueError, match="context"):
        heads.reward(q, qd, a, command)


def test_policy_bootstrap_adds_the_policy_tail() -> None:
    from pipeline.sim.config import ObsConfig
    from planners.adapters import TrotPolicy
    from planners.components import ObsLayout

    layout = ObsLayout(ObsConfig(gait_phase=True))
    q, qd = standing()
    root = Root.from_numpy(q, qd, [0.5, 0, 0])
    actions = torch.zeros(3, 2, 12)
    base = LearnedWorld(Frozen(), policy=TrotPolicy(), layout=layout).rollout(root, actions)
    boot = LearnedWorld(Frozen(), policy=TrotPolicy(), layout=layout, bootstrap="policy", bootstrap_steps=4)
    out = boot.rollout(root, actions)
    torch.testing.assert_close(out.rewards, base.rewards)
    # the state is frozen, so the tail is 4 discounted copies of the tracking reward of the state
    r = float(base.rewards[0, -1])
    assert float(out.terminal_value[0]) == pytest.approx(r * sum(0.99**j for j in range(4)), rel=1e-5)
    with pytest.raises(ValueError, match="bootstrap"):
        LearnedWorld(Frozen(), bootstrap="policy", bootstrap_steps=3)
