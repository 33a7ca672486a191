"""k-step open-loop evaluation of the dynamics models on held-out windows (one job of ``loco eval-dynamics``).

From the true state at the start of a test window, roll a model forward and compare with the logged
states, all in the heading frame of the window start. What drives the model (``drive``):

* ``"input"``: what the variant is registered to take (:func:`learners.registry.input_of`): the
  *logged* mean torque open loop for the torque-fed models, the logged action for the action-fed ones
  (which turn it into torque themselves, at their own predicted state);
* ``"actuator"`` (torque-fed full-state models): the simulator's PD law
  (:class:`learners.models.actuator_law.PDActuatorLaw`, without the passive terms, which the logged
  torque does not contain either) evaluated once per control step at the model's *own predicted*
  state, from the logged action: how the planner's learned world drives them.

Per horizon k (rows of :func:`kstep_errors`): ``diverged`` (share of windows whose rollout turned
non-finite or left |x| < 1e3), ``state_err_mean`` (the mean over *all* windows of the per-window
``state_err``, each capped at :data:`STATE_ERR_CAP` and a diverged window counted at the cap),
``state_err_median`` (median over all windows, diverged = cap), and ``state_err`` (the mean over the
finite windows only, the pre-issue-21 number, which flatters an unstable model); the same three for
``base_pos_err`` (cap :data:`BASE_POS_CAP`). ``state_err`` of one window is the RMS over its 36 numbers
of ``(pred - true) / std`` with the training split's state stds (:func:`state_scales`).
:func:`window_errors` returns the per-window values that the paired comparison
(:mod:`learners.paired`) resamples.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from learners.dataset import OfflineDataset, com_context, split_state
from learners.registry import OBS_VARIANTS, input_of
from pipeline.sim.frames import window_to_start_frame, wrap_angle

STATE_ERR_CAP = 10.0
"""Cap of one window's ``state_err`` in the capped mean and median (a diverged window counts as this):
a prediction 10 training-split stds off on every coordinate, far beyond any finite model's error here."""
BASE_POS_CAP = 2.0
"""Cap of one window's base position error (m) in the capped mean and median."""
DRIVES: tuple[str, ...] = ("input", "actuator")
"""How a model is driven in the k-step evaluation (see the module docstring)."""


