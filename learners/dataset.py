"""Offline data sets: MCAP archives (or a dict of transition columns) -> TorchRL replay buffers.

One row is one control step of one robot, in the heading frame of its start state
(:mod:`pipeline.sim.frames`). The :class:`tensordict.TensorDict` follows TorchRL's offline layout
(``N`` rows, all float32 unless noted)::

    observation [N, obs_dim]      action [N, 12]       policy_action [N, 12]   command [N, 3]
    state [N, 36]   = canonical [q (18), qd (18)] at t (x = y = yaw = 0)
    qdd [N, 18]     MuJoCo's acceleration at t, q coordinates, same frame
    foot_force [N, 12]  ground force on each foot (FL FR RL RR x xyz, N) in the same heading frame, the mean
                    of the logged end-of-step forces at t and t+1 (the force at t+1 alone at a trajectory's
                    first row); foot_contact [N, 4] bool, the logged contact flags at t+1 (when logged)
    torque [N, 12]  mean actuator torque over the step (the dynamics input u)
    com [N, 12]     CoM reduced state X of ``state`` (lnn_com's q = X[:6], qd = X[6:])
    world_state [N, 36]  world-frame [q, qd] at t;  origin [N, 3] (x, y, yaw) of the frame
    episode [N] int64 (trajectory id, contiguous in storage)   step [N] int64
    row [N] int64 (index of the row in the full data set, for per-row side tables)
    collector [N] int64 (index into ``OfflineDataset.collectors``)
    next: observation, state, com, world_state, reward [N, 1], done / terminated / truncated [N, 1] bool

Rows are sorted by (collector, episode, step); an episode with a missing step (a dropped batch)
is split into two trajectories, so a window never crosses an episode boundary or a gap.

Splits are by episode, deterministic and stable as a run grows: an episode goes to train / val /
test by the archive reader's hash of ``(seed, collector, episode_id)`` (``pipeline.archive.reader.
split_of``), so ``loco learn --follow`` never moves an episode between splits when segments arrive.

TorchRL's dataset idiom: :mod:`learners.torchrl_dataset` registers the ``loco`` prefix with
``torchrl.data.datasets.register_dataset``, so ``load_dataset("loco:runs/<id>", split="train")`` gives a
``TensorDictReplayBuffer`` over exactly these rows. It is built from the archive each time rather than
materialised into a cache (``BaseDatasetExperienceReplay``'s model): run folders keep growing while a
recorder writes them (``--follow``) and are split per episode into three buffers.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    RandomSampler,
    SliceSampler,
    TensorDictReplayBuffer,
)

from learners.models.base import DynamicsBatch, compute_stats
from pipeline.archive.select import CollectorSelection
from pipeline.errors import UserError
from pipeline.sim.frames import canonicalize, com_canonical, rot_xy

N_Q = 18
N_U = 12
SPLITS: tuple[str, ...] = ("train", "val", "test")

#: Archive columns the data set needs (``policy_action`` and ``qacc`` are optional).
REQUIRED_COLUMNS: tuple[str, ...] = (
    "episode_id", "step", "obs", "action", "reward", "terminated", "truncated", "command",
    "qpos", "qvel", "tau", "next_obs", "next_qpos", "next_qvel",
)
OPTIONAL_COLUMNS: tuple[str, ...] = ("policy_action", "qacc", "env_id", "foot_force", "foot_contact")


@dataclass(frozen=True)
class DatasetConfig:
    """How an archive becomes train / val / test buffers."""

    val_fraction: float = 0.1
    """Fraction of episodes held out for validation."""
    test_fraction: float = 0.1
    """Fraction of episodes held out for testing (eval-dynamics)."""
    split_seed: int = 0
    """Seed of the episode hash that assigns splits (``pipeline.archive.reader.split_of``)."""
    max_transitions: int | None = None
    """Cap on *training* transitions (sample-efficiency runs): whole episodes in hash order, the
    last one cut to fit; val / test are never capped."""
    memmap_dir: Path | None = None
    """If set, buffers use ``LazyMemmapStorage`` under this directory (for archives larger than
    RAM); otherwise ``LazyTensorStorage`` in memory."""

    def __post_init__(self) -> None:
        v, t = self.val_fraction, self.test_fraction
        if not (0 <= v < 1 and 0 <= t < 1 and v + t < 1):
            raise UserError("val_fraction and test_fraction must be in [0, 1) and sum to < 1")
        if self.max_transitions is not None and self.max_transitions < 1:
            raise UserError("max_transitions must be >= 1")


# ----------------------------------------------------------------------------- column sources


def save_columns(path: Path, columns: Mapping[str, np.ndarray]) -> Path:
    """Write columns to an ``.npz`` archive (a stand-in for MCAP in tests and quick experiments)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{k: np.asarray(v) for k, v in columns.items()})
    return path


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def archive_files(archive: Path) -> list[Path]:
    """The data files of an archive: an ``.npz`` / ``.mcap`` file, or a run dir's segments (a segment's
    ``loco recover`` copy in its place, as the archive reader reads it) and ``*.npz``."""
    from pipeline.archive.reader import recovered_or

    archive = Path(archive)
    if not archive.exists():
        raise FileNotFoundError(f"no archive at {archive}")
    if archive.is_file():
        return [archive]
    segments = [f for f in sorted(archive.glob("*.mcap")) if not f.name.endswith(".recovered.mcap")]
    files = [recovered_or(f) for f in segments] + sorted(archive.glob("*.npz"))
    if not files:
        raise UserError(f"{archive} holds no .mcap segments (nor .npz columns)")
    return files


