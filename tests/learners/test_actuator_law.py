"""The torch PD actuator law against MuJoCo: the simulator's ``actuator_force`` at every 5 ms physics
step of a real Go1 rollout, and the MJCF's passive joint forces (damping, friction loss) in the known law."""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from learners.models.actuator_law import FRICTION_VEL, PDActuatorLaw, mjcf_joint_passive
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv
from pipeline.sim.scene import build_model


def test_pd_law_equals_mujoco_actuator_force_per_substep() -> None:
    env = Go1BatchEnv(EnvConfig(num_envs=1, seed=3))
    env.reset()
    law = PDActuatorLaw(passive=False).double()
    m, d = env.models[0], env.datas[0]
    rng = np.random.default_rng(0)
    worst, checked = 0.0, 0
    for _ in range(40):  # large random actions: the ctrl and torque clips are both exercised
        a = rng.normal(0.0, 4.0, 12)
        a[:2] = (12.0, -12.0)  # beyond the action clip
        d.ctrl[:] = env.action_to_target(a[None])[0]
        target = law.target(torch.as_tensor(a))
        assert np.allclose(target.numpy(), d.ctrl), "target differs from the sim's ctrl"
        for _sub in range(env.substeps):
            q_j, qd_j = torch.as_tensor(d.qpos[7:].copy()), torch.as_tensor(d.qvel[6:].copy())
            mujoco.mj_step(m, d)  # actuator_force is computed at the step's start state
            tau = law.torque(target, q_j, qd_j).numpy()
            worst = max(worst, float(np.abs(tau - d.actuator_force).max()))
            checked += 1
    assert checked == 40 * env.substeps
    assert worst < 1e-9, f"PD law off MuJoCo's actuator_force by {worst} N m"


def test_known_law_includes_mjcf_damping_and_friction() -> None:
    m = build_model()
    damping, friction = mjcf_joint_passive()
    assert np.allclose(damping, m.dof_damping[6:]) and np.allclose(friction, m.dof_frictionloss[6:])
    assert min(damping) > 0 and min(friction) > 0  # the Go1 MJCF has both: the known part is not empty
    law = PDActuatorLaw(passive=True).double()
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)
    d.qpos[2] = 0.3
    d.qvel[6:] = np.linspace(-3, 3, 12)
    mujoco.mj_forward(m, d)
    qd_j = torch.as_tensor(d.qvel[6:].copy())
    passive = law.passive_force(qd_j).numpy()
    # the damping part is MuJoCo's passive force (the MJCF has no joint springs); the rest the smoothed friction
    assert np.allclose(passive + np.asarray(friction) * np.tanh(d.qvel[6:] / FRICTION_VEL), d.qfrc_passive[6:])
    action = torch.zeros(12, dtype=torch.float64)
    q_j = torch.as_tensor(d.qpos[7:].copy())
    total = law.joint_force(action, q_j, qd_j)
    assert torch.allclose(total, law.torque(law.target(action), q_j, qd_j) + law.passive_force(qd_j))
