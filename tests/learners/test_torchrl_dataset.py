"""``load_dataset("loco:<run>")``: TorchRL's dataset idiom gives the same TensorDict as loco learn's data set."""

from __future__ import annotations

from pathlib import Path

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


def test_load_dataset_bad_input(tmp_path: Path, archive: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no run folder"):
        load_dataset(f"loco:{tmp_path / 'missing'}")
    with pytest.raises(Exception, match="split must be"):
        load_dataset(f"loco:{archive}", split="nope")
