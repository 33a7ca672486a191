"""``loco export RUN --format lerobot``: a LeRobot dataset in the v3.0 layout (what LeRobot >= 0.5 reads).

Layout under ``<out>`` (default ``<run>/lerobot``)::

    meta/info.json                              codebase_version "v3.0", robot_type "unitree_go1", fps 50,
                                                totals, chunk/file settings, path templates, features
    meta/stats.json                             per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    meta/tasks.parquet                          the task strings (pandas index ``task``) and ``task_index``
    meta/episodes/chunk-000/file-000.parquet    one row per episode: episode_index, tasks, length, where its
                                                frames lie (data/chunk_index, data/file_index,
                                                dataset_from_index, dataset_to_index), its own stats
                                                (``stats/<feature>/<stat>``) and where it came from
                                                (``loco/collector_id``, ``loco/episode_id``, ``loco/first_step``,
                                                ``loco/policy_id``)
    meta/loco.json                              the source run: run id, path, obs_dim, collectors, joint names
    data/chunk-000/file-000.parquet ...         every frame, episode after episode, one row group per episode;
                                                a new file once a file holds ``data_files_size_in_mb``

Each LeRobot episode is one ``(collector_id, episode_id)`` of the run with consecutive steps, rows sorted by
step: ``frame_index`` counts from 0 and ``timestamp = frame_index / fps``, which is what LeRobot's
``delta_timestamps`` windows rely on. Where a batch is missing (a gap in the steps), the episode is split
in two at the gap, so no window ever spans lost frames; a row recorded twice (a batch stored twice) is
written once. Features carry ``dtype``, ``shape``, ``names`` (per element) and ``units`` (per element,
from :data:`schemas.FIELDS`) in ``info.json``. Columns follow LeRobot's naming: ``observation.state``
(the policy observation), ``observation.qpos``, ``observation.qvel``, ``observation.tau``,
``observation.foot_force``, ``observation.foot_contact``, ``observation.command``, ``action``,
``next.reward``, ``next.done``, ``next.terminated``, ``next.truncated`` and LeRobot's own ``timestamp``,
``frame_index``, ``episode_index``, ``index``, ``task_index``.

Checked with the real LeRobot (``LeRobotDataset``, a ``DataLoader``, ``delta_timestamps``) and
``lerobot-doctor`` in ``tests/interop/test_lerobot_real.py``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.sim import go1_constants as go1
from schemas import FIELDS_BY_NAME

__all__ = ["CODEBASE_VERSION", "FPS", "QUANTILES", "episode_stats", "export_lerobot", "feature_specs"]

CODEBASE_VERSION = "v3.0"
FPS = 50
"""Control rate of the recordings (ctrl_dt 0.02 s)."""
CHUNK_SIZE = 1000
"""Files per chunk folder (LeRobot's ``chunks_size``)."""
DATA_FILE_MB = 100
"""A data file is closed once it holds this many MiB (LeRobot's ``data_files_size_in_mb``)."""
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
"""The quantiles LeRobot's stats carry (``q01`` ... ``q99``)."""
TASK = "track the commanded base velocity (vx, vy, wz) on flat ground"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"

_JOINTS = list(go1.JOINT_NAMES)
_BASE_OBS = ([f"joint_pos.{j}" for j in _JOINTS] + [f"joint_vel.{j}" for j in _JOINTS]
             + ["gravity.x", "gravity.y", "gravity.z"] + [f"prev_action.{j}" for j in _JOINTS]
             + ["command.vx", "command.vy", "command.wz"])
_BASE_OBS_UNITS = ["rad"] * 12 + ["rad/s"] * 12 + ["-"] * 3 + ["-"] * 12 + ["m/s", "m/s", "rad/s"]
_QPOS = ["base.x", "base.y", "base.z", "base.qw", "base.qx", "base.qy", "base.qz", *_JOINTS]
_QPOS_UNITS = ["m"] * 3 + ["-"] * 4 + ["rad"] * 12
_QVEL = ["base.vx", "base.vy", "base.vz", "base.wx", "base.wy", "base.wz", *_JOINTS]
_QVEL_UNITS = ["m/s"] * 3 + ["rad/s"] * 3 + ["rad/s"] * 12
_FEET = list(go1.LEGS)
_FORCE = [f"{foot}.{a}" for foot in _FEET for a in "xyz"]
_ORIGIN = ("collector_id", "episode_id", "first_step", "policy_id")
"""``loco/<name>`` columns of the episodes table: where each episode came from."""


def feature_specs(obs_dim: int) -> dict[str, dict[str, Any]]:
    """LeRobot ``features`` of a run with observation width ``obs_dim``: source column, dtype, shape,
    names and units of each (scalars have shape ``[1]``, as LeRobot's own)."""
    extra = obs_dim - len(_BASE_OBS)
    obs_names = _BASE_OBS[:obs_dim] + [f"extra.{i}" for i in range(max(extra, 0))]
    obs_units = _BASE_OBS_UNITS[:obs_dim] + ["-"] * max(extra, 0)

    def spec(source: str | None, dtype: str, names: list[str], units: list[str], doc: str = "") -> dict[str, Any]:
        doc = FIELDS_BY_NAME[source].doc if source in FIELDS_BY_NAME else doc
        return {"source": source, "dtype": dtype, "shape": [len(names)], "names": names, "units": units,
                "description": doc}

    return {
        "observation.state": spec("obs", "float32", obs_names, obs_units),
        "observation.qpos": spec("qpos", "float32", _QPOS, _QPOS_UNITS),
        "observation.qvel": spec("qvel", "float32", _QVEL, _QVEL_UNITS),
        "observation.tau": spec("tau", "float32", _JOINTS, ["N m"] * 12),
        "observation.foot_force": spec("foot_force", "float32", _FORCE, ["N"] * 12),
        "observation.foot_contact": spec("foot_contact", "bool", _FEET, ["-"] * 4),
        "observation.command": spec("command", "float32", ["vx", "vy", "wz"], ["m/s", "m/s", "rad/s"]),
        "action": spec("action", "float32", _JOINTS, ["action units (x ACTION_SCALE rad offset)"] * 12),
        "next.reward": spec("reward", "float32", ["reward"], ["-"]),
        "next.done": spec(None, "bool", ["done"], ["-"], "terminated or truncated after this step"),
        "next.terminated": spec("terminated", "bool", ["terminated"], ["-"]),
        "next.truncated": spec("truncated", "bool", ["truncated"], ["-"]),
        "timestamp": spec(None, "float32", ["timestamp"], ["s"], "frame_index / fps: time since the episode's "
                          "first frame"),
        "frame_index": spec(None, "int64", ["frame_index"], ["-"], "index of the frame within its episode"),
        "episode_index": spec(None, "int64", ["episode_index"], ["-"], "index of the episode in this dataset"),
        "index": spec(None, "int64", ["index"], ["-"], "index of the frame in this dataset"),
        "task_index": spec(None, "int64", ["task_index"], ["-"], "row of meta/tasks.parquet"),
    }


def _column(values: np.ndarray, dtype: str) -> pa.Array:
    arr = np.ascontiguousarray(values.astype(np.bool_ if dtype == "bool" else dtype))
    if arr.ndim == 1:
        return pa.array(arr)
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])