InputFn = Callable[[int, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
"""``u_fn(t, q, qd, rows) -> u`` Shape (len(rows), n_u): step t's input at the predicted state (q, qd)
of the still-finite windows ``rows``."""


def _safe_rollout(model: Any, q0: torch.Tensor, qd0: torch.Tensor,
                  u: torch.Tensor | InputFn, horizon: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``model.rollout`` that turns failures / blow-ups into NaN rows. u (B, H, n_u), or a closed-loop
    :data:`InputFn` with ``horizon`` H -> (B, H, n_q) x2."""
    B = q0.shape[0]
    H = int(u.shape[1]) if isinstance(u, torch.Tensor) else int(horizon or 0)
    qs = q0.new_full((B, H, q0.shape[1]), float("nan"))
    qds = qs.clone()
    q, qd = q0, qd0
    alive = torch.ones(B, dtype=torch.bool)
    for t in range(H):
        if not alive.any():
            break
        idx = torch.nonzero(alive).squeeze(1)
        try:
            ut = u[idx, t] if isinstance(u, torch.Tensor) else u(t, q[idx], qd[idx], idx)
            qn, qdn = model.step(q[idx], qd[idx], ut)
        except RuntimeError:  # e.g. a failed Cholesky on a non-finite M
            break
        ok = torch.isfinite(qn).all(1) & torch.isfinite(qdn).all(1)
        ok &= (qn.abs().amax(1) < 1e3) & (qdn.abs().amax(1) < 1e3)
        keep = idx[ok]
        qs[keep, t], qds[keep, t] = qn[ok], qdn[ok]
        alive[idx[~ok]] = False
        q, qd = q.clone(), qd.clone()
        q[keep], qd[keep] = qn[ok], qdn[ok]
    return qs, qds


def actuator_input(action: torch.Tensor) -> InputFn:
    """Closed-loop torque input for a torque-fed model: the simulator's PD law (no passive terms: the
    logged torque, which the model was trained on, is MuJoCo's ``actuator_force`` alone) at the model's own
    predicted joint state, once per control step. action Shape (W, H, 12)."""
    from learners.models.actuator_law import PDActuatorLaw

    law = PDActuatorLaw(passive=False)

    def u_fn(t: int, q: torch.Tensor, qd: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return law.joint_force(action[rows, t].to(q), q[:, 6:], qd[:, 6:])

    return u_fn


def true_windows(ds: OfflineDataset, horizon: int, max_windows: int) -> dict[str, torch.Tensor]:
    """Test windows in the heading frame of their first state.

    Returns dict with ``q, qd`` Shape (W, horizon+1, 18) (index 0 = start state), ``u`` (W, horizon, 12),
    ``com`` (W, horizon+1, 12), ``context`` (W, horizon, 36), the logged observations ``obs``
    (W, horizon+1, n_obs) (body-frame quantities: no frame change), actions ``action`` (W, horizon, 12)
    and each window's trajectory id ``episode`` (W,) int64 (what the paired bootstrap resamples).
    """
    w = ds.windows("test", horizon, stride=max(1, horizon // 2), max_windows=max_windows)
    ws = torch.cat([w["world_state"][:, :1], w["next", "world_state"]], dim=1).double()
    qw, qdw = split_state(ws)
    q, qd = window_to_start_frame(qw, qdw)
    from pipeline.sim.frames import com_canonical

    com = torch.as_tensor(com_canonical(q.numpy(), qd.numpy()))
    obs = torch.cat([w["observation"][:, :1], w["next", "observation"]], dim=1).double()
    return {"q": q, "qd": qd, "u": w["torque"].double(), "com": com, "context": com_context(w).double(),
            "obs": obs, "action": w["action"].double(), "episode": w["episode"][:, 0].long()}


@dataclass(frozen=True)
class ObsScales:
    """How ``obs_err`` is measured: the dynamic observation columns and their training-split scales."""

    layout: Any
    """The :class:`learners.obs_space.ObsLayout` of the archive."""
    obs_std: torch.Tensor
    """Shape (D,): std of each dynamic column over the training split (the k-step ``obs_err`` unit)."""
    dobs_std: torch.Tensor
    """Shape (D,): std of each dynamic column's one-step change (the one-step ``obs`` error unit)."""


def obs_scales(ds: OfflineDataset) -> ObsScales:
    """The archive's observation layout (checked against the logged states) and the scales of its
    dynamic columns on the training split."""
    from learners.models.base import _std_floor
    from learners.obs_space import infer_layout

    tr = ds.split("train")
    lay = infer_layout(tr["observation"][:4096], tr["state"][:4096])
    idx = list(lay.dynamic)
    o, on = tr["observation"].double()[:, idx], tr["next", "observation"].double()[:, idx]
    return ObsScales(lay, _std_floor(o.std(0)), _std_floor((on - o).std(0)))


def _obs_rollout(model: Any, obs: torch.Tensor, action: torch.Tensor, exo: tuple[int, ...]) -> torch.Tensor:
    """``bnn_obs`` open loop from ``obs[:, 0]`` with the logged actions; the exogenous columns (command,
    gait clock) are fed from the log after every step. A row that turns non-finite or > 1e3 is NaN
    from then on. obs (W, H+1, n_obs), action (W, H, 12) -> (W, H, n_obs)."""
    W, H = action.shape[:2]
    out = obs.new_full((W, H, obs.shape[2]), float("nan"))
    o = obs[:, 0]
    alive = torch.ones(W, dtype=torch.bool)
    cols = list(exo)
    for t in range(H):
        o = model(o, action[:, t]).clone()
        o[:, cols] = obs[:, t + 1, cols]
        alive &= torch.isfinite(o).all(1) & (o.abs().amax(1) < 1e3)
        out[alive, t] = o[alive]
        o = torch.where(alive.unsqueeze(1), o, obs[:, t + 1])  # dead rows: keep the arithmetic finite
    return out


def state_scales(ds: OfflineDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-coordinate scales of ``state_err``: the training split's state stds; x, y and yaw are 0 at
    every canonical start state, so they use 10 x their one-step delta std (the spread of a 10-step
    displacement). Shapes (18,), (18,)."""
    q_std = ds.stats["q_std"].clone()
    idx = [0, 1, 5]
    q_std[idx] = ds.stats["dq_std"][idx] * 10
    return q_std, ds.stats["qd_std"].clone()


def rollout_for(model: Any, variant: str, win: dict[str, torch.Tensor],
                drive: str = "input") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Predicted and true ``(pq, pqd, tq, tqd)`` Shapes (W, H, n) of a state model on the windows, driven
    per ``drive`` (:data:`DRIVES`; ``"actuator"`` only for torque-fed full-state models)."""
    if drive not in DRIVES:
        raise ValueError(f"drive must be one of {DRIVES}, got {drive!r}")
    with torch.no_grad():
        if variant == "lnn_com":
            if drive != "input":
                raise ValueError("lnn_com is driven by its logged context only")
            x = win["com"]
            pq, pqd = _safe_rollout(model, x[:, 0, :6], x[:, 0, 6:], win["context"])
            return pq, pqd, x[:, 1:, :6], x[:, 1:, 6:]
        q0, qd0 = win["q"][:, 0], win["qd"][:, 0]
        if drive == "actuator":
            if input_of(variant) != "torque":
                raise ValueError(f"{variant} takes the action: it has no separate actuator drive")
            pq, pqd = _safe_rollout(model, q0, qd0, actuator_input(win["action"]), int(win["action"].shape[1]))
        else:
            pq, pqd = _safe_rollout(model, q0, qd0, win["action"] if input_of(variant) == "action" else win["u"])
    return pq, pqd, win["q"][:, 1:], win["qd"][:, 1:]


def window_errors(pq: torch.Tensor, pqd: torch.Tensor, tq: torch.Tensor, tqd: torch.Tensor, k: int,
                  q_std: torch.Tensor, qd_std: torch.Tensor, full_state: bool = True) -> dict[str, torch.Tensor]:
    """Per-window errors after k steps, each Shape (W,), NaN where the rollout diverged: ``state_err``
    (RMS of the 36 normalised numbers; NaN for a CoM model), ``base_pos_err`` (m), ``base_rot_err`` (rad),
    ``joint_rmse`` (rad), and ``ok`` (bool, the finite windows)."""
    a, b, ad, bd = pq[:, k - 1], tq[:, k - 1], pqd[:, k - 1], tqd[:, k - 1]
    ok = torch.isfinite(a).all(1) & torch.isfinite(ad).all(1)
    nan = torch.full((len(ok),), float("nan"), dtype=a.dtype)
    out = {"ok": ok, "base_pos_err": (a[:, :3] - b[:, :3]).norm(dim=1).where(ok, nan)}
    rot = torch.as_tensor(wrap_angle((a[:, 3:6] - b[:, 3:6]).numpy()))
    out["base_rot_err"] = rot.norm(dim=1).where(ok, nan)
    if full_state:
        out["joint_rmse"] = (a[:, 6:] - b[:, 6:]).square().mean(1).sqrt().where(ok, nan)
        dq = a - b
        dq[:, 5] = torch.as_tensor(wrap_angle(dq[:, 5].numpy()))
        z = torch.cat([dq / q_std.to(a), (ad - bd) / qd_std.to(a)], 1)
        out["state_err"] = z.square().mean(1).sqrt().where(ok, nan)
    else:
        out["joint_rmse"] = out["state_err"] = nan.clone()
    return out


def capped(err: torch.Tensor, cap: float) -> torch.Tensor:
    """Per-window errors Shape (W,) with each capped at ``cap`` and the diverged (NaN) ones set to it."""
    return torch.nan_to_num(err, nan=cap).clamp_max(cap)


def kstep_errors(model: Any, variant: str, win: dict[str, torch.Tensor], horizons: tuple[int, ...],
                 q_std: torch.Tensor, qd_std: torch.Tensor, obs: ObsScales | None = None, drive: str = "input",
                 per_window: dict[int, dict[str, torch.Tensor]] | None = None) -> list[dict[str, float]]:
    """Errors at each k in ``horizons`` (rows with k, windows, diverged, base_pos_err, base_rot_err, joint_rmse,
    state_err -- means over the finite windows -- and the capped means / medians over all windows
    ``state_err_mean``, ``state_err_median``, ``base_pos_err_mean``, ``base_pos_err_median``; with ``obs``
    also ``obs_err``: the RMS over the dynamic observation columns of ``(pred - logged) / obs_std``, state
    models through :func:`learners.obs_space.obs_from_state`). ``bnn_obs`` has only ``joint_rmse`` (its
    joint columns are the joint angles minus nominal) and ``obs_err``. ``drive``: see :data:`DRIVES`.
    ``per_window``, when given, receives ``{k: window_errors(...)}``."""
    model = model.double()
    if variant in OBS_VARIANTS:
        return _obs_kstep(model, win, horizons, obs)
    pq, pqd, tq, tqd = rollout_for(model, variant, win, drive)
    full = variant != "lnn_com"
    rows = []
    for k in horizons:
        if k > pq.shape[1]:
            continue
        e = window_errors(pq, pqd, tq, tqd, k, q_std.double(), qd_std.double(), full)
        if per_window is not None:
            per_window[k] = e
        ok = e["ok"]
        row: dict[str, float] = {"k": float(k), "diverged": float((~ok).float().mean()), "windows": float(len(ok))}
        for m in ("base_pos_err", "base_rot_err", "joint_rmse", "state_err"):
            row[m] = float(e[m][ok].mean()) if ok.any() else float("nan")
        for m, cap in (("state_err", STATE_ERR_CAP), ("base_pos_err", BASE_POS_CAP)):
            if m == "state_err" and not full:
                row[f"{m}_mean"] = row[f"{m}_median"] = float("nan")
                continue
            c = capped(e[m], cap)
            row[f"{m}_mean"], row[f"{m}_median"] = float(c.mean()), float(c.median())
        if obs is not None:
            row["obs_err"] = float("nan")
            if full and ok.any():
                from learners.obs_space import obs_from_state

                true_o = win["obs"][:, k][ok][:, list(obs.layout.dynamic)]
                z = (obs_from_state(pq[:, k - 1][ok], pqd[:, k - 1][ok], obs.layout) - true_o) / obs.obs_std
                row["obs_err"] = float(z.square().mean().sqrt())
        rows.append(row)
    return rows


def _obs_kstep(model: Any, win: dict[str, torch.Tensor], horizons: tuple[int, ...],
               obs: ObsScales | None) -> list[dict[str, float]]:
    """:func:`kstep_errors` of an observation model (``bnn_obs``)."""
    if obs is None:
        raise ValueError("an observation model needs the observation scales (obs_scales)")
    with torch.no_grad():
        pred = _obs_rollout(model, win["obs"], win["action"], obs.layout.exogenous)
    idx = list(obs.layout.dynamic)
    rows = []
    for k in horizons:
        if k > pred.shape[1]:
            continue
        p, t = pred[:, k - 1], win["obs"][:, k]
        ok = torch.isfinite(p).all(1)
        row: dict[str, float] = {"k": float(k), "diverged": float((~ok).float().mean()), "windows": float(len(ok)),
                                 "base_pos_err": float("nan"), "base_rot_err": float("nan"),
                                 "state_err": float("nan"), "joint_rmse": float("nan"), "obs_err": float("nan")}
        if ok.any():
            row["joint_rmse"] = float((p[ok][:, :12] - t[ok][:, :12]).square().mean().sqrt())
            row["obs_err"] = float(((p[ok][:, idx] - t[ok][:, idx]) / obs.obs_std).square().mean().sqrt())
        rows.append(row)
    return rows




__all__ = ["BASE_POS_CAP", "DRIVES", "STATE_ERR_CAP", "InputFn", "ObsScales", "actuator_input", "capped",
           "kstep_errors", "obs_scales", "rollout_for", "state_scales", "true_windows", "window_errors"]
