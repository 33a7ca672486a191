"""MuJoCo behind the learned world's :class:`planners.components.DynamicsStep` interface.

:class:`MujocoDynamics` steps canonical states ``(q, qd)`` (heading frame, (S, 18) each) one control
period with the action as input (``LearnedWorld(input_kind="action")``), by writing them into MuJoCo
(``q_to_qpos`` / ``qd_to_qvel``; the floor is flat, so the heading frame's origin is as good as the
world's) and holding the action's joint targets for ``substeps`` physics steps. Two uses:

* the check that ``model-rollout`` (π rolled out N steps in "the model") with MuJoCo as the model equals
  the oracle's ``oracle-rollout`` terminal value (``tests/planners/test_terminal_value.py``);
* a *perfect-dynamics* learned world: MuJoCo dynamics with the learned reward and value, which
  separates the model's error from the heads' (what part of learned MPPI is short).
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout
from torch import Tensor

from pipeline.sim import go1_constants as go1
from pipeline.sim.state import mujoco_to_generalized, q_to_qpos, qd_to_qvel

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


class MujocoDynamics:
    """``step(q, qd, action) -> (q', qd')`` in MuJoCo, batched over S (one ``mujoco.rollout`` call).

    Args:
        model: the env's model (PD position actuators; ``ctrl`` = joint targets).
        substeps: physics steps per control step.
        nthread: threads of ``mujoco.rollout``.
    """

    n_q = 18
    n_u = go1.NUM_JOINTS

    def __init__(self, model: mujoco.MjModel, substeps: int, nthread: int = 1) -> None:
        self.model, self.substeps = model, substeps
        self.nthread = max(1, nthread)
        self.datas = [mujoco.MjData(model) for _ in range(self.nthread)]
        self.runner = mj_rollout.Rollout(nthread=self.nthread)
        self.nstate = mujoco.mj_stateSize(model, STATE_SPEC)

    def close(self) -> None:
        """Stop the rollout thread pool."""
        self.runner.close()

    def state_of(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Canonical q, qd (S, 18) -> MuJoCo full physics states (S, nstate) (time 0, no actuator state)."""
        nq, nv = self.model.nq, self.model.nv
        state = np.zeros((q.shape[0], self.nstate))
        state[:, 1 : 1 + nq] = q_to_qpos(q)
        state[:, 1 + nq : 1 + nq + nv] = qd_to_qvel(q, qd)
        return state

    @torch.no_grad()
    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """q, qd: (S, 18) canonical; u: (S, 12) actions -> (q', qd') (S, 18), float like ``q``."""
        qn, qdn = q.double().numpy(), qd.double().numpy()
        a = np.clip(u.double().numpy(), -go1.ACTION_CLIP, go1.ACTION_CLIP)
        targets = np.clip(go1.NOMINAL_JOINTS + go1.ACTION_SCALE * a, go1.JOINT_LOWER, go1.JOINT_UPPER)
        control = np.repeat(targets[:, None], self.substeps, axis=1)  # (S, substeps, 12)
        out, _ = self.runner.rollout(self.model, self.datas, self.state_of(qn, qdn), control)
        nq, nv = self.model.nq, self.model.nv
        last = out[:, -1]
        q2, qd2 = mujoco_to_generalized(last[:, 1 : 1 + nq], last[:, 1 + nq : 1 + nq + nv])
        return torch.as_tensor(q2, dtype=q.dtype), torch.as_tensor(qd2, dtype=qd.dtype)
