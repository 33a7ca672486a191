"""Baseline black-box dynamics networks (the paper's BNN, ``o_next = d_theta(o)``).

* :class:`BNN`: state version, ``(q-features, qd, u) -> (dq, dqd)``; the next state is
  ``q + dq, qd + dqd`` (delta form). Inputs and outputs are normalised with buffers set from data
  by :meth:`BNN.set_normalization`; the loss is the MSE in normalised delta space.
* :class:`ObsBNN`: observation version, ``(obs, action) -> obs_next`` predicting the delta.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from learners.models.base import DynamicsBatch, DynamicsModel, _std_floor
from learners.models.mlp import MLP, check_activation


@dataclass(frozen=True)
class BNNConfig:
    """Configuration of the state BNN (defaults: Go1 full state).

    Attributes:
        n_q: number of generalized coordinates.
        n_u: input dimension (may be 0).
        hidden: MLP hidden widths.
        activation: MLP activation.
        q_feature_index: indices of q fed to the network (``None`` = all); the output always
            covers all n_q coordinates.
        dt: control period (informational: the network predicts one period's delta).
        substeps: ``bnn_si`` only: semi-implicit Euler sub-steps per control period (``dt / substeps``
            each, the acceleration re-evaluated at each).
        actuator: ``bnn_si`` only: ``"none"`` (default): u is the joint torque, held; ``"pd"``: u is the
            action, turned into the known joint torque (simulator PD law + MJCF passive forces,
            :class:`~learners.models.actuator_law.PDActuatorLaw`) at every sub-step's state, which the
            network then sees as its u (as ``LNNConfig.actuator``).
    """

    n_q: int = 18
    n_u: int = 12
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    q_feature_index: tuple[int, ...] | None = None
    dt: float = 0.02
    substeps: int = 1
    actuator: str = "none"

    def __post_init__(self) -> None:
        if self.n_q < 1 or self.n_u < 0:
            raise ValueError(f"need n_q >= 1 and n_u >= 0, got n_q={self.n_q}, n_u={self.n_u}")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"substeps must be an int >= 1, got {self.substeps!r}")
        if self.actuator not in ("none", "pd"):
            raise ValueError(f"actuator must be 'none' or 'pd', got {self.actuator!r}")
        if self.actuator == "pd" and (self.n_q != 18 or self.n_u != 12):
            raise ValueError("actuator='pd' needs the Go1 full state (n_q=18, n_u=12)")
        check_activation(self.activation)
        if self.q_feature_index is not None:
            idx = tuple(self.q_feature_index)
            if len(set(idx)) != len(idx) or (idx and (min(idx) < 0 or max(idx) >= self.n_q)):
                raise ValueError(f"bad q_feature_index {idx} for n_q={self.n_q}")


class BNN(DynamicsModel):
    """Black-box MLP predicting the one-step state delta.

    Args:
        cfg: :class:`BNNConfig`.
    """

    variant = "bnn"

    def _set_sizes(self, cfg: BNNConfig) -> tuple[int, tuple[int, ...]]:
        """Sizes, dt and the trunk's q-feature index from ``cfg``; returns ``(n_q, feature index)``."""
        self.cfg = cfg
        self.n_q = n = cfg.n_q
        self.n_u = cfg.n_u
        self.dt = float(cfg.dt)
        idx = tuple(range(n)) if cfg.q_feature_index is None else tuple(cfg.q_feature_index)
        self._all_features = idx == tuple(range(n))
        self.register_buffer("feat_idx", torch.tensor(idx, dtype=torch.long), persistent=False)
        return n, idx

    def __init__(self, cfg: BNNConfig) -> None:
        super().__init__()
        if cfg.substeps != 1 or cfg.actuator != "none":
            raise ValueError("the delta BNN predicts one control step from its input: substeps 1, actuator 'none'")
        n, idx = self._set_sizes(cfg)
        d_in = len(idx) + n + cfg.n_u
        # normalisation (folded into the first/last layer): input over the concatenated
        # (q-features, qd, u), output over (dq, dqd); buffers net.in_mean/in_std/out_mean/out_std
        self.net = MLP(d_in, cfg.hidden, 2 * n, cfg.activation, in_norm=True, out_norm=True)

    def _inputs(self, q: Tensor, qd: Tensor, u: Tensor) -> Tensor:
        z = q if self._all_features else q.index_select(1, self.feat_idx)
        return torch.cat([z, qd, u], dim=1) if u.shape[1] else torch.cat([z, qd], dim=1)

    def forward(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Predicted deltas ``(dq, dqd)``, each Shape (batch, n_q), from q, qd Shape (batch, n_q)
        and u Shape (batch, n_u)."""
        d = self.net(self._inputs(q, qd, u))
        return d[:, : self.n_q], d[:, self.n_q :]

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """``(q + dq, qd + dqd)``, each Shape (batch, n_q)."""
        dq, dqd = self(q, qd, u)
        return q + dq, qd + dqd

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """MSE between predicted and true deltas in normalised units (scalar)."""
        target = torch.cat([batch.q_next - batch.q, batch.qd_next - batch.qd], dim=1)
        pred = self.net(self._inputs(batch.q, batch.qd, batch.u), denormalize=False)
        return ((target - self.net.out_mean) / self.net.out_std - pred).square().mean()

    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Set buffers from :func:`learners.models.base.compute_stats` (keys ``q/qd/u/dq/dqd``
        ``_mean/_std``)."""
        with torch.no_grad():
            def get(key: str, default: Tensor) -> Tensor:
                return torch.as_tensor(stats[key]).to(default) if key in stats else default

            n, nu = self.n_q, self.n_u
            net = self.net
            ones, zeros = net.out_std.new_ones(n), net.out_std.new_zeros(n)
            qm = get("q_mean", zeros).index_select(0, self.feat_idx)
            qs = get("q_std", ones).index_select(0, self.feat_idx)
            parts_m = [qm, get("qd_mean", zeros), get("u_mean", zeros.new_zeros(nu))]
            parts_s = [qs, get("qd_std", ones), get("u_std", ones.new_ones(nu))]
            net.in_mean.copy_(torch.cat(parts_m))
            net.in_std.copy_(torch.cat(parts_s))
            net.out_mean.copy_(torch.cat([get("dq_mean", zeros), get("dqd_mean", zeros)]))
            net.out_std.copy_(torch.cat([get("dq_std", ones), get("dqd_std", ones)]))


class BNNSI(BNN):
    """Black-box MLP predicting the *acceleration*, integrated like the LNNs (semi-implicit Euler).

    ``qdd = net(q-features, qd, u)`` with the output normalised by the finite-difference acceleration
    ``(qd_next - qd)/dt`` (mean ``mean(dqd)/dt``, std ``std(dqd)/dt``); ``qd' = qd + qdd dt``,
    ``q' = q + qd' dt``. Trained with the LNNs' forward-dynamics loss (normalised next-state MSE), so
    it differs from ``lnn_fd`` only in having no Lagrangian structure.
    """

    variant = "bnn_si"

    def __init__(self, cfg: BNNConfig) -> None:
        DynamicsModel.__init__(self)
        n, idx = self._set_sizes(cfg)
        self.net = MLP(len(idx) + n + cfg.n_u, cfg.hidden, n, cfg.activation, in_norm=True, out_norm=True)
        self.register_buffer("q_scale", torch.ones(n))
        self.register_buffer("qd_scale", torch.ones(n))
        self.law: torch.nn.Module | None = None
        if cfg.actuator == "pd":
            from learners.models.actuator_law import PDActuatorLaw

            self.law = PDActuatorLaw(passive=True)

    def forward(self, q: Tensor, qd: Tensor, u: Tensor) -> Tensor:  # type: ignore[override]
        """Predicted ``qdd`` Shape (batch, n_q)."""
        return self.net(self._inputs(q, qd, u))

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Semi-implicit Euler with the predicted acceleration, ``cfg.substeps`` sub-steps (with
        ``cfg.actuator == "pd"`` u Shape (batch, 12) is the action and the network sees the known torque
        at each sub-step's state). Shapes (batch, n_q)."""
        h = self.dt / self.cfg.substeps
        action = u
        for _ in range(self.cfg.substeps):
            if self.law is not None:
                u = self.law(action, q[:, 6:], qd[:, 6:])
            qd = qd + self(q, qd, u) * h
            q = q + qd * h
        return q, qd

    def loss(self, batch: DynamicsBatch) -> Tensor:
        """``mean(((q' - q_next)/std(dq))^2) + mean(((qd' - qd_next)/std(dqd))^2)`` (dimensionless)."""
        q_next, qd_next = self.step(batch.q, batch.qd, batch.u)
        return (((q_next - batch.q_next) / self.q_scale).square().mean()
                + ((qd_next - batch.qd_next) / self.qd_scale).square().mean())

    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Input as :class:`BNN`; output ``mean/std(dqd)/dt``; loss scales ``std(dq), std(dqd)``."""
        with torch.no_grad():
            def get(key: str, default: Tensor) -> Tensor:
                return torch.as_tensor(stats[key]).to(default) if key in stats else default

            n, nu, net = self.n_q, self.n_u, self.net
            ones, zeros = net.out_std.new_ones(n), net.out_std.new_zeros(n)
            net.in_mean.copy_(torch.cat([get("q_mean", zeros).index_select(0, self.feat_idx), get("qd_mean", zeros),
                                         get("u_mean", zeros.new_zeros(nu))]))
            net.in_std.copy_(torch.cat([get("q_std", ones).index_select(0, self.feat_idx), get("qd_std", ones),
                                        get("u_std", ones.new_ones(nu))]))
            net.out_mean.copy_(get("dqd_mean", zeros) / self.dt)
            net.out_std.copy_(get("dqd_std", ones * self.dt) / self.dt)
            self.q_scale.copy_(get("dq_std", ones))
            self.qd_scale.copy_(get("dqd_std", ones))


@dataclass(frozen=True)
class ObsBNNConfig:
    """Configuration of the observation BNN ``d_theta(o, a) -> o_next`` (``bnn_obs``)."""

    n_obs: int = 42
    """Observation width (paper's o: 12 + 12 + 3 + 12 + 3 = 42; the trainer sets the archive's)."""
    n_act: int = 12
    """Action width (0 for the paper's action-free ``d_theta(o)``)."""
    hidden: tuple[int, ...] = (256, 256)
    """MLP hidden widths."""
    activation: str = "tanh"
    """MLP activation."""
    predict: tuple[int, ...] = ()
    """Observation columns the network predicts (as deltas); ``()``: all of them. The others are
    carried over from ``o``, except the previous-action block at ``action_start``."""
    action_start: int = -1
    """First column of the previous action in ``o`` (the next observation's is the action applied,
    so it is set to ``a`` exactly); -1: none."""

    def __post_init__(self) -> None:
        if self.n_obs < 1 or self.n_act < 0:
            raise ValueError("need n_obs >= 1 and n_act >= 0")
        if any(not 0 <= c < self.n_obs for c in self.predict) or len(set(self.predict)) != len(self.predict):
            raise ValueError(f"predict must be distinct columns in [0, {self.n_obs})")
        if self.action_start >= 0 and (self.n_act == 0 or self.action_start + self.n_act > self.n_obs):
            raise ValueError("action_start needs n_act > 0 and action_start + n_act <= n_obs")
        check_activation(self.activation)


class ObsBNN(torch.nn.Module):
    """Observation-space baseline (the paper's BNN): ``o_next[predict] = o[predict] + d_theta(o, a)``
    with normalised in/out; the other columns are carried over (the previous-action block set to
    ``a``).

    Args:
        cfg: :class:`ObsBNNConfig`.
    """

    variant = "bnn_obs"

    def __init__(self, cfg: ObsBNNConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_obs, self.n_act = cfg.n_obs, cfg.n_act
        d_in = cfg.n_obs + cfg.n_act
        cols = cfg.predict or tuple(range(cfg.n_obs))
        self.register_buffer("predict_idx", torch.as_tensor(cols, dtype=torch.long))
        # normalisation buffers net.in_mean/in_std (obs, act) and net.out_mean/out_std (delta)
        self.net = MLP(d_in, cfg.hidden, len(cols), cfg.activation, in_norm=True, out_norm=True)

    def _inputs(self, obs: Tensor, action: Tensor | None) -> Tensor:
        if self.n_act == 0:
            return obs
        if action is None:
            raise ValueError("this ObsBNN needs an action")
        return torch.cat([obs, action], dim=1)

    def forward(self, obs: Tensor, action: Tensor | None = None) -> Tensor:
        """Predicted next observation. obs Shape (batch, n_obs), action Shape (batch, n_act)
        -> Shape (batch, n_obs)."""
        delta = self.net(self._inputs(obs, action))
        if not self.cfg.predict:
            out = obs + delta
        else:
            out = obs.clone()
            out[:, self.predict_idx] = obs[:, self.predict_idx] + delta
        if self.cfg.action_start >= 0:
            assert action is not None
            out[:, self.cfg.action_start : self.cfg.action_start + self.n_act] = action
        return out

    def rollout(self, obs0: Tensor, actions: Tensor, given: Tensor | None = None,
                given_cols: tuple[int, ...] = ()) -> Tensor:
        """Open-loop prediction. obs0 Shape (batch, n_obs), actions Shape (batch, H, n_act) -> Shape
        (batch, H, n_obs). With ``given`` Shape (batch, H, n_obs) (e.g. the logged next observations),
        its ``given_cols`` (exogenous columns such as the command and the gait clock) replace the
        prediction after every step."""
        out, o = [], obs0
        cols = list(given_cols)
        for t in range(actions.shape[1]):
            o = self(o, actions[:, t])
            if given is not None and cols:
                o = o.clone()
                o[:, cols] = given[:, t, cols]
            out.append(o)
        return torch.stack(out, 1) if out else obs0.new_zeros(obs0.shape[0], 0, self.n_obs)

    def loss(self, obs: Tensor, action: Tensor | None, obs_next: Tensor) -> Tensor:
        """MSE of the normalised delta of the predicted columns (scalar); shapes as in :meth:`forward`."""
        idx = self.predict_idx
        target = (obs_next[:, idx] - obs[:, idx] - self.net.out_mean) / self.net.out_std
        return (self.net(self._inputs(obs, action), denormalize=False) - target).square().mean()

    def set_normalization(self, stats: dict[str, Tensor]) -> None:
        """Keys ``obs_mean/obs_std``, ``act_mean/act_std``, ``dobs_mean/dobs_std`` (missing keys
        keep their current values; ``dobs_*`` either over all n_obs columns or over the predicted ones)."""
        with torch.no_grad():
            net = self.net
            m, s = net.in_mean.clone(), net.in_std.clone()
            no = self.n_obs
            if "obs_mean" in stats:
                m[:no] = torch.as_tensor(stats["obs_mean"]).to(m)
            if "obs_std" in stats:
                s[:no] = torch.as_tensor(stats["obs_std"]).to(s)
            if self.n_act and "act_mean" in stats:
                m[no:] = torch.as_tensor(stats["act_mean"]).to(m)
            if self.n_act and "act_std" in stats:
                s[no:] = torch.as_tensor(stats["act_std"]).to(s)
            net.in_mean.copy_(m)
            net.in_std.copy_(s)
            for key, buf in (("dobs_mean", net.out_mean), ("dobs_std", net.out_std)):
                if key in stats:
                    v = torch.as_tensor(stats[key]).to(buf)
                    buf.copy_(v[self.predict_idx] if v.shape[0] == self.n_obs else v)

    @staticmethod
    def compute_stats(obs: Tensor, action: Tensor | None, obs_next: Tensor) -> dict[str, Tensor]:
        """Statistics for :meth:`set_normalization` from Shape (N, n_obs) / (N, n_act) data."""
        with torch.no_grad():
            out = {
                "obs_mean": obs.mean(0),
                "obs_std": _std_floor(obs.std(0)),
                "dobs_mean": (obs_next - obs).mean(0),
                "dobs_std": _std_floor((obs_next - obs).std(0)),
            }
            if action is not None and action.shape[1]:
                out["act_mean"] = action.mean(0)
                out["act_std"] = _std_floor(action.std(0))
            return out