def load_columns(archive: Path, max_rows: int | None = None,
                 select: CollectorSelection | None = None) -> tuple[dict[str, np.ndarray], str]:
    """Read transition columns from an archive.

    Args:
        archive: a run directory ``runs/<id>`` or one ``.mcap`` segment (read with
            ``pipeline.archive.reader.open_run``), or an ``.npz`` file of columns
            (:func:`save_columns`).
        max_rows: keep at most this many rows (in file order) if given.
        select: read only these collectors of an MCAP archive (``--collectors`` /
            ``--exclude-collectors``); default all.

    Returns:
        ``(columns, data_hash)``: the hash is ``sha256:`` over the sorted (name, sha256) of the
        archive's files (segment file hashes), so it identifies exactly the bytes trained on.
    """
    files = archive_files(archive)
    h = hashlib.sha256()
    for f in files:
        h.update(f"{f.name}:{_sha256_file(f)}\n".encode())
    data_hash = "sha256:" + h.hexdigest()
    npz = [f for f in files if f.suffix == ".npz"]
    if npz and len(npz) == len(files):
        parts = []
        for f in npz:
            with np.load(f, allow_pickle=False) as z:
                parts.append({k: z[k] for k in z.files})
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    else:
        cols = _read_mcap_columns(Path(archive), select)
    if max_rows is not None:
        cols = {k: v[:max_rows] for k, v in cols.items()}
    return cols, data_hash


def _read_mcap_columns(archive: Path, select: CollectorSelection | None = None) -> dict[str, np.ndarray]:
    """Columns through the archive reader (``pipeline.archive.reader.open_run``), with the per-row
    ``collector_id`` pseudo column. Reader errors become one-line :class:`UserError`."""
    from pipeline.archive import reader
    from pipeline.archive.errors import ArchiveError

    try:
        run = reader.open_run(archive)
        chosen = None if select is None else select.resolve(run.collectors)
        return dict(run.read_columns([*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS, "collector_id"], chosen, validate=False))
    except ArchiveError as err:
        raise UserError(str(err)) from None


# ----------------------------------------------------------------------------- building


def _split_of(keys: list[str], cfg: DatasetConfig) -> np.ndarray:
    """0 train / 1 val / 2 test per episode key ``"<collector>/<episode_id>"``, by the archive
    reader's :func:`pipeline.archive.reader.split_of` (a hash of seed, collector and episode id), so
    every tool of the project agrees on the split."""
    from pipeline.archive.reader import split_of

    pairs = [k.rsplit("/", 1) for k in keys]
    out = np.array([split_of(c, int(e), cfg.val_fraction, cfg.test_fraction, cfg.split_seed) for c, e in pairs],
                   dtype=np.int64)
    # tiny data sets: make sure every requested held-out split gets an episode (deterministically:
    # the first distinct episodes in key order), so tests on a handful of episodes have all three
    distinct = sorted(set(keys))
    if len(distinct) >= 3:
        for split, frac, pos in ((2, cfg.test_fraction, 0), (1, cfg.val_fraction, 1)):
            if frac > 0 and not (out == split).any():
                out[np.array([k == distinct[pos] for k in keys])] = split
    return out


