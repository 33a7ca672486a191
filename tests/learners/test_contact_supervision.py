"""Logged foot forces in the data set (heading frame, interval mean) and lnn_contact's supervised lambda."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from learners.dataset import OfflineDataset, dynamics_batch
from learners.models.go1_physics import GRAVITY, total_mass
from learners.registry import default_config, make_model
from tests.go1_data import columns_from_env

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ds() -> OfflineDataset:
    return OfflineDataset.from_columns(columns_from_env(num_envs=4, steps=80, episode_s=0.8, seed=6))


def test_foot_forces_are_the_heading_frame_interval_mean_and_carry_the_weight(ds: OfflineDataset) -> None:
    td = ds.td
    f = td["foot_force"].double().reshape(-1, 4, 3)
    # the canonical frame only turns about z: vertical forces and horizontal magnitudes are the logged ones
    cols = columns_from_env(num_envs=4, steps=80, episode_s=0.8, seed=6)
    order = np.lexsort((cols["step"], cols["episode_id"], np.zeros(len(cols["step"]))))
    raw = np.asarray(cols["foot_force"], np.float64)[order].reshape(-1, 4, 3)
    ep = td["episode"].numpy()
    prev = np.r_[0, np.arange(len(ep) - 1)]
    first = np.r_[True, ep[1:] != ep[:-1]]
    prev[first] = np.flatnonzero(first)
    mean = 0.5 * (raw + raw[prev])
    np.testing.assert_allclose(f[..., 2].numpy(), mean[..., 2], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(f[..., :2].numpy(), axis=-1), np.linalg.norm(mean[..., :2], axis=-1),
                               rtol=1e-4, atol=1e-3)
    # over a trot the ground carries the robot: mean total vertical force ~ m g (upwards), and the base's
    # mean horizontal acceleration is small, so the horizontal sum is small against it
    fz = f[..., 2].sum(1).mean().item()
    assert fz == pytest.approx(total_mass() * GRAVITY, rel=0.2)
    assert abs(f[..., :2].sum(1).mean(0)).max().item() < 0.2 * fz
    assert dynamics_batch(ds.split("train"), "lnn_contact").foot_force.shape[1] == 12
    assert td["foot_contact"].dtype == torch.bool and td["foot_contact"].shape[1] == 4


def _contact_model(weight: float):
    torch.manual_seed(0)
    cfg = dataclasses.replace(default_config("lnn_contact", 32), force_hidden=(32, 32), contact_force_weight=weight)
    return make_model("lnn_contact", cfg)


def test_lnn_contact_force_supervision(ds: OfflineDataset) -> None:
    batch = dynamics_batch(ds.split("train")[:64], "lnn_contact")
    free, sup = _contact_model(0.0), _contact_model(2.0)
    for m in (free, sup):
        m.set_normalization(ds.model_stats("lnn_contact"))
    # at init every foot carries m g / 4: the supervision term is the logged forces' distance to that
    lam0 = torch.zeros(64, 4, 3)
    lam0[..., 2] = total_mass() * GRAVITY / 4
    expect = ((lam0.flatten(1) - batch.foot_force) / (total_mass() * GRAVITY / 4)).square().mean()
    torch.testing.assert_close(sup.contact_force_loss(batch), expect, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(sup.loss(batch) - free.loss(batch), 2.0 * expect, rtol=1e-4, atol=1e-6)
    # the term trains lambda: its gradient reaches the force network's last layer
    sup.contact_force_loss(batch).backward()
    assert float(sup.force.layers[-1].weight.grad[:12].abs().sum()) > 0
    with pytest.raises(ValueError, match="logged foot forces"):
        sup.loss(dataclasses.replace(batch, foot_force=None))
