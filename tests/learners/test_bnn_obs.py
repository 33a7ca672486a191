"""``bnn_obs`` (the paper's observation-space BNN) and the observation-space comparison of eval-dynamics,
on real simulator data (``tests.go1_data.columns_from_env``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from learners.dataset import OfflineDataset, save_columns
from learners.eval_dynamics import kstep_errors, obs_scales, one_step_obs_error, state_scales, true_windows
from learners.learn import main as learn_main
from learners.obs_space import ObsLayout, infer_layout, obs_from_state
from learners.registry import EVAL_VARIANTS, LEARN_VARIANTS, OBS_VARIANTS, build
from learners.store import load_checkpoint
from learners.train import ObsDynamicsTask, TrainConfig, Trainer, make_task
from pipeline.errors import UserError
from pipeline.sim import go1_constants as go1
from pipeline.sim.state import body_rate_matrix, rpy_to_matrix
from tests.go1_data import columns_from_env

torch.set_num_threads(1)

PAPER17 = ("base_ang_vel", "gait_phase")  # the extras of the paper-scale archive (47 columns)


@pytest.fixture(scope="module")
def cols() -> dict[str, np.ndarray]:
    return columns_from_env(num_envs=4, steps=80, episode_s=0.8, seed=5, obs_extras=PAPER17)


@pytest.fixture(scope="module")
def ds(cols: dict[str, np.ndarray]) -> OfflineDataset:
    return OfflineDataset.from_columns(cols)


def _numpy_obs(q: np.ndarray, qd: np.ndarray, extras: tuple[str, ...]) -> np.ndarray:
    """Dynamic observation columns by an independent route: ``pipeline.sim.state``'s rotation and
    body-rate matrices (the environment builds the observation from MuJoCo's quaternion)."""
    R = rpy_to_matrix(q[:, 3:6])
    parts = [q[:, 6:] - go1.NOMINAL_JOINTS, qd[:, 6:], np.einsum("nji,j->ni", R, [0.0, 0.0, -1.0])]
    if "base_ang_vel" in extras:
        parts.append(np.einsum("nij,nj->ni", body_rate_matrix(q[:, 3:6]), qd[:, 3:6]))
    if "base_lin_vel" in extras:
        parts.append(np.einsum("nji,nj->ni", R, qd[:, :3]))
    return np.concatenate(parts, 1)


@pytest.mark.parametrize("extras", [(), PAPER17, ("base_lin_vel",), ("base_ang_vel", "base_lin_vel", "gait_phase")])
def test_state_to_observation_map_reproduces_the_logged_observation(extras: tuple[str, ...]) -> None:
    """The layout is found from the data (a lone velocity extra is told apart: angular or linear) and
    the state -> observation map gives the environment's observation of the next state."""
    c = columns_from_env(num_envs=2, steps=40, episode_s=0.4, seed=7, obs_extras=extras)
    d = OfflineDataset.from_columns(c)
    lay = infer_layout(d.td["observation"], d.td["state"])
    assert lay.extras == extras
    nxt = d.td["next", "state"].double()
    pred = obs_from_state(nxt[:, :18], nxt[:, 18:], lay)
    logged = d.td["next", "observation"].double()[:, list(lay.dynamic)]
    torch.testing.assert_close(pred, logged, rtol=0, atol=2e-5)
    ref = _numpy_obs(nxt[:, :18].numpy(), nxt[:, 18:].numpy(), extras)
    np.testing.assert_allclose(pred.numpy(), ref, rtol=0, atol=1e-12)
    assert set(lay.dynamic) | set(lay.exogenous) == set(range(lay.n_obs))
    # a wrong observation (columns shuffled) is refused with a one-line error
    with pytest.raises(UserError, match="no Go1 observation layout"):
        infer_layout(d.td["observation"].flip(1), d.td["state"])


def test_layout_checks_its_width() -> None:
    with pytest.raises(UserError, match="width 45, not 47"):
        ObsLayout(47, ("base_ang_vel",))


def test_bnn_obs_registered_once_and_built_from_its_config(ds: OfflineDataset) -> None:
    assert OBS_VARIANTS == ("bnn_obs",) and "bnn_obs" in LEARN_VARIANTS and "bnn_obs" in EVAL_VARIANTS
    task = make_task("bnn_obs", ds, hidden=32)
    assert isinstance(task, ObsDynamicsTask)
    cfg = task.model_cfg
    assert cfg.n_obs == 47 and cfg.predict == task.layout.dynamic and len(cfg.predict) == 30
    from learners.registry import config_to_dict

    again = build("bnn_obs", config_to_dict(cfg))
    assert again.net.layers[-1].out_features == 30


def test_bnn_obs_forward_loss_and_training(ds: OfflineDataset) -> None:
    torch.manual_seed(0)
    task = ObsDynamicsTask(ds, hidden=32)
    model = task.model
    td = ds.split("train")[:64]
    obs, act = td["observation"], td["action"]
    out = model(obs, act)
    assert out.shape == obs.shape
    lay = task.layout
    s = lay.action_start
    assert torch.equal(out[:, s : s + 12], act)  # the next observation's previous action is a_t
    carried = [c for c in lay.exogenous if not s <= c < s + 12]
    assert torch.equal(out[:, carried], obs[:, carried])  # command and clock carried over
    loss = task.loss(model, td)
    assert loss.shape == () and torch.isfinite(loss)
    # the loss is the normalised delta MSE over the predicted columns only: junk in a carried column
    # of the target does not change it
    junk = td.clone()
    junk["next", "observation"][:, carried] += 100.0
    torch.testing.assert_close(task.loss(model, junk), loss)
    tr = Trainer(task, ds, TrainConfig(steps=150, batch_size=64, eval_every=150, lr=3e-3, seed=0))
    tr.run(150, progress=False)
    first, last = tr.history[0], tr.history[-1]
    assert last["val_obs_err"] < 0.7 * first["val_obs_err"]


def test_loco_learn_trains_bnn_obs_and_the_checkpoint_roundtrips(cols: dict[str, np.ndarray], tmp_path: Path,
                                                                 capsys) -> None:
    archive = save_columns(tmp_path / "run.npz", cols)
    ck = tmp_path / "ck"
    assert learn_main([str(archive), "--checkpoints", str(ck), "--variant", "bnn_obs", "--steps", "10",
                       "--eval-every", "5", "--hidden", "16", "--batch-size", "32", "--no-progress"]) == 0
    c = load_checkpoint(ck / "bnn_obs")
    assert "val_obs_err" in c.manifest.metrics
    model = c.build()
    d = OfflineDataset.from_columns(cols)
    task = ObsDynamicsTask(d, hidden=16)
    task.model.load_state_dict(model.state_dict())  # same layout, same buffers
    o, a = d.td["observation"][:8], d.td["action"][:8]
    torch.testing.assert_close(model(o, a), task.model(o, a))
    assert learn_main([str(archive), "--checkpoints", str(ck), "--variant", "bnn_obs", "--rollout-horizon", "4",
                       "--steps", "2", "--no-progress"]) == 2
    assert "not bnn_obs" in capsys.readouterr().err


class ZeroDelta(torch.nn.Module):
    """An observation model predicting no change of the dynamic columns (previous action set to a)."""

    def __init__(self, lay: ObsLayout) -> None:
        super().__init__()
        self.lay = lay

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out = obs.clone()
        out[:, self.lay.action_start : self.lay.action_start + 12] = action
        return out


class ConstantVelocity(torch.nn.Module):
    dt = 0.02

    def step(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return q + qd * self.dt, qd


def test_observation_errors_of_state_and_observation_models_are_the_same_measure(ds: OfflineDataset) -> None:
    """obs_err of a state model (through the state -> observation map) and of an observation model
    are both RMS((pred - logged) / std) over the same dynamic columns: checked by hand for a
    constant-velocity state model and a zero-delta observation model."""
    win = true_windows(ds, 5, max_windows=8)
    q_std, qd_std = state_scales(ds)
    sc = obs_scales(ds)
    idx = list(sc.layout.dynamic)
    true_o = win["obs"][:, 5][:, idx]
    rows = kstep_errors(ZeroDelta(sc.layout), "bnn_obs", win, (1, 5), q_std, qd_std, sc)
    hand = float(((win["obs"][:, 0][:, idx] - true_o) / sc.obs_std).square().mean().sqrt())
    assert rows[1]["obs_err"] == pytest.approx(hand, rel=1e-9)
    assert rows[0]["obs_err"] < rows[1]["obs_err"] and np.isnan(rows[1]["state_err"])
    cv = kstep_errors(ConstantVelocity(), "bnn", win, (5,), q_std, qd_std, sc)[0]
    q, qd = win["q"][:, 0].numpy(), win["qd"][:, 0].numpy()
    pred = _numpy_obs(q + 5 * 0.02 * qd, qd, sc.layout.extras)
    hand_cv = float(np.sqrt((((pred - true_o.numpy()) / sc.obs_std.numpy()) ** 2).mean()))
    assert cv["obs_err"] == pytest.approx(hand_cv, rel=1e-9)
    assert np.isfinite(one_step_obs_error(ConstantVelocity(), "bnn", ds, sc))
    assert one_step_obs_error(ZeroDelta(sc.layout), "bnn_obs", ds, sc) == pytest.approx(1.0, abs=0.6)


def test_a_blowing_up_observation_model_is_counted_as_diverged(ds: OfflineDataset) -> None:
    class Explode(ZeroDelta):
        def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            return super().forward(obs, action) * 1e4

    win = true_windows(ds, 3, max_windows=8)
    sc = obs_scales(ds)
    row = kstep_errors(Explode(sc.layout), "bnn_obs", win, (3,), *state_scales(ds), sc)[0]
    assert row["diverged"] == 1.0 and np.isnan(row["obs_err"])