def episode_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's per-feature statistics of ``values`` ``[n]`` or ``[n, d]``: ``min``, ``max``, ``mean``,
    ``std`` (population), ``q01`` ... ``q99`` (each ``[d]``, ``[1]`` for a scalar) and ``count`` ``[1]``."""
    x = values.astype(np.float64).reshape(len(values), -1)
    out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0)}
    for q, row in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0)):
        out[f"q{round(q * 100):02d}"] = row
    out["count"] = np.array([len(x)], np.int64)
    return out


def _aggregate(parts: list[dict[str, np.ndarray]], values: np.ndarray) -> dict[str, np.ndarray]:
    """The dataset's stats of one feature: exact over all its frames (``values``), same keys as an episode's."""
    out = episode_stats(values)
    assert int(out["count"][0]) == sum(int(p["count"][0]) for p in parts)
    return out


def _pieces(collector: np.ndarray, episode: np.ndarray, env: np.ndarray, step: np.ndarray,
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Row order, piece starts and ends, and the number of duplicate rows left out.

    Rows are sorted by (collector, episode, step); a row whose (collector, episode, env, step) equals the
    previous one's is a duplicate and dropped; a new piece starts where the key changes or the step is
    not the previous step + 1."""
    order = np.lexsort((env, step, episode, collector))
    c, e, s, v = collector[order], episode[order], step[order], env[order]
    same = np.r_[False, (c[1:] == c[:-1]) & (e[1:] == e[:-1])]
    dup = same & np.r_[False, (s[1:] == s[:-1]) & (v[1:] == v[:-1])]
    order, c, e, s = order[~dup], c[~dup], e[~dup], s[~dup]
    follows = np.r_[False, (c[1:] == c[:-1]) & (e[1:] == e[:-1]) & (s[1:] == s[:-1] + 1)]
    starts = np.flatnonzero(~follows)
    ends = np.r_[starts[1:], len(order)]
    return order, starts, ends, int(dup.sum())


