"""The TorchRL idiom for a loco run: ``load_dataset("loco:runs/<id>")`` returns a filled replay buffer.

TorchRL 0.15 resolves ``"<prefix>:<id>"`` dataset ids through :func:`torchrl.data.datasets.register_dataset`;
importing this module registers the ``loco`` prefix::

    import learners.torchrl_dataset  # noqa: F401  (registers "loco")
    from torchrl.data.datasets import load_dataset

    rb = load_dataset("loco:runs/r1", split="train", batch_size=256)   # a TensorDictReplayBuffer
    batch = rb.sample()                       # the OfflineDataset layout, reward under ("next", "reward")
    rb.dataset.td                             # the whole canonical TensorDict, as loco learn builds it

The buffer holds exactly what :class:`learners.dataset.OfflineDataset` builds for ``loco learn`` (the
same rows, the same canonical frames, the same episode split); the split's rows are its storage, so
``rb[:]`` is ``OfflineDataset.split(split)``. A local run folder is not a downloadable, immutable data
set, so the buffer is built in memory from the archive each time (no ``~/.cache/torchrl`` copy).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torchrl.data import TensorDictReplayBuffer
from torchrl.data.datasets import register_dataset

from learners.dataset import DatasetConfig, OfflineDataset
from pipeline.errors import UserError

__all__ = ["PREFIX", "LocoRunDataset"]

PREFIX = "loco"


class LocoRunDataset(TensorDictReplayBuffer):
    """A replay buffer over one split of a run (``load_dataset("loco:<run folder>", ...)``).

    Args:
        dataset_id: the run folder, one ``.mcap`` segment, or an ``.npz`` of columns.
        split: ``train``, ``val``, ``test`` or ``all``.
        batch_size: transitions per ``sample()``.
        horizon: sample windows of this many consecutive steps of one trajectory (``SliceSampler``).
        **dataset_kw: :class:`learners.dataset.DatasetConfig` fields (``val_fraction``, ...).

    Attributes:
        dataset: the :class:`OfflineDataset` (normalisation statistics, episode keys, data hash).
    """

    def __init__(self, dataset_id: str, split: str = "train", batch_size: int = 256, horizon: int | None = None,
                 **dataset_kw: Any) -> None:
        path = Path(dataset_id)
        if not path.exists():
            raise FileNotFoundError(f"no run folder or archive at {path}")
        if split not in ("train", "val", "test", "all"):
            raise UserError(f"split must be train, val, test or all, got {split!r}")
        self.dataset = OfflineDataset.from_archive(path, DatasetConfig(**dataset_kw))
        built = self.dataset.replay_buffer(split if split != "all" else "train", batch_size, horizon)
        if split == "all":
            from torchrl.data import LazyTensorStorage

            td = self.dataset.td
            super().__init__(storage=LazyTensorStorage(len(td)), sampler=built.sampler, batch_size=built.batch_size)
            self.extend(td)
        else:
            super().__init__(storage=built.storage, sampler=built.sampler, batch_size=built.batch_size)


register_dataset(PREFIX, LocoRunDataset, replace=True)