def _check_columns(cols: Mapping[str, np.ndarray]) -> int:
    missing = [k for k in REQUIRED_COLUMNS if k not in cols]
    if missing:
        raise UserError(f"archive lacks columns {missing}")
    n = len(cols["step"])
    if n == 0:
        raise UserError("archive holds no transitions")
    return n


def build_tensordict(cols: Mapping[str, np.ndarray]) -> tuple[TensorDict, list[str], np.ndarray]:
    """Columns -> the sorted, canonicalised TensorDict (layout in the module docstring).

    Returns:
        ``(td, collectors, episode_keys)``: ``collectors`` names the ``collector`` indices;
        ``episode_keys[e]`` is ``"<collector>/<episode_id>"`` of trajectory ``e``.
    """
    n = _check_columns(cols)
    coll_raw = np.asarray(cols.get("collector_id", np.array(["c0"] * n))).astype(str)
    collectors, coll = np.unique(coll_raw, return_inverse=True)
    ep = np.asarray(cols["episode_id"], np.int64)
    step = np.asarray(cols["step"], np.int64)
    order = np.lexsort((step, ep, coll))
    c = {k: np.asarray(v)[order] for k, v in cols.items() if k != "collector_id" and len(v) == n}
    coll, ep, step = coll[order], ep[order], step[order]
    # trajectory ids: a new one at every (collector, episode) change or step gap
    new = np.ones(n, dtype=bool)
    new[1:] = (coll[1:] != coll[:-1]) | (ep[1:] != ep[:-1]) | (step[1:] != step[:-1] + 1)
    traj = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    episode_keys = np.array([f"{collectors[coll[s]]}/{ep[s]}" for s in starts])

    ct = canonicalize(c["qpos"], c["qvel"], c["next_qpos"], c["next_qvel"], c.get("qacc"))
    qdd = ct.qdd if ct.qdd is not None else (ct.qd_next - ct.qd) / 0.02
    com, com_next = com_canonical(ct.q, ct.qd), com_canonical(ct.q_next, ct.qd_next)
    f = torch.float32

    def t(x: np.ndarray, dtype: torch.dtype = f) -> Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=dtype)

    extra: dict[str, Tensor] = {}
    if "foot_force" in c:
        extra["foot_force"] = t(_heading_foot_forces(np.asarray(c["foot_force"], np.float64), ct.origin[:, 2], new))
    if "foot_contact" in c:
        extra["foot_contact"] = t(np.asarray(c["foot_contact"], bool).reshape(n, 4), torch.bool)
    term = np.asarray(c["terminated"], bool)[:, None]
    trunc = np.asarray(c["truncated"], bool)[:, None]
    reward = t(np.asarray(c["reward"], np.float64)[:, None])
    td = TensorDict(
        {
            "observation": t(c["obs"]),
            "action": t(c["action"]),
            "policy_action": t(c.get("policy_action", c["action"])),
            "command": t(c["command"]),
            "state": t(np.concatenate([ct.q, ct.qd], 1)),
            "qdd": t(qdd),
            "torque": t(c["tau"]),
            "com": t(com),
            "world_state": t(np.concatenate([ct.q_world, ct.qd_world], 1)),
            "origin": t(ct.origin),
            "episode": t(traj, torch.int64),
            "step": t(step, torch.int64),
            "collector": t(coll, torch.int64),
            "row": torch.arange(n, dtype=torch.int64),
            **extra,
            "done": torch.zeros(n, 1, dtype=torch.bool),
            "terminated": torch.zeros(n, 1, dtype=torch.bool),
            "truncated": torch.zeros(n, 1, dtype=torch.bool),
            "next": {
                "observation": t(c["next_obs"]),
                "state": t(np.concatenate([ct.q_next, ct.qd_next], 1)),
                "com": t(com_next),
                "world_state": t(np.concatenate([ct.q_next_world, ct.qd_next_world], 1)),
                "reward": reward,  # once, under ``next`` (TorchRL's layout)
                "done": t(term | trunc, torch.bool),
                "terminated": t(term, torch.bool),
                "truncated": t(trunc, torch.bool),
            },
        },
        batch_size=[n],
    )
    return td, [str(x) for x in collectors], episode_keys