def _tasks_table() -> pa.Table:
    """``meta/tasks.parquet`` as pandas writes it: the task string is the (named) index, so
    ``pandas.read_parquet`` gives LeRobot's ``tasks`` frame (index ``task``, column ``task_index``)."""
    pandas_meta = {
        "index_columns": ["task"], "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0",
    }
    table = pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([TASK], pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


class _RollingParquet:
    """Parquet files under a ``chunk-XXX/file-YYY`` template: one row group per :meth:`write`, a new file
    once the open one holds ``limit_bytes`` (Arrow bytes) and a new chunk folder every ``chunk_size``
    files, as LeRobot's writer does."""

    def __init__(self, root: Path, template: str, limit_bytes: int, chunk_size: int) -> None:
        self.root, self.template, self.limit, self.chunk_size = root, template, limit_bytes, chunk_size
        self.chunk = self.file = 0
        self.writer: pq.ParquetWriter | None = None
        self.held = 0
        self.files = 0

    def write(self, table: pa.Table) -> tuple[int, int]:
        """Append ``table`` as one row group; returns its ``(chunk_index, file_index)``."""
        if self.writer is not None and self.held >= self.limit:
            self.close()
            self.file += 1
            if self.file >= self.chunk_size:
                self.chunk, self.file = self.chunk + 1, 0
        if self.writer is None:
            path = self.root / self.template.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, table.schema, compression="snappy")
            self.held = 0
            self.files += 1
        self.writer.write_table(table, row_group_size=max(table.num_rows, 1))
        self.held += table.nbytes
        return self.chunk, self.file

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def export_lerobot(path: Path | str, out: Path | str | None = None, *, overwrite: bool = False,
                   strict: bool = True, progress: bool = False, collectors: Iterable[str] | None = None,
                   data_file_mb: float = DATA_FILE_MB, chunk_size: int = CHUNK_SIZE) -> dict[str, Any]:
    """Write the run at ``path`` as a LeRobot v3.0 dataset.

    Args:
        path: run folder or segment.
        out: dataset folder (default ``<run>/lerobot``); written under a temporary name and renamed into
            place when complete.
        collectors: only these collector ids (default all).
        data_file_mb: close a data file once it holds this many MiB (LeRobot's ``data_files_size_in_mb``).
        chunk_size: files per chunk folder.

    Returns:
        ``{"out", "episodes", "frames", "files", "split_at_gaps", "duplicates_dropped"}``.
    """
    if data_file_mb <= 0 or chunk_size < 1:
        raise ArchiveError("data_file_mb must be > 0 and chunk_size >= 1")
    run = open_run(path, strict=strict)
    base = run.path if run.path.is_dir() else run.path.parent
    out_dir = Path(out) if out is not None else base / "lerobot"
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())) and not overwrite:
        raise ArchiveError(f"{out_dir} exists and is not empty (pass --overwrite to replace it)")
    sources = sorted({s["source"] for s in feature_specs(42).values() if s["source"]}
                     | {"episode_id", "env_id", "step"})
    cols = run.read_columns([*sources, "collector_id", "seq"], collectors)
    n = len(cols["episode_id"])
    if n == 0:
        raise ArchiveError(f"{run.path} holds no transition batch")
    obs_dim = int(cols["obs"].shape[1])
    features = feature_specs(obs_dim)
    collector = np.asarray(cols["collector_id"]).astype(str)
    policy = _policy_of_rows(run, collectors, collector, cols["seq"])
    order, starts, ends, dups = _pieces(collector, cols["episode_id"], cols["env_id"], cols["step"])
    pieces_per_episode = {}
    for a in starts:
        key = (collector[order[a]], int(cols["episode_id"][order[a]]))
        pieces_per_episode[key] = pieces_per_episode.get(key, 0) + 1
    split = sum(v - 1 for v in pieces_per_episode.values())
    staging = out_dir.with_name(f".{out_dir.name}.partial")
    shutil.rmtree(staging, ignore_errors=True)
    (staging / "meta").mkdir(parents=True)
    data = _RollingParquet(staging, DATA_PATH, int(data_file_mb * 2**20), chunk_size)
    episodes: list[dict[str, Any]] = []
    stats_parts: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in features}
    index = 0
    try:
        for e, (a, b) in enumerate(tqdm(list(zip(starts, ends)), desc="export lerobot", unit="episode",
                                        disable=None if progress else True)):
            rows = order[a:b]
            length = len(rows)
            values: dict[str, np.ndarray] = {}
            for name, spec in features.items():
                if spec["source"] is not None:
                    values[name] = np.asarray(cols[spec["source"]])[rows]
            values["next.done"] = values["next.terminated"] | values["next.truncated"]
            values["frame_index"] = np.arange(length, dtype=np.int64)
            values["timestamp"] = (values["frame_index"] / FPS).astype(np.float32)
            values["episode_index"] = np.full(length, e, np.int64)
            values["index"] = np.arange(index, index + length, dtype=np.int64)
            values["task_index"] = np.zeros(length, np.int64)
            table = pa.table({name: _column(values[name], features[name]["dtype"]) for name in features})
            chunk_index, file_index = data.write(table)
            record: dict[str, Any] = {
                "episode_index": e, "tasks": [TASK], "length": length,
                "data/chunk_index": chunk_index, "data/file_index": file_index,
                "dataset_from_index": index, "dataset_to_index": index + length,
                "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                "loco/collector_id": str(collector[rows[0]]), "loco/episode_id": int(cols["episode_id"][rows[0]]),
                "loco/first_step": int(cols["step"][rows[0]]), "loco/policy_id": policy[rows[0]],
            }
            for name in features:
                st = episode_stats(values[name])
                stats_parts[name].append(st)
                for key, v in st.items():
                    record[f"stats/{name}/{key}"] = v
            episodes.append(record)
            index += length
        data.close()
        _write_episodes(staging, episodes)
        stats = {name: _aggregate(stats_parts[name], _all_values(name, cols, order, starts, ends, features))
                 for name in features}
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": "unitree_go1", "fps": FPS,
            "total_episodes": len(episodes), "total_frames": index, "total_tasks": 1,
            "chunks_size": chunk_size, "data_files_size_in_mb": max(1, round(data_file_mb)),
            "video_files_size_in_mb": 200, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH, "video_path": None,
            "features": {k: {kk: v[kk] for kk in ("dtype", "shape", "names", "units", "description")}
                         for k, v in features.items()},
        }
        loco = {"run_id": run.run_id or base.name, "source": str(run.path), "obs_dim": obs_dim,
                "collectors": sorted(set(collector.tolist())), "joint_names": _JOINTS, "feet": _FEET,
                "ctrl_dt": 1.0 / FPS, "split_at_gaps": split, "duplicates_dropped": dups,
                "sources": {k: v["source"] for k, v in features.items()}}
        (staging / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
        (staging / "meta" / "stats.json").write_text(json.dumps(
            {name: {k: v.tolist() for k, v in st.items()} for name, st in stats.items()}, indent=1) + "\n")
        pq.write_table(_tasks_table(), staging / "meta" / "tasks.parquet")
        (staging / "meta" / "loco.json").write_text(json.dumps(loco, indent=2) + "\n")
    except BaseException:
        data.close()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if out_dir.is_dir():
        shutil.rmtree(out_dir)
    elif out_dir.exists():
        out_dir.unlink()
    staging.rename(out_dir)
    return {"out": str(out_dir), "episodes": len(episodes), "frames": index, "files": data.files,
            "split_at_gaps": split, "duplicates_dropped": dups}


def _policy_of_rows(run: Any, collectors: Iterable[str] | None, collector: np.ndarray, seq: np.ndarray) -> list[str]:
    """Per row: the ``policy_id`` of its batch (from the batch headers, read without the payload values)."""
    by_batch: dict[tuple[str, int], str] = {}
    for record in run.iter_batch_records(collectors, validate=False):
        by_batch[(record.header.collector_id, record.header.seq)] = record.header.policy_id
    return [by_batch.get((c, int(s)), "") for c, s in zip(collector.tolist(), seq.tolist())]


def _all_values(name: str, cols: dict[str, np.ndarray], order: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                features: dict[str, dict[str, Any]]) -> np.ndarray:
    """All exported frames of feature ``name`` in dataset order (for the dataset-wide stats)."""
    source = features[name]["source"]
    if source is not None:
        return np.asarray(cols[source])[order]
    lengths = ends - starts
    if name == "next.done":
        return np.asarray(cols["terminated"])[order] | np.asarray(cols["truncated"])[order]
    if name in ("frame_index", "timestamp"):
        frame = np.concatenate([np.arange(n, dtype=np.int64) for n in lengths])
        return (frame / FPS).astype(np.float32) if name == "timestamp" else frame
    if name == "episode_index":
        return np.repeat(np.arange(len(lengths), dtype=np.int64), lengths)
    if name == "index":
        return np.arange(int(lengths.sum()), dtype=np.int64)
    return np.zeros(int(lengths.sum()), np.int64)  # task_index


def _write_episodes(staging: Path, episodes: list[dict[str, Any]]) -> None:
    """``meta/episodes/chunk-000/file-000.parquet``: one row per episode (stats as fixed-size lists)."""
    columns: dict[str, pa.Array] = {}
    for key in episodes[0]:
        values = [e[key] for e in episodes]
        first = values[0]
        if key == "tasks":
            columns[key] = pa.array(values, pa.list_(pa.string()))
        elif isinstance(first, np.ndarray):
            arr = np.stack(values)
            scalar = pa.int64() if arr.dtype.kind in "iu" else pa.float64()
            columns[key] = pa.array(arr.tolist(), pa.list_(scalar))
        elif isinstance(first, str):
            columns[key] = pa.array(values, pa.string())
        else:
            columns[key] = pa.array(values, pa.int64())
    file = staging / EPISODES_PATH.format(chunk_index=0, file_index=0)
    file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), file)
