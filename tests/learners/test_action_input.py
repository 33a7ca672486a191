"""A variant registered with input = action is fed the action everywhere: in training (the task's loss),
in the k-step evaluation and in the planner's learned world; the evaluation's mean counts diverged windows."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from torch import Tensor

from learners.dataset import OfflineDataset
from learners.kstep import STATE_ERR_CAP, kstep_errors, state_scales, true_windows
from learners.registry import build, default_config, input_of
from learners.train import DynamicsTask
from pipeline.sim import go1_constants as go1
from pipeline.sim.config import EnvConfig
from pipeline.sim.env import Go1BatchEnv
from planners.controller import Controller
from planners.loading import Components
from planners.mppi import MPPIConfig
from planners.world import LearnedWorld, Root, input_kind_of
from tests.go1_data import columns_from_env

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ds() -> OfflineDataset:
    return OfflineDataset.from_columns(columns_from_env(num_envs=4, steps=60, episode_s=0.6, seed=7))


class Recorder(torch.nn.Module):
    """Wraps a real model and records every ``u`` it is stepped with."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model, self.n_q, self.n_u, self.dt = model, 18, 12, 0.02
        self.seen: list[Tensor] = []

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        self.seen.append(u.detach().clone())
        return self.model.step(q, qd, u)


def test_action_fed_variants_train_on_the_action(ds: OfflineDataset) -> None:
    for variant in ("bnn_act", "lnn_fd_act"):
        assert input_of(variant) == "action"
        task = DynamicsTask(variant, ds, hidden=16)
        td = ds.split("train")[:48]
        base = float(task.loss(task.model, td).detach())
        swapped = td.clone()
        swapped["torque"] = torch.randn_like(swapped["torque"]) * 20  # not its input: no effect
        assert float(task.loss(task.model, swapped)) == pytest.approx(base, rel=1e-6)
        moved = td.clone()
        moved["action"] = moved["action"] + 2.0  # its input: the loss moves
        assert abs(float(task.loss(task.model, moved)) - base) > 1e-4 * base
    torque_task = DynamicsTask("lnn_fd", ds, hidden=16)  # and a torque model is not fed the action
    td = ds.split("train")[:48]
    moved = td.clone()
    moved["action"] = moved["action"] + 2.0
    assert float(torque_task.loss(torque_task.model, moved)) == pytest.approx(float(torque_task.loss(torque_task.model,
                                                                                                  td)), rel=1e-6)


def test_kstep_evaluation_feeds_the_action(ds: OfflineDataset) -> None:
    win = true_windows(ds, 5, max_windows=6)
    q_std, qd_std = state_scales(ds)
    rec = Recorder(build("lnn_fd_act", default_config("lnn_fd_act", 16)))
    kstep_errors(rec, "lnn_fd_act", win, (1, 5), q_std, qd_std)
    assert len(rec.seen) == 5
    for t, u in enumerate(rec.seen):
        torch.testing.assert_close(u, win["action"][:, t])
    rec = Recorder(build("lnn_fd", default_config("lnn_fd", 16)))  # a torque model gets the logged torque...
    kstep_errors(rec, "lnn_fd", win, (5,), q_std, qd_std)
    torch.testing.assert_close(rec.seen[0], win["u"][:, 0])
    rec.seen.clear()  # ... and, with the actuator drive, the PD torque at its own predicted state
    kstep_errors(rec, "lnn_fd", win, (5,), q_std, qd_std, drive="actuator")
    target = torch.clamp(torch.as_tensor(go1.NOMINAL_JOINTS) + 0.25 * win["action"][:, 0].clamp(-8, 8),
                         torch.as_tensor(go1.JOINT_LOWER), torch.as_tensor(go1.JOINT_UPPER))
    lim = torch.as_tensor(go1.TORQUE_LIMITS)
    pd = (go1.KP * (target - win["q"][:, 0, 6:]) - go1.KD * win["qd"][:, 0, 6:]).clamp(-lim, lim)
    torch.testing.assert_close(rec.seen[0], pd)


def test_planner_world_feeds_the_action() -> None:
    assert input_kind_of("lnn_fd_act") == "action" and input_kind_of("lnn_fd") == "torque"
    assert input_kind_of("lnn_com") == "com_context"
    rec = Recorder(build("lnn_fd_act", default_config("lnn_fd_act", 16)).eval())
    env = Go1BatchEnv(EnvConfig(num_envs=1))
    env.reset()
    ctrl = Controller("lnn_fd_act", Components(dynamics=rec), MPPIConfig.preset("test"), env, privileged=True)
    assert ctrl.world.input_kind == "action"
    q = np.zeros(18)
    q[2], q[6:] = 0.27, go1.NOMINAL_JOINTS
    actions = torch.randn(3, 2, 12)
    rec.seen.clear()
    ctrl.world.rollout(Root.from_numpy(q, np.zeros(18), [0.3, 0, 0]), actions)
    assert len(rec.seen) == 2
    for t, u in enumerate(rec.seen):
        torch.testing.assert_close(u, actions[:, t])
    assert isinstance(LearnedWorld(rec, input_kind=input_kind_of("lnn_fd_act")).input_kind, str)