def _heading_foot_forces(force: np.ndarray, yaw: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Logged world-frame foot forces (N, 12), recorded at the end of each step, as the step's force in
    the heading frame of its start state: rotated by ``-yaw`` (N,) about z and averaged with the
    previous row's (the force at the step start) unless the row starts a trajectory (``new`` (N,) bool)."""
    f = force.reshape(-1, 4, 3)
    prev = np.where(new, np.arange(len(f)), np.arange(len(f)) - 1)
    return rot_xy(0.5 * (f + f[prev]), -yaw[:, None]).reshape(-1, 12)


def columns_hash(cols: Mapping[str, np.ndarray]) -> str:
    """``sha256:`` over the sorted column names, dtypes, shapes and bytes."""
    h = hashlib.sha256()
    for k in sorted(cols):
        v = np.ascontiguousarray(np.asarray(cols[k]))
        if v.dtype.kind in "US":
            v = np.char.encode(v.astype(str), "utf-8") if v.dtype.kind == "U" else v
        h.update(f"{k}:{v.dtype.str}:{v.shape}\n".encode())
        h.update(v.tobytes())
    return "sha256:" + h.hexdigest()


class OfflineDataset:
    """A canonicalised, episode-split transition data set.

    Attributes:
        td: all rows, sorted (layout in the module docstring).
        index: split name -> Shape (n_split,) int64 row indices into ``td`` (whole trajectories,
            storage-contiguous per trajectory).
        stats: normalisation statistics of the *training* split: :func:`compute_stats` keys for the
            full state (``q_*, qd_*, u_*, dq_*, dqd_*, qdd_*, tau_std``), the same with a ``com_``
            prefix for the CoM model, and ``obs_*``, ``act_*``, ``reward_*``.
        data_hash: identifier of the source data (for checkpoint manifests).
        collectors: collector names (``td["collector"]`` indexes this list).
        obs_dim: observation width.
    """

    def __init__(self, td: TensorDict, collectors: list[str], episode_keys: np.ndarray, data_hash: str,
                 cfg: DatasetConfig = DatasetConfig(), dt: float = 0.02) -> None:
        self.td, self.collectors, self.cfg, self.dt = td, collectors, cfg, dt
        self.data_hash = data_hash
        self.episode_keys = episode_keys
        self.obs_dim = int(td["observation"].shape[1])
        split_of_traj = _split_of(list(episode_keys), cfg)
        row_split = split_of_traj[td["episode"].numpy()]
        self.index: dict[str, Tensor] = {}
        for i, name in enumerate(SPLITS):
            rows = np.flatnonzero(row_split == i)
            if name == "train" and cfg.max_transitions is not None:
                rows = self._cap(rows, cfg.max_transitions)
            self.index[name] = torch.as_tensor(rows, dtype=torch.int64)
        if len(self.index["train"]) == 0:
            raise UserError("no training episodes (data set too small for the split)")
        self.stats = self._stats()

    @classmethod
    def from_columns(cls, cols: Mapping[str, np.ndarray], cfg: DatasetConfig = DatasetConfig(),
                     data_hash: str | None = None, dt: float = 0.02) -> OfflineDataset:
        """Build from a dict of transition columns (archive reader output or :func:`columns_from_env`)."""
        td, collectors, keys = build_tensordict(cols)
        return cls(td, collectors, keys, data_hash or columns_hash(cols), cfg, dt)

    @classmethod
    def from_archive(cls, archive: Path, cfg: DatasetConfig = DatasetConfig(), max_rows: int | None = None,
                     dt: float = 0.02, select: CollectorSelection | None = None) -> OfflineDataset:
        """Build from ``runs/<id>`` (MCAP segments), one segment, or an ``.npz`` of columns (of the
        collectors ``select`` names, default all)."""
        cols, data_hash = load_columns(Path(archive), max_rows, select)
        return cls.from_columns(cols, cfg, data_hash, dt)

    def _cap(self, rows: np.ndarray, cap: int) -> np.ndarray:
        """First ``cap`` training rows taking trajectories in hash order (last one truncated)."""
        traj = self.td["episode"].numpy()[rows]
        keys = self.episode_keys
        uniq = np.unique(traj)
        prio = sorted(uniq, key=lambda e: hashlib.sha256(f"cap/{keys[e]}".encode()).digest())
        by_traj = {e: rows[traj == e] for e in uniq}
        out, total = [], 0
        for e in prio:
            take = by_traj[e][: cap - total]
            out.append(take)
            total += len(take)
            if total >= cap:
                break
        return np.sort(np.concatenate(out))

    # ------------------------------------------------------------------ views
    def split(self, name: str) -> TensorDict:
        """The rows of split ``name`` (``train``, ``val``, ``test``), a TensorDict [n_split]."""
        if name not in self.index:
            raise KeyError(f"unknown split {name!r}; choose one of {SPLITS}")
        return self.td[self.index[name]]

    def __len__(self) -> int:
        return int(self.td.batch_size[0])

    def num_episodes(self, name: str | None = None) -> int:
        """Number of trajectories in a split (or overall)."""
        ep = self.td["episode"] if name is None else self.td["episode"][self.index[name]]
        return int(torch.unique(ep).numel())

    def _stats(self) -> dict[str, Tensor]:
        tr = self.split("train")
        stats = dict(compute_stats(dynamics_batch(tr, "lnn_fd"), self.dt))
        u_std = stats["u_std"]
        # tau_std (inverse-dynamics loss scale, all 18 rows): joint rows std(u); base rows have no
        # applied torque, so they get the mean joint std (a common unit for the residual).
        stats["tau_std"] = torch.cat([u_std.mean().repeat(N_Q - N_U), u_std])
        for k, v in compute_stats(dynamics_batch(tr, "lnn_com"), self.dt).items():
            stats[f"com_{k}"] = v
        for key, name in (("observation", "obs"), ("action", "act"), (("next", "reward"), "reward")):
            x = tr[key].float()
            stats[f"{name}_mean"] = x.mean(0)
            stats[f"{name}_std"] = x.std(0).clamp_min(1e-3) if len(x) > 1 else torch.ones_like(x[0])
        return stats

    def model_stats(self, variant: str) -> dict[str, Tensor]:
        """``set_normalization`` input for a dynamics variant (CoM keys for ``lnn_com``). A variant whose
        network sees the action itself (``bnn_act``) gets the action's statistics as ``u_*``; the
        PD-law variants keep the torque's (their networks see the law's torque)."""
        if variant == "lnn_com":
            return {k[4:]: v for k, v in self.stats.items() if k.startswith("com_")}
        out = {k: v for k, v in self.stats.items() if not k.startswith("com_")}
        from learners.registry import ACT_OVERRIDES, input_of

        if input_of(variant) == "action" and ACT_OVERRIDES.get(variant, {}).get("actuator", "none") == "none":
            out["u_mean"], out["u_std"] = self.stats["act_mean"], self.stats["act_std"]
        return out

    # ------------------------------------------------------------------ buffers
    def replay_buffer(
        self,
        name: str = "train",
        batch_size: int = 256,
        horizon: int | None = None,
        rank: int = 0,
        world_size: int = 1,
        memmap_dir: Path | None = None,
    ) -> TensorDictReplayBuffer:
        """A TorchRL replay buffer over one split.

        Args:
            name: split.
            batch_size: transitions per sample (with ``horizon``: ``batch_size // horizon`` windows).
            horizon: if given, sample windows of ``horizon`` consecutive transitions of one trajectory
                with :class:`SliceSampler` (``strict_length``: shorter trajectories are never sampled);
                ``sample()`` then returns ``[num_windows * horizon]`` rows, reshape with
                ``.reshape(-1, horizon)``.
            rank, world_size: DDP shard; rank r keeps the trajectories ``e`` with ``e % world == r``.
            memmap_dir: ``LazyMemmapStorage`` directory (default ``cfg.memmap_dir``; None: in RAM).

        Returns:
            a ``TensorDictReplayBuffer`` already filled with the split's rows.
        """
        td = self.split(name)
        if world_size > 1:
            td = td[td["episode"] % world_size == rank]
        if len(td) == 0:
            raise UserError(f"split {name!r} (rank {rank}/{world_size}) is empty")
        n = int(td.batch_size[0])
        mdir = memmap_dir if memmap_dir is not None else self.cfg.memmap_dir
        if mdir is not None:
            sub = Path(mdir) / f"{name}-r{rank}-h{horizon or 1}"
            storage: Any = LazyMemmapStorage(n, scratch_dir=str(sub), existsok=True)
        else:
            storage = LazyTensorStorage(n)
        if horizon is None:
            sampler: Any = RandomSampler()
            bs = batch_size
        else:
            if horizon < 1:
                raise UserError("horizon must be >= 1")
            sampler = SliceSampler(slice_len=horizon, traj_key="episode", strict_length=True,
                                   cache_values=True, truncated_key=None)
            bs = max(1, batch_size // horizon) * horizon
        rb = TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=bs)
        rb.extend(td)
        return rb

    def windows(self, name: str, horizon: int, stride: int | None = None, max_windows: int | None = None) -> TensorDict:
        """Deterministic, non-overlapping (by default) windows of ``horizon`` steps of one split.

        Returns a TensorDict [num_windows, horizon] (every window inside one trajectory), taking
        windows from each trajectory start at multiples of ``stride`` (default ``horizon``).
        """
        stride = stride or horizon
        rows = self.index[name].numpy()
        ep = self.td["episode"].numpy()[rows]
        starts: list[int] = []
        bounds = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1], True])
        for a, b in itertools.pairwise(bounds):
            starts.extend(range(a, b - horizon + 1, stride))
        if max_windows is not None and len(starts) > max_windows:
            pick = np.linspace(0, len(starts) - 1, max_windows).round().astype(int)
            starts = [starts[i] for i in pick]
        if not starts:
            raise UserError(f"no {horizon}-step windows in split {name!r}")
        idx = rows[np.asarray(starts)[:, None] + np.arange(horizon)[None, :]]
        return self.td[torch.as_tensor(idx)]


