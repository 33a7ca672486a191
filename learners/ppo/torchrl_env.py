"""A TorchRL ``EnvBase`` over :class:`~pipeline.sim.env.Go1BatchEnv` (batch size ``[N]``).

Keys: ``observation`` (N, obs_dim), ``privileged`` (N, PRIVILEGED_DIM) for the asymmetric critic,
``action`` (N, 12), ``reward`` (N, 1), ``done``/``terminated``/``truncated`` (N, 1). The wrapped env
resets finished robots itself; ``_reset`` therefore only reads back the already reset state, and a
step's ``next`` observation of a finished robot is its true terminal observation.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pipeline.sim import go1_constants as go1
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import PRIVILEGED_DIM, Go1BatchEnv


class Go1TorchEnv(EnvBase):
    """TorchRL view of N Go1 robots; float32 tensors on CPU."""

    def __init__(self, cfg: EnvConfig) -> None:
        super().__init__(batch_size=torch.Size([cfg.num_envs]), device="cpu")
        self.cfg = cfg
        self.env = Go1BatchEnv(cfg)
        self._started = False
        n = cfg.num_envs
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, self.env.obs_dim), dtype=torch.float32),
            privileged=Unbounded(shape=(n, PRIVILEGED_DIM), dtype=torch.float32),
            shape=(n,),
        )
        self.action_spec = Bounded(
            low=-go1.ACTION_CLIP, high=go1.ACTION_CLIP, shape=(n, go1.NUM_JOINTS), dtype=torch.float32
        )
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(n, 1), dtype=torch.bool),
            terminated=Categorical(2, shape=(n, 1), dtype=torch.bool),
            truncated=Categorical(2, shape=(n, 1), dtype=torch.bool),
            shape=(n,),
        )

    @staticmethod
    def _t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: object) -> TensorDictBase:
        if not self._started:
            self.env.reset()
            self._started = True
        n = self.cfg.num_envs
        zeros = torch.zeros(n, 1, dtype=torch.bool)
        return TensorDict(
            {
                "observation": self._t(self.env.obs),
                "privileged": self._t(self.env.privileged_state()),
                "done": zeros.clone(),
                "terminated": zeros.clone(),
                "truncated": zeros.clone(),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].detach().cpu().numpy().astype(np.float64)
        out = self.env.step(action)
        done = out.done[:, None]
        obs = np.where(done, out.next_obs, self.env.obs)
        return TensorDict(
            {
                "observation": self._t(obs),
                "privileged": self._t(out.privileged),
                "reward": self._t(out.reward[:, None]),
                "done": torch.as_tensor(done),
                "terminated": torch.as_tensor(out.terminated[:, None]),
                "truncated": torch.as_tensor(out.truncated[:, None]),
            },
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed: int | None) -> None:
        seed = self.cfg.seed if seed is None else int(seed)
        self.env.rng = np.random.default_rng(seed)
        self._started = False