class HalfExploding(torch.nn.Module):
    """Constant velocity, except a blow-up on the windows whose (constant) base vx is above ``thr``."""

    dt = 0.02

    def __init__(self, thr: float) -> None:
        super().__init__()
        self.thr = thr

    def step(self, q: Tensor, qd: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        blow = (qd[:, 0] > self.thr).unsqueeze(1)
        return torch.where(blow, q * 1e4 + 1.0, q + qd * self.dt), qd


def test_diverged_windows_change_the_reported_mean(ds: OfflineDataset) -> None:
    win = true_windows(ds, 5, max_windows=8)
    q_std, qd_std = state_scales(ds)
    pw: dict = {}
    vx = win["qd"][:, 0, 0]
    thr = float(vx.median())
    row = kstep_errors(HalfExploding(thr), "bnn", win, (5,), q_std, qd_std, per_window=pw)[0]
    W = len(win["q"])
    n_div = int((vx > thr).sum())
    assert 0 < n_div < W
    assert row["diverged"] == pytest.approx(n_div / W)
    finite = pw[5]["state_err"][pw[5]["ok"]]
    assert row["state_err"] == pytest.approx(float(finite.mean()))  # finite-only: blind to the blow-ups
    want = (float(finite.clamp_max(STATE_ERR_CAP).sum()) + n_div * STATE_ERR_CAP) / W
    assert row["state_err_mean"] == pytest.approx(want)
    assert row["state_err_mean"] > 2 * row["state_err"]
    assert row["state_err_median"] >= float(finite.median())


@pytest.mark.parametrize("variant, calls", [("lnn_fd_act", 4), ("lnn_fd_act1", 1), ("bnn_si_act", 4)])
def test_pd_law_is_evaluated_at_every_substep_state(variant: str, calls: int) -> None:
    model = build(variant, default_config(variant, 16))
    seen: list[Tensor] = []
    model.law.register_forward_hook(lambda _m, args, _out: seen.append(args[1].detach().clone()))
    q = torch.zeros(5, 18)
    q[:, 2], q[:, 6:] = 0.27, torch.as_tensor(go1.NOMINAL_JOINTS, dtype=torch.float32)
    qd = torch.zeros(5, 18)
    qd[:, 6:] = 2.0
    model.step(q, qd, torch.full((5, 12), 3.0))
    assert len(seen) == calls
    torch.testing.assert_close(seen[0], q[:, 6:])
    for a, b in itertools.pairwise(seen):  # each sub-step sees the joints the previous one moved
        assert (a - b).abs().max() > 1e-4


def _pd_steps_by_hand(model, q: Tensor, qd: Tensor, action: Tensor, held: bool) -> tuple[Tensor, Tensor]:
    """``cfg.substeps`` semi-implicit Euler sub-steps with the PD torque re-evaluated at each sub-step
    state; ``held``: M, c + g and F_theta (seeing the start torque) from the start state, else all of
    them at each sub-step state. Shapes (batch, 18)."""
    n = model.cfg.substeps
    h = model.dt / n
    tau0 = model.known_torque(q, qd, action)
    m0, b0, f0 = model.mass_matrix(q), model.bias_force(q, qd), model.external_force(q, qd, tau0)
    for _ in range(n):
        tau = model.known_torque(q, qd, action)
        if held:
            mass, rhs = m0, model.actuation(tau) + f0 - b0
        else:
            mass = model.mass_matrix(q)
            rhs = model.actuation(tau) + model.external_force(q, qd, tau) - model.bias_force(q, qd)
        qd = qd + h * torch.linalg.solve(mass, rhs.unsqueeze(-1)).squeeze(-1)
        q = q + h * qd
    return q, qd


@pytest.mark.parametrize("substeps", [4, 2])
@pytest.mark.parametrize("terms", ["all", "actuator"])
def test_pd_law_substeps_hold_or_refresh_the_other_terms_as_substep_terms_says(terms: str, substeps: int) -> None:
    """PD actuator, 4 sub-steps (the variant's) and 2 (the fewest that can hold anything):
    ``substep_terms="actuator"`` holds M, c + g and F_theta at the start state (only the PD torque is
    re-evaluated), ``"all"`` re-evaluates everything at every sub-step state; each ``step`` equals its
    composition by hand, and the two schemes give different states."""
    import dataclasses

    torch.manual_seed(0)
    model = build("lnn_fd_act", default_config("lnn_fd_act", 16)).double()
    assert model.cfg.substeps == 4 and model.law is not None
    # build() applies the variant's "actuator"; the sub-step count is read by step() alone
    model.cfg = dataclasses.replace(model.cfg, substep_terms=terms, substeps=substeps)
    with torch.no_grad():
        for p in model.force.layers[-1].parameters():
            p.normal_(0.0, 0.3)
    g = torch.Generator().manual_seed(1)
    q = torch.zeros(5, 18, dtype=torch.float64)
    q[:, 2], q[:, 6:] = 0.27, torch.as_tensor(go1.NOMINAL_JOINTS, dtype=torch.float64)
    q = q + 0.05 * torch.randn(5, 18, generator=g, dtype=torch.float64)
    qd = torch.randn(5, 18, generator=g, dtype=torch.float64)
    action = torch.randn(5, 12, generator=g, dtype=torch.float64)
    got = [x.detach() for x in model.step(q, qd, action)]
    with torch.no_grad():
        want = _pd_steps_by_hand(model, q, qd, action, held=terms == "actuator")
        other = _pd_steps_by_hand(model, q, qd, action, held=terms != "actuator")
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11)
    assert float((want[1] - other[1]).abs().max()) > 1e-6  # the schemes differ at this state
