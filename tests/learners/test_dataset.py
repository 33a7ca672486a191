"""Canonical frame and offline data set: invariance, layout, windows, splits, hashes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learners.dataset import DatasetConfig, OfflineDataset, columns_hash, dynamics_batch, split_state
from pipeline.sim.frames import (
    canonicalize,
    from_heading_frame,
    heading_origin,
    recanonicalize,
    start_frame_torch,
    to_heading_frame,
    window_to_start_frame,
    wrap_angle,
)
from pipeline.sim.state import mujoco_to_generalized
from tests.go1_data import columns_from_env, write_mcap

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cols() -> dict[str, np.ndarray]:
    return columns_from_env(num_envs=4, steps=120, episode_s=1.0, seed=3)


@pytest.fixture(scope="module")
def ds(cols: dict[str, np.ndarray]) -> OfflineDataset:
    return OfflineDataset.from_columns(cols)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def _move(qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray, theta: float, shift: np.ndarray):
    """Rotate the world by theta about z and translate it: the same physical motion elsewhere."""
    c, s = np.cos(theta), np.sin(theta)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    qp, qv, qa = qpos.copy(), qvel.copy(), qacc.copy()
    qp[:, :3] = qpos[:, :3] @ rz.T + shift
    qp[:, 3:7] = _quat_mul(np.array([np.cos(theta / 2), 0, 0, np.sin(theta / 2)]), qpos[:, 3:7])
    qv[:, :3] = qvel[:, :3] @ rz.T  # world linear velocity; angular velocity is in the body frame
    qa[:, :3] = qacc[:, :3] @ rz.T
    return qp, qv, qa


def test_canonical_state_is_invariant_to_yaw_and_translation(cols: dict[str, np.ndarray]) -> None:
    sl = slice(0, 64)
    a = canonicalize(cols["qpos"][sl], cols["qvel"][sl], cols["next_qpos"][sl], cols["next_qvel"][sl], cols["qacc"][sl])
    theta, shift = 2.3, np.array([5.0, -7.0, 0.0])
    qp, qv, qa = _move(cols["qpos"][sl], cols["qvel"][sl], cols["qacc"][sl], theta, shift)
    nqp, nqv, _ = _move(cols["next_qpos"][sl], cols["next_qvel"][sl], cols["qacc"][sl], theta, shift)
    b = canonicalize(qp, qv, nqp, nqv, qa)
    for name in ("q", "qd", "q_next", "qd_next", "qdd"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=2e-5, err_msg=name)
    assert np.all(a.q[:, [0, 1, 5]] == 0.0)
    np.testing.assert_allclose(wrap_angle(b.origin[:, 2] - a.origin[:, 2]), wrap_angle(theta), atol=1e-5)


def test_heading_frame_round_trip() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(32, 18))
    q[:, 5] = rng.uniform(-np.pi, np.pi, 32)
    qd, qdd = rng.normal(size=(32, 18)), rng.normal(size=(32, 18))
    origin = np.c_[rng.normal(size=(32, 2)), rng.uniform(-np.pi, np.pi, 32)]
    qc, qdc, qddc = to_heading_frame(q, qd, origin, qdd)
    q2, qd2, qdd2 = from_heading_frame(qc, qdc, origin, qddc)
    np.testing.assert_allclose(q2[:, :5], q[:, :5], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(q2[:, 5] - q[:, 5]), 0.0, atol=1e-12)
    np.testing.assert_allclose(qd2, qd, atol=1e-12)
    np.testing.assert_allclose(qdd2, qdd, atol=1e-12)
    qt, qdt = recanonicalize(torch.as_tensor(q), torch.as_tensor(qd))
    own_q, own_qd, _ = to_heading_frame(q, qd, heading_origin(q))
    np.testing.assert_allclose(qt.numpy(), own_q * (np.arange(18) != 5) * (np.arange(18) > 1), atol=1e-12)
    np.testing.assert_allclose(qdt.numpy(), own_qd, atol=1e-12)
    # a state in its own heading frame has x = y = yaw = 0
    own, _, _ = to_heading_frame(q, None, heading_origin(q))
    np.testing.assert_allclose(own[:, [0, 1, 5]], 0.0, atol=1e-12)


def test_window_frame_matches_per_transition_frame(ds: OfflineDataset) -> None:
    w = ds.windows("train", 4, max_windows=8)
    ws = torch.cat([w["world_state"][:, :1], w["next", "world_state"]], 1).double()
    q, qd = window_to_start_frame(*split_state(ws))
    assert q.shape == (8, 5, 18)
    np.testing.assert_allclose(q[:, 0, [0, 1, 5]].numpy(), 0.0)
    qt, qdt = start_frame_torch(*split_state(ws))  # the differentiable twin used by rollout losses
    torch.testing.assert_close(qt, q)
    torch.testing.assert_close(qdt, qd)
    q1, qd1 = split_state(w["next", "state"][:, 0].double())  # canonical successor of step 0
    np.testing.assert_allclose(q[:, 1].numpy(), q1.numpy(), atol=1e-5)
    np.testing.assert_allclose(qd[:, 1].numpy(), qd1.numpy(), atol=1e-4)


def test_layout_shapes_and_next_state(ds: OfflineDataset, cols: dict[str, np.ndarray]) -> None:
    td = ds.td
    n = len(cols["step"])
    assert td.batch_size == (n,)
    for key, shape in {"observation": (42,), "action": (12,), "state": (36,), "qdd": (18,), "torque": (12,),
                       "com": (12,), "command": (3,), ("next", "observation"): (42,), ("next", "state"): (36,),
                       ("next", "reward"): (1,), ("next", "done"): (1,)}.items():
        assert td[key].shape == (n, *shape), key
    assert td["next", "done"].dtype == torch.bool
    # rows are sorted by trajectory and step: the successor of row t is row t+1 of the same trajectory
    same = (td["episode"][1:] == td["episode"][:-1]).numpy()
    np.testing.assert_allclose(td["next", "world_state"][:-1][same].numpy(), td["world_state"][1:][same].numpy(),
                               atol=1e-5)
    np.testing.assert_array_equal(td["next", "observation"][:-1][same][:, :39].numpy(),
                                  td["observation"][1:][same][:, :39].numpy())
    # done only at trajectory ends
    ends = np.r_[~same, True]
    assert not td["next", "done"].squeeze(1).numpy()[~ends].any()
    b = dynamics_batch(td[:10], "lnn_fd")
    assert b.q.shape == (10, 18) and b.u.shape == (10, 12) and b.qdd.shape == (10, 18)
    c = dynamics_batch(td[:10], "lnn_com")
    assert c.q.shape == (10, 6) and c.u.shape == (10, 36)
    heights = mujoco_to_generalized(cols["qpos"], cols["qvel"])[0][:, 2]
    assert np.isclose(float(td["state"][:, 2].max()), heights.max(), atol=1e-6)  # z is not moved


def test_slice_windows_never_cross_episodes(ds: OfflineDataset) -> None:
    torch.manual_seed(0)
    rb = ds.replay_buffer("train", batch_size=80, horizon=10)
    for _ in range(5):
        w = rb.sample().reshape(-1, 10)
        assert (w["episode"] == w["episode"][:, :1]).all()
        assert (w["step"].diff(dim=1) == 1).all()
    det = ds.windows("train", 10)
    assert (det["episode"] == det["episode"][:, :1]).all() and (det["step"].diff(dim=1) == 1).all()


def test_split_is_disjoint_deterministic_and_seeded(cols: dict[str, np.ndarray], ds: OfflineDataset) -> None:
    eps = {k: set(ds.td["episode"][v].tolist()) for k, v in ds.index.items()}
    assert all(eps.values()), "every split has episodes"
    assert not (eps["train"] & eps["val"]) and not (eps["train"] & eps["test"]) and not (eps["val"] & eps["test"])
    assert sum(len(v) for v in ds.index.values()) == len(ds)
    again = OfflineDataset.from_columns(cols)
    for k in ds.index:
        assert torch.equal(ds.index[k], again.index[k])
    other = OfflineDataset.from_columns(cols, DatasetConfig(split_seed=7, val_fraction=0.3, test_fraction=0.3))
    assert not torch.equal(other.index["train"], ds.index["train"])


def test_max_transitions_and_memmap(cols: dict[str, np.ndarray], ds: OfflineDataset, tmp_path) -> None:
    capped = OfflineDataset.from_columns(cols, DatasetConfig(max_transitions=50, memmap_dir=tmp_path))
    assert len(capped.index["train"]) == 50
    assert torch.equal(capped.index["test"], ds.index["test"])
    rb = capped.replay_buffer("train", batch_size=16)
    assert rb.sample().batch_size == (16,)
    assert any(tmp_path.iterdir()), "LazyMemmapStorage wrote its files"


def test_data_hash_identifies_the_columns(cols: dict[str, np.ndarray], ds: OfflineDataset) -> None:
    assert ds.data_hash == columns_hash(cols) and ds.data_hash.startswith("sha256:")
    changed = dict(cols, reward=cols["reward"] + 1.0)
    assert columns_hash(changed) != ds.data_hash
    assert set(ds.stats) >= {"q_mean", "qd_std", "u_std", "dq_std", "tau_std", "com_q_mean", "obs_std"}


def test_mcap_archive_gives_the_same_data_set(cols: dict[str, np.ndarray], ds: OfflineDataset, tmp_path) -> None:
    run_dir = write_mcap(tmp_path / "run-1", cols, run_id="run-1", batch_rows=100)
    assert sorted(p.name for p in run_dir.glob("*.mcap")) == ["run-1-0000.mcap"]
    m = OfflineDataset.from_archive(run_dir)
    assert m.data_hash.startswith("sha256:") and m.data_hash != ds.data_hash  # hash of the segment files
    for k in ds.index:
        assert torch.equal(m.index[k], ds.index[k])
    for key in ("state", ("next", "state"), "torque", "observation", "episode"):
        torch.testing.assert_close(m.td[key], ds.td[key], atol=1e-5, rtol=1e-5)
