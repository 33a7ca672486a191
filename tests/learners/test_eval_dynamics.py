"""``loco eval-dynamics``: the measurements against oracles, and the CLI end to end."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from torch import nn

from learners.dataset import OfflineDataset, save_columns
from learners.eval_dynamics import kstep_errors, main, physics_checks, state_scales, true_windows
from learners.learn import LearnConfig, run
from pipeline.errors import UserError
from pipeline.sim.scene import build_model
from pipeline.sim.state import mass_matrix_q, q_to_qpos
from tests.go1_data import columns_from_env

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cols() -> dict[str, np.ndarray]:
    return columns_from_env(num_envs=4, steps=80, episode_s=0.8, seed=4)


@pytest.fixture(scope="module")
def ds(cols: dict[str, np.ndarray]) -> OfflineDataset:
    return OfflineDataset.from_columns(cols)


class TrueMass(nn.Module):
    """Oracle with MuJoCo's mass matrix (q coordinates) and energy: the checks must read ~0 error."""

    def __init__(self) -> None:
        super().__init__()
        self.mj = build_model()
        self.data = mujoco.MjData(self.mj)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        out = []
        for row in q.numpy():
            self.data.qpos[:] = q_to_qpos(row)
            out.append(mass_matrix_q(self.mj, self.data))
        return torch.as_tensor(np.stack(out))

    def energy(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        M = self.mass_matrix(q)
        pot = []
        for row in q.numpy():
            self.data.qpos[:] = q_to_qpos(row)
            mujoco.mj_kinematics(self.mj, self.data)
            mujoco.mj_comPos(self.mj, self.data)
            mujoco.mj_energyPos(self.mj, self.data)
            pot.append(self.data.energy[0])
        return 0.5 * torch.einsum("bi,bij,bj->b", qd, M, qd) + torch.as_tensor(pot)


class ConstantVelocity(nn.Module):
    """q' = q + qd dt, qd' = qd: a crude but finite predictor."""

    dt = 0.02

    def step(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return q + qd * self.dt, qd


class Exploding(ConstantVelocity):
    def step(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return q * 1e4, qd


def test_mass_matrix_and_energy_checks_read_zero_for_the_truth(ds: OfflineDataset) -> None:
    out = physics_checks(TrueMass(), ds, n_states=6)
    assert out["mass_rel_frob"] < 1e-6 and out["mass_rel_frob_joints"] < 1e-6
    assert out["spd_fraction"] == 1.0
    # the oracle's energy change equals MuJoCo's, so both residuals against the torque work agree
    assert out["energy_residual_rms"] == pytest.approx(out["true_energy_residual_rms"], rel=1e-3, abs=1e-6)


def test_kstep_errors_grow_and_divergence_is_counted(ds: OfflineDataset) -> None:
    win = true_windows(ds, 10, max_windows=8)
    assert win["q"].shape[1:] == (11, 18) and win["u"].shape[1:] == (10, 12)
    assert torch.all(win["q"][:, 0, [0, 1, 5]] == 0)
    q_std, qd_std = state_scales(ds)
    rows = kstep_errors(ConstantVelocity(), "bnn", win, (1, 5, 10), q_std, qd_std)
    assert [r["k"] for r in rows] == [1, 5, 10]
    assert rows[0]["base_pos_err"] < 0.01 and rows[0]["diverged"] == 0
    assert rows[0]["state_err"] < rows[1]["state_err"] < rows[2]["state_err"]
    bad = kstep_errors(Exploding(), "bnn", win, (5,), q_std, qd_std)
    assert bad[0]["diverged"] == 1.0 and np.isnan(bad[0]["state_err"])


def test_eval_dynamics_end_to_end(cols: dict[str, np.ndarray], tmp_path: Path, capsys) -> None:
    archive = save_columns(tmp_path / "run.npz", cols)
    ck = tmp_path / "ck"
    for v in ("bnn", "lnn_fd", "bnn_obs"):
        run(LearnConfig(archive=archive, variant=v, checkpoints=ck, steps=4, eval_every=2, hidden=16, batch_size=32,
                        progress=False))
    out = tmp_path / "eval"
    argv = [str(archive), "--checkpoints", str(ck), "--variants", "bnn", "lnn_fd", "bnn_obs", "--out", str(out),
            "--horizons", "1", "5", "--max-windows", "8", "--physics-states", "4", "--sample-efficiency",
            "--sizes", "60", "--se-steps", "3", "--hidden", "16"]
    assert main(argv) == 0
    res = json.loads((out / "eval.json").read_text())
    want = {(v, k) for v in ("bnn", "lnn_fd", "bnn_obs") for k in (1, 5)}
    assert {(r["variant"], r["k"]) for r in res["kstep"]} == want
    assert all(np.isfinite(r["obs_err"]) for r in res["kstep"])
    assert res["physics"][0]["variant"] == "lnn_fd" and res["physics"][0]["spd_fraction"] == 1.0
    assert {r["n_train"] for r in res["sample_efficiency"]} == {60, res["train_transitions"]}
    obs_se = [r for r in res["sample_efficiency"] if r["variant"] == "bnn_obs"]
    assert len(obs_se) == 2 and all(np.isfinite(r["obs_err_k"]) and np.isnan(r["state_err_k"]) for r in obs_se)
    assert set(res["claims"]["bnn_obs_vs_bnn_on_observation"]) == {"metric", "k1", "k5"}
    assert "bnn_obs/k5" in res["summary"]["kstep"]
    for name in ("kstep.csv", "physics.csv", "sample_efficiency.csv", "loss_curves.png", "kstep_error.png",
                 "sample_efficiency.png"):
        assert (out / name).stat().st_size > 0, name
    assert "claims" in json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_physics_states_zero_skips_the_physics_checks(cols: dict[str, np.ndarray], tmp_path: Path, capsys) -> None:
    archive = save_columns(tmp_path / "run.npz", cols)
    ck = tmp_path / "ck"
    run(LearnConfig(archive=archive, variant="lnn_fd", checkpoints=ck, steps=2, eval_every=1, hidden=16,
                    batch_size=32, progress=False))
    base = [str(archive), "--checkpoints", str(ck), "--variants", "lnn_fd", "--out", str(tmp_path / "e"),
            "--horizons", "1", "--max-windows", "4", "--no-exact-structure"]
    assert main([*base, "--physics-states", "0"]) == 0
    res = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert res["physics"] == [] and res["summary"]["physics"] == {} and res["kstep"]
    capsys.readouterr()
    assert main([*base, "--physics-states", "-1"]) == 2
    assert capsys.readouterr().err.strip() == ("loco eval-dynamics: error: --physics-states must be >= 0 "
                                               "(0 skips the physics checks), got -1")
    with pytest.raises(UserError, match="at least one test state"):
        physics_checks(TrueMass(), OfflineDataset.from_columns(cols), n_states=0)


def test_bad_input_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    archive = tmp_path / "a.npz"
    archive.write_bytes(b"")
    assert main([str(archive), "--checkpoints", str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err.strip() == (f"loco eval-dynamics: error: no checkpoint root at {tmp_path / 'none'}; "
                                               f"train with `loco learn {archive} --all`")
    assert main([str(tmp_path / "missing"), "--checkpoints", str(tmp_path)]) == 2
    assert "no run folder or archive at" in capsys.readouterr().err
    assert main([str(archive), "--checkpoints", str(tmp_path), "--variants", "estimator"]) == 2
    assert "unknown dynamics variant 'estimator'" in capsys.readouterr().err
