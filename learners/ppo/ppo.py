"""The PPO algorithm from TorchRL parts: ProbabilisticActor, ValueOperator, GAE, ClipPPOLoss, ReplayBuffer.

:class:`PPOAgent` owns the actor (Gaussian, ``IndependentNormal``), the privileged critic, the
advantage module, the loss, the optimiser with rsl_rl's KL-adaptive learning rate, and the
minibatch buffer. ``agent.update(batch)`` runs one PPO update on a collector batch of shape
``(envs, steps)`` and returns scalar statistics.
"""

from __future__ import annotations

from collections import defaultdict

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from learners.ppo.config import PPOConfig
from learners.ppo.networks import Actor, Critic


class PPOAgent:
    """Asymmetric actor-critic PPO.

    Args:
        actor: the policy network (reads ``observation``).
        critic: the value network (reads ``observation`` and ``privileged``).
        cfg: PPO hyperparameters.
        frames_per_batch: transitions per collector batch (envs * steps).
    """

    def __init__(self, actor: Actor, critic: Critic, cfg: PPOConfig, frames_per_batch: int) -> None:
        self.cfg = cfg
        self.actor_net, self.critic_net = actor, critic
        self.policy = ProbabilisticActor(
            TensorDictModule(actor, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            distribution_class=IndependentNormal,
            return_log_prob=True,
        )
        self.value = ValueOperator(critic, in_keys=["observation", "privileged"])
        self.advantage = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.value, average_gae=False)
        self.loss = ClipPPOLoss(
            self.policy,
            self.value,
            clip_epsilon=cfg.clip_epsilon,
            entropy_bonus=True,
            entropy_coeff=cfg.entropy_coef,
            critic_coeff=cfg.critic_coef,
            loss_critic_type="l2",
            normalize_advantage=True,
        )
        self.lr = cfg.lr
        self.optim = torch.optim.Adam(list(actor.parameters()) + list(critic.parameters()), lr=cfg.lr)
        self.minibatch = max(1, frames_per_batch // cfg.minibatches)
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(frames_per_batch),
            sampler=SamplerWithoutReplacement(drop_last=False),
            batch_size=self.minibatch,
        )

    def set_entropy_coef(self, value: float) -> None:
        """Change the entropy bonus (for a schedule)."""
        self.loss.entropy_coeff.fill_(float(value))

    def _set_lr(self, lr: float) -> None:
        lo, hi = self.cfg.lr_bounds
        self.lr = float(min(max(lr, lo), hi))
        for group in self.optim.param_groups:
            group["lr"] = self.lr

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One PPO update on a collector batch.

        Args:
            batch: Shape (envs, steps), time last, with ``observation``, ``privileged``, ``action``,
                ``action_log_prob``, ``loc``, ``scale`` and ``next`` (``reward``, ``done``,
                ``terminated``, ``observation``, ``privileged``).

        Returns:
            Means over minibatches of the loss terms, the approximate KL, the learning rate and
            the mean policy std; the normalisers are updated afterwards with this batch.
        """
        with torch.no_grad():
            self.advantage(batch)
        flat = batch.reshape(-1)
        self.buffer.empty()
        self.buffer.extend(flat)
        stats: dict[str, list[float]] = defaultdict(list)
        n_minibatches = -(-flat.shape[0] // self.minibatch)
        for _ in range(self.cfg.epochs):
            for _, minibatch in zip(range(n_minibatches), self.buffer):
                out = self.loss(minibatch)
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                self.optim.zero_grad(set_to_none=True)
                total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(
                    list(self.actor_net.parameters()) + list(self.critic_net.parameters()), self.cfg.max_grad_norm
                )
                self.optim.step()
                kl = float(out["kl_approx"].detach())
                if self.cfg.desired_kl > 0:
                    if kl > 2.0 * self.cfg.desired_kl:
                        self._set_lr(self.lr / 1.5)
                    elif 0.0 < kl < 0.5 * self.cfg.desired_kl:
                        self._set_lr(self.lr * 1.5)
                for key in ("loss_objective", "loss_critic", "loss_entropy", "clip_fraction"):
                    stats[key].append(float(out[key].detach()))
                stats["kl"].append(kl)
                stats["grad_norm"].append(float(grad_norm))
        self.actor_net.obs_norm.update(flat["observation"])
        self.critic_net.norm.update(self.critic_net.features(flat["observation"], flat["privileged"]))
        result = {key: sum(values) / len(values) for key, values in stats.items()}
        result["lr"] = self.lr
        result["std"] = float(self.actor_net.log_std.detach().exp().mean())
        result["value_target"] = float(flat["value_target"].mean())
        return result
