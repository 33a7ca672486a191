"""A batched Go1 locomotion environment: N robots in one process, numpy-vectorised task logic.

Physics runs in MuJoCo (one ``MjData`` per robot, ``substeps`` calls of ``mj_step`` per control
step); observation, reward, commands, termination and resets are computed for all robots at once.
Finished robots reset automatically; :class:`StepOutput` keeps the true successor state of every
step (``next_obs``, ``next_qpos``, ``next_qvel``) so a transition pairs with its successor exactly,
the last step of an episode included.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import EnvConfig
from pipeline.sim.reward import TERM_NAMES, RewardInputs, compute_reward
from pipeline.sim.scene import build_model, trunk_touch_address

PRIVILEGED_DIM = 3 + 3 + 12 + 4 + 1 + 3 + 12 + 1
"""Critic state: base lin vel (body), ang vel (body), foot forces, contact flags, friction,
push force, actuator torques, base height."""


TRUNK_CONTACT_N = 1.0
"""Trunk contact force (N) above which an episode terminates."""


def fall_mask(trunk_force: np.ndarray, tilt: np.ndarray, height: np.ndarray, max_tilt: float,
              min_height: float) -> np.ndarray:
    """The env's termination: trunk contact, tilt or height. Arrays of one shape -> bool of that shape.

    Args:
        trunk_force: normal force of the trunk's contacts (N), from the trunk touch sensor
            (contacts only: a push's ``xfrc_applied`` is not in it).
        tilt: angle between the trunk's z axis and the world's (rad).
        height: base height (m).
    """
    return (trunk_force > TRUNK_CONTACT_N) | (tilt > max_tilt) | (height < min_height)


def quat_rotate_inverse(quat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate world vectors into the body frame. quat (N, 4) wxyz, vec (N, 3) -> (N, 3)."""
    w, xyz = quat[:, :1], quat[:, 1:]
    t = 2.0 * np.cross(xyz, vec)
    return vec - w * t + np.cross(xyz, t)


@dataclass
class StepOutput:
    """Everything one control step produced, for N envs (numpy arrays, leading dim N).

    ``obs``/``qpos``/``qvel``/``qacc`` describe the state the action was applied in; ``next_*`` the
    state it led to (before any reset). ``qacc`` is MuJoCo's acceleration at the start state,
    ``tau`` the actuator torque averaged over the substeps.
    """

    env_id: np.ndarray  # (N,) int32
    episode_id: np.ndarray  # (N,) int64
    step: np.ndarray  # (N,) int32
    sim_time: np.ndarray  # (N,) float64
    obs: np.ndarray  # (N, obs_dim)
    action: np.ndarray  # (N, 12)
    reward: np.ndarray  # (N,)
    reward_terms: np.ndarray  # (N, K)
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool
    command: np.ndarray  # (N, 3)
    qpos: np.ndarray  # (N, 19)
    qvel: np.ndarray  # (N, 18)
    qacc: np.ndarray  # (N, 18)
    tau: np.ndarray  # (N, 12)
    foot_force: np.ndarray  # (N, 12)
    foot_contact: np.ndarray  # (N, 4) bool
    friction: np.ndarray  # (N,)
    push_force: np.ndarray  # (N, 3)
    next_obs: np.ndarray  # (N, obs_dim)
    next_qpos: np.ndarray  # (N, 19)
    next_qvel: np.ndarray  # (N, 18)
    privileged: np.ndarray  # (N, PRIVILEGED_DIM), of the next state

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


class Go1BatchEnv:
    """N Go1 robots on flat ground tracking velocity commands.

    Args:
        cfg: the task configuration; ``cfg.num_envs`` robots, seeded by ``cfg.seed``.
    """

    reward_terms = TERM_NAMES

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.num_envs = n = cfg.num_envs
        self.substeps = cfg.substeps
        self.ctrl_dt = cfg.ctrl_dt
        self.obs_dim = cfg.obs.dim
        self.rng = np.random.default_rng(cfg.seed)
        self.model = build_model(cfg.scene)
        rand = cfg.randomization
        self.friction = np.full(n, cfg.scene.floor_friction)
        self.models = [self.model] * n
        if rand.friction is not None or rand.added_mass is not None:
            self.models = [copy.deepcopy(self.model) for _ in range(n)]
            floor = self.model.geom("floor").id
            trunk = self.model.body(go1.TRUNK_BODY).id
            for i, m in enumerate(self.models):
                if rand.friction is not None:
                    self.friction[i] = self.rng.uniform(*rand.friction)
                    m.geom_friction[floor, 0] = self.friction[i]
                if rand.added_mass is not None:
                    m.body_mass[trunk] += self.rng.uniform(*rand.added_mass)
        self.datas = [mujoco.MjData(m) for m in self.models]
        # views into each MjData's buffers, fetched once (property access is the hot path's cost)
        self._views = [
            (d.ctrl, d.qacc, d.actuator_force, d.qpos, d.qvel, d.cfrc_ext, d.xfrc_applied, d.sensordata)
            for d in self.datas
        ]
        self._touch = trunk_touch_address(self.model)
        self._trunk_id = self.model.body(go1.TRUNK_BODY).id
        self._foot_ids = np.array([self.model.body(b).id for b in go1.FOOT_BODIES])
        self._home = self.model.key("home").qpos.copy()
        nb = self.model.nbody
        self.qpos = np.zeros((n, go1.NQ_MJ))
        self.qvel = np.zeros((n, go1.NV_MJ))
        self.qacc = np.zeros((n, go1.NV_MJ))
        self.tau = np.zeros((n, go1.NUM_JOINTS))
        self.cfrc = np.zeros((n, nb, 6))
        self.trunk_force = np.zeros(n)
        """Largest trunk contact force (N) over the substeps of the last control step (kept across an
        automatic reset, so it explains the step that terminated)."""
        self.command = np.zeros((n, 3))
        self.action = np.zeros((n, go1.NUM_JOINTS))
        self.prev_action = np.zeros((n, go1.NUM_JOINTS))
        self.steps = np.zeros(n, dtype=np.int32)
        self.episode_id = np.zeros(n, dtype=np.int64)
        self.air_time = np.zeros((n, 4))
        self.push = np.zeros((n, 3))
        self.push_left = np.zeros(n, dtype=np.int32)
        self.phase = np.zeros(n)
        """Gait clock in [0, 1), advanced every control step, restarted with each episode."""
        self._next_episode = 0
        self.obs = np.zeros((n, self.obs_dim))

    # ------------------------------------------------------------------ reset
    def reset(self) -> np.ndarray:
        """Reset every env; returns the observation, shape (N, obs_dim)."""
        self._reset_envs(np.arange(self.num_envs))
        self.obs = self._observe()
        return self.obs

    def _reset_envs(self, ids: np.ndarray) -> None:
        for i in ids:
            qpos = self._home.copy()
            qpos[2] = go1.SPAWN_HEIGHT
            yaw = self.rng.uniform(-np.pi, np.pi)
            qpos[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
            qpos[7:] += self.rng.uniform(-1, 1, 12) * self.cfg.init_joint_noise
            d = self.datas[i]
            mujoco.mj_resetData(self.models[i], d)
            d.qpos[:] = qpos
            d.ctrl[:] = go1.NOMINAL_JOINTS
            mujoco.mj_forward(self.models[i], d)
            self.qpos[i] = d.qpos
            self.qvel[i] = d.qvel
            self.cfrc[i] = d.cfrc_ext
        self.steps[ids] = 0
        self.phase[ids] = 0.0
        self.episode_id[ids] = self._next_episode + np.arange(len(ids))
        self._next_episode += len(ids)
        self.action[ids] = 0.0
        self.prev_action[ids] = 0.0
        self.air_time[ids] = 0.0
        self.push[ids] = 0.0
        self.push_left[ids] = 0
        self.command[ids] = self._sample_commands(len(ids))

    def _sample_commands(self, k: int) -> np.ndarray:
        c = self.cfg.commands
        cmd = np.stack(
            [self.rng.uniform(*c.vx, k), self.rng.uniform(*c.vy, k), self.rng.uniform(*c.wz, k)], axis=1
        )
        cmd[self.rng.random(k) < c.zero_prob] = 0.0
        return cmd

    def set_commands(self, command: np.ndarray) -> None:
        """Override the commands of all envs, shape (N, 3) or (3,); refreshes ``obs``."""
        self.command[:] = command
        self.obs = self._observe()

    # ------------------------------------------------------------------ observation
    def _base_frames(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, ...]:
        quat = qpos[:, 3:7]
        gravity = quat_rotate_inverse(quat, np.broadcast_to([0.0, 0.0, -1.0], (len(qpos), 3)))
        lin_body = quat_rotate_inverse(quat, qvel[:, :3])
        return gravity, lin_body, qvel[:, 3:6]

    def _observe(self) -> np.ndarray:
        gravity, lin_body, ang_body = self._base_frames(self.qpos, self.qvel)
        parts = [
            self.qpos[:, 7:] - go1.NOMINAL_JOINTS,
            self.qvel[:, 6:],
            gravity,
            self.action,
            self.command,
        ]
        if self.cfg.obs.base_ang_vel:
            parts.append(ang_body)
        if self.cfg.obs.base_lin_vel:
            parts.append(lin_body)
        if self.cfg.obs.gait_phase:
            angle = 2 * np.pi * self.phase[:, None]
            parts += [np.sin(angle), np.cos(angle)]
        return np.concatenate(parts, axis=1)

    def _foot_forces(self) -> np.ndarray:
        """Contact force on each foot in the world frame, (N, 4, 3)."""
        return self.cfrc[:, self._foot_ids, 3:6]

    def privileged_state(self) -> np.ndarray:
        """Critic input of the current state, shape (N, PRIVILEGED_DIM)."""
        _, lin_body, ang_body = self._base_frames(self.qpos, self.qvel)
        forces = self._foot_forces()
        return np.concatenate(
            [
                lin_body,
                ang_body,
                forces.reshape(self.num_envs, 12),
                (forces[:, :, 2] > 1.0).astype(np.float64),
                self.friction[:, None],
                self.push,
                self.tau,
                self.qpos[:, 2:3],
            ],
            axis=1,
        )

    # ------------------------------------------------------------------ step
    def action_to_target(self, action: np.ndarray) -> np.ndarray:
        """Commanded joint positions for actions (N, 12): nominal + scale * clip(action)."""
        a = np.clip(action, -go1.ACTION_CLIP, go1.ACTION_CLIP)
        return np.clip(go1.NOMINAL_JOINTS + go1.ACTION_SCALE * a, go1.JOINT_LOWER, go1.JOINT_UPPER)

    def _physics(self, target: np.ndarray) -> None:
        n_sub = self.substeps
        pushes = self.cfg.randomization.push_interval_s is not None
        pushing = self.push_left > 0
        tau = self.tau
        touch = self._touch
        for i, (m, d, views) in enumerate(zip(self.models, self.datas, self._views)):
            ctrl, qacc, force, qpos, qvel, cfrc, xfrc, sensor = views
            ctrl[:] = target[i]
            if pushes:
                xfrc[self._trunk_id, :3] = self.push[i] if pushing[i] else 0.0
            mujoco.mj_step(m, d)
            self.qacc[i] = qacc
            tau[i] = force
            trunk = sensor[touch]
            for _ in range(n_sub - 1):
                mujoco.mj_step(m, d)
                tau[i] += force
                trunk = max(trunk, sensor[touch])
            self.trunk_force[i] = trunk
            self.qpos[i] = qpos
            self.qvel[i] = qvel
            self.cfrc[i] = cfrc
        tau /= n_sub

    def kick(self, ids: np.ndarray, dv: np.ndarray) -> None:
        """Add ``dv`` (k, 3) (world frame, m/s) to the base linear velocity of envs ``ids`` (k,) now;
        the observation is refreshed."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        dv = np.asarray(dv, dtype=np.float64).reshape(len(ids), 3)
        for i, v in zip(ids, dv):
            d = self.datas[i]
            d.qvel[:3] += v
            mujoco.mj_forward(self.models[i], d)
            self.qvel[i] = d.qvel
        self.obs = self._observe()

    def _update_pushes(self) -> bool:
        """Advance force pushes and start new pushes; True when a kick changed a state."""
        rand = self.cfg.randomization
        self.push_left = np.maximum(self.push_left - 1, 0)
        self.push[self.push_left == 0] = 0.0
        if rand.push_interval_s is None:
            return False
        start = (self.push_left == 0) & (self.rng.random(self.num_envs) < self.ctrl_dt / rand.push_interval_s)
        k = int(start.sum())
        if not k:
            return False
        angle = self.rng.uniform(-np.pi, np.pi, k)
        direction = np.stack([np.cos(angle), np.sin(angle), np.zeros(k)], 1)
        if rand.push_kind == "kick":
            speed = self.rng.uniform(0.3, 1.0, k) * rand.kick_speed
            ids = np.flatnonzero(start)
            for i, v in zip(ids, direction * speed[:, None]):
                self.datas[i].qvel[:3] += v
                mujoco.mj_forward(self.models[i], self.datas[i])
                self.qvel[i] = self.datas[i].qvel
            return True
        magnitude = self.rng.uniform(0.3, 1.0, k) * rand.push_force
        self.push[start] = direction * magnitude[:, None]
        self.push_left[start] = max(1, round(rand.push_duration_s / self.ctrl_dt))
        return False

    def step(self, action: np.ndarray) -> StepOutput:
        """Apply actions (N, 12) for one control step; finished envs reset automatically."""
        n = self.num_envs
        action = np.asarray(action, dtype=np.float64).reshape(n, go1.NUM_JOINTS)
        obs, qpos, qvel = self.obs, self.qpos.copy(), self.qvel.copy()
        command, push = self.command.copy(), self.push.copy()
        self.prev_action = self.action
        self.action = action.copy()
        self._physics(self.action_to_target(action))
        self.steps += 1
        self.phase = (self.phase + self.ctrl_dt / self.cfg.obs.gait_period_s) % 1.0
        gravity, lin_body, ang_body = self._base_frames(self.qpos, self.qvel)
        forces = self._foot_forces()
        contact = forces[:, :, 2] > 1.0
        self.air_time += self.ctrl_dt
        touchdown = contact & (self.air_time > self.ctrl_dt * 1.5)
        air_reward = np.sum((self.air_time - 0.5) * touchdown, axis=1)
        self.air_time[contact] = 0.0
        tilt = np.arccos(np.clip(-gravity[:, 2], -1.0, 1.0))
        terminated = fall_mask(self.trunk_force, tilt, self.qpos[:, 2], self.cfg.max_tilt, self.cfg.min_height)
        truncated = (self.steps >= self.cfg.episode_steps) & ~terminated
        reward, terms = compute_reward(
            RewardInputs(
                lin_vel_body=lin_body,
                ang_vel_body=ang_body,
                command=self.command,
                projected_gravity=gravity,
                height=self.qpos[:, 2],
                joint_pos=self.qpos[:, 7:],
                joint_vel=self.qvel[:, 6:],
                torque=self.tau,
                action=self.action,
                prev_action=self.prev_action,
                air_time_reward=air_reward,
                terminated=terminated,
            ),
            self.cfg.rewards,
            self.ctrl_dt,
        )
        next_obs = self._observe()
        out = StepOutput(
            env_id=np.arange(n, dtype=np.int32),
            episode_id=self.episode_id.copy(),
            step=(self.steps - 1).astype(np.int32),
            sim_time=(self.steps - 1) * self.ctrl_dt,
            obs=obs,
            action=action,
            reward=reward,
            reward_terms=terms,
            terminated=terminated,
            truncated=truncated,
            command=command,
            qpos=qpos,
            qvel=qvel,
            qacc=self.qacc.copy(),
            tau=self.tau.copy(),
            foot_force=forces.reshape(n, 12).copy(),
            foot_contact=contact,
            friction=self.friction.copy(),
            push_force=push,
            next_obs=next_obs,
            next_qpos=self.qpos.copy(),
            next_qvel=self.qvel.copy(),
            privileged=self.privileged_state(),
        )
        resample = self.rng.random(n) < self.ctrl_dt / self.cfg.commands.resample_s
        if resample.any():
            self.command[resample] = self._sample_commands(int(resample.sum()))
        kicked = self._update_pushes()
        done = np.flatnonzero(out.done)
        if len(done):
            self._reset_envs(done)
        self.obs = self._observe() if len(done) or resample.any() or kicked else next_obs
        return out