# ----------------------------------------------------------------------------- model batches


def split_state(state: Tensor) -> tuple[Tensor, Tensor]:
    """``[q, qd]`` Shape (..., 2n) -> ``(q, qd)`` each Shape (..., n)."""
    n = state.shape[-1] // 2
    return state[..., :n], state[..., n:]


def com_context(td: TensorDict) -> Tensor:
    """``lnn_com``'s context u: joint angles, joint velocities and torques, Shape (..., 36)."""
    q, qd = split_state(td["state"])
    return torch.cat([q[..., 6:], qd[..., 6:], td["torque"]], dim=-1)


def input_column(variant: str) -> str:
    """The data set column a full-state dynamics variant is fed as ``u``: ``"torque"`` or ``"action"``."""
    from learners.registry import input_of

    return "action" if input_of(variant) == "action" else "torque"


def dynamics_batch(td: TensorDict, variant: str) -> DynamicsBatch:
    """A :class:`DynamicsBatch` for ``variant`` from rows of the data set (any batch shape -> flat).

    Full-state variants: ``q, qd`` canonical (18), ``u`` = what the variant is registered to take
    (:func:`learners.registry.input_of`: the logged torques or the logged actions, 12), ``qdd`` measured,
    ``foot_force`` (12, heading frame) when the data set has it.
    ``lnn_com``: ``q, qd`` = CoM pose / twist (6 each), ``u`` = :func:`com_context` (36), no qdd.
    """
    td = td.reshape(-1)
    if variant == "lnn_com":
        x, xn = td["com"].float(), td["next", "com"].float()
        return DynamicsBatch(x[:, :6], x[:, 6:], com_context(td).float(), xn[:, :6], xn[:, 6:])
    q, qd = split_state(td["state"].float())
    qn, qdn = split_state(td["next", "state"].float())
    ff = td.get("foot_force", None)
    return DynamicsBatch(q, qd, td[input_column(variant)].float(), qn, qdn, td["qdd"].float(),
                         None if ff is None else ff.float())


__all__ = [
    "SPLITS",
    "DatasetConfig",
    "OfflineDataset",
    "archive_files",
    "build_tensordict",
    "columns_hash",
    "com_context",
    "dynamics_batch",
    "input_column",
    "load_columns",
    "save_columns",
    "split_state",
]
