"""``load_dataset("loco:<run>")``: TorchRL's dataset idiom gives the same TensorDict as loco learn's data set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.data import TensorDictReplayBuffer
from torchrl.data.datasets import load_dataset

import learners.torchrl_dataset  # noqa: F401  (registers the "loco" prefix)
from learners.dataset import OfflineDataset, save_columns
from tests.go1_data import columns_from_env


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("run")
    save_columns(d / "run-0000.npz", columns_from_env(num_envs=4, steps=60, episode_s=0.6, seed=2))
    return d


def test_load_dataset_returns_the_offline_dataset_rows(archive: Path) -> None:
    rb = load_dataset(f"loco:{archive}", split="train", batch_size=32)
    assert isinstance(rb, TensorDictReplayBuffer)
    want = OfflineDataset.from_archive(archive).split("train")
    got = rb[:].exclude("index")  # the buffer adds the storage index it read from
    assert set(got.keys(include_nested=True, leaves_only=True)) == set(want.keys(include_nested=True,
                                                                                  leaves_only=True))
    for key in want.keys(include_nested=True, leaves_only=True):
        torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)
    assert ("next", "reward") in set(got.keys(include_nested=True)) and "reward" not in set(got.keys())  # once
    assert rb.sample().batch_size == torch.Size([32])
    everything = load_dataset(f"loco:{archive}", split="all")
    assert len(everything) == len(rb.dataset.td)


def test_load_dataset_rows_are_the_archived_rows(archive: Path) -> None:
    """Against the saved columns themselves (not the adapter's own constructor): the train, val and test
    buffers partition the 240 archived rows, whole episodes each, and every row's action, reward and
    observations are the archived ones (rows in the documented (collector, episode, step) order)."""
    with np.load(archive / "run-0000.npz") as f:
        raw = {k: f[k] for k in ("episode_id", "step", "action", "reward", "obs", "next_obs", "collector_id")}
    order = np.lexsort((raw["step"], raw["episode_id"], raw["collector_id"]))
    rows, episodes = [], []
    for split in ("train", "val", "test"):
        td = load_dataset(f"loco:{archive}", split=split, batch_size=8)[:]
        r = td["row"].numpy()
        src = order[r]
        np.testing.assert_array_equal(td["step"].numpy(), raw["step"][src])
        np.testing.assert_allclose(td["action"].numpy(), raw["action"][src], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(td["next", "reward"].numpy()[:, 0], raw["reward"][src], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(td["observation"].numpy(), raw["obs"][src], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(td["next", "observation"].numpy(), raw["next_obs"][src], rtol=1e-5, atol=1e-5)
        rows.append(r)
        episodes.append(set(raw["episode_id"][src].tolist()))
        assert len(r) > 0, split
    all_rows = np.concatenate(rows)
    assert sorted(all_rows.tolist()) == list(range(240))  # each archived row in exactly one split
    assert not (episodes[0] & episodes[1] or episodes[0] & episodes[2] or episodes[1] & episodes[2])


def test_load_dataset_bad_input(tmp_path: Path, archive: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no run folder"):
        load_dataset(f"loco:{tmp_path / 'missing'}")
    with pytest.raises(Exception, match="split must be"):
        load_dataset(f"loco:{archive}", split="nope")
