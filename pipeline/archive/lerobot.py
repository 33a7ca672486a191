"""``loco export RUN --format lerobot``: a LeRobot-style dataset (v2.1 layout), one Parquet file per episode.

Layout under ``<out>`` (default ``<run>/lerobot``)::

    meta/info.json        codebase_version, robot_type "unitree_go1", fps 50, totals, data_path, features
    meta/episodes.jsonl   {"episode_index", "tasks", "length", "collector_id", "episode_id"} per line
    meta/tasks.jsonl      {"task_index": 0, "task": ...}
    meta/stats.json       per feature: mean, std, min, max (per element), count
    data/chunk-000/episode_000000.parquet ...

Each episode is one ``(collector_id, episode_id)`` of the run, rows sorted by step. Features carry
``dtype``, ``shape``, ``names`` (per element) and ``units`` (per element, from :data:`schemas.FIELDS`)
both in ``info.json`` and in each Parquet file's schema metadata (``loco.features``). Columns
follow LeRobot's naming: ``observation.state`` (the policy observation), ``observation.qpos``,
``observation.qvel``, ``observation.tau``, ``observation.foot_force``, ``observation.foot_contact``,
``observation.command``, ``action``, ``next.reward``, ``next.done``, ``next.terminated``,
``next.truncated``, ``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``.
"""

from __future__ import annotations

import json
import shutil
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

__all__ = ["CODEBASE_VERSION", "FPS", "export_lerobot", "feature_specs"]

CODEBASE_VERSION = "v2.1"
FPS = 50
"""Control rate of the recordings (ctrl_dt 0.02 s)."""
CHUNK_SIZE = 1000
TASK = "track the commanded base velocity (vx, vy, wz) on flat ground"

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


def feature_specs(obs_dim: int) -> dict[str, dict[str, Any]]:
    """LeRobot ``features`` of a run with observation width ``obs_dim``: source column, dtype, shape,
    names and units of each."""
    extra = obs_dim - len(_BASE_OBS)
    obs_names = _BASE_OBS[:obs_dim] + [f"extra.{i}" for i in range(max(extra, 0))]
    obs_units = _BASE_OBS_UNITS[:obs_dim] + ["-"] * max(extra, 0)

    def spec(source: str | None, dtype: str, names: list[str], units: list[str]) -> dict[str, Any]:
        doc = FIELDS_BY_NAME[source].doc if source in FIELDS_BY_NAME else ""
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
        "next.done": spec(None, "bool", ["done"], ["-"]),
        "next.terminated": spec("terminated", "bool", ["terminated"], ["-"]),
        "next.truncated": spec("truncated", "bool", ["truncated"], ["-"]),
        "timestamp": spec("sim_time", "float32", ["timestamp"], ["s"]),
        "frame_index": spec("step", "int64", ["frame_index"], ["-"]),
        "episode_index": spec(None, "int64", ["episode_index"], ["-"]),
        "index": spec(None, "int64", ["index"], ["-"]),
        "task_index": spec(None, "int64", ["task_index"], ["-"]),
    }


def _column(values: np.ndarray, dtype: str) -> pa.Array:
    arr = np.ascontiguousarray(values.astype(np.bool_ if dtype == "bool" else dtype))
    if arr.ndim == 1:
        return pa.array(arr)
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])


def _stats(values: np.ndarray) -> dict[str, Any]:
    x = values.astype(np.float64).reshape(len(values), -1)
    return {"mean": x.mean(0).tolist(), "std": x.std(0).tolist(), "min": x.min(0).tolist(),
            "max": x.max(0).tolist(), "count": [len(x)]}


def export_lerobot(path: Path | str, out: Path | str | None = None, *, overwrite: bool = False,
                   strict: bool = True, progress: bool = False) -> dict[str, Any]:
    """Write the run at ``path`` as a LeRobot-style dataset; returns ``{"out", "episodes", "frames"}``.

    Written under a temporary name and renamed into place when complete.
    """
    run = open_run(path, strict=strict)
    base = run.path if run.path.is_dir() else run.path.parent
    out_dir = Path(out) if out is not None else base / "lerobot"
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise ArchiveError(f"{out_dir} exists and is not empty (pass --overwrite to replace it)")
    sources = sorted({s["source"] for s in feature_specs(42).values() if s["source"]} | {"episode_id"})
    cols = run.read_columns([*sources, "collector_id"])
    n = len(cols["episode_id"])
    if n == 0:
        raise ArchiveError(f"{run.path} holds no transition batch")
    obs_dim = int(cols["obs"].shape[1])
    features = feature_specs(obs_dim)
    collector = np.asarray(cols["collector_id"]).astype(str)
    order = np.lexsort((cols["step"], cols["episode_id"], collector))
    keys = np.stack([collector[order], cols["episode_id"][order].astype(str)], 1)
    starts = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)])
    ends = np.r_[starts[1:], n]
    staging = out_dir.with_name(f".{out_dir.name}.partial")
    shutil.rmtree(staging, ignore_errors=True)
    (staging / "meta").mkdir(parents=True)
    meta = {b"loco.run_id": (run.run_id or base.name).encode(),
            b"loco.features": json.dumps({k: {kk: v[kk] for kk in ("names", "units", "shape")}
                                          for k, v in features.items()}).encode(),
            b"loco.joint_names": json.dumps(_JOINTS).encode()}
    episodes, index, frames_all = [], 0, {k: [] for k in features}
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
            values["episode_index"] = np.full(length, e, np.int64)
            values["index"] = np.arange(index, index + length, dtype=np.int64)
            values["task_index"] = np.zeros(length, np.int64)
            index += length
            table = pa.table({name: _column(values[name], features[name]["dtype"]) for name in features})
            file = staging / "data" / f"chunk-{e // CHUNK_SIZE:03d}" / f"episode_{e:06d}.parquet"
            file.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table.replace_schema_metadata(meta), file)
            episodes.append({"episode_index": e, "tasks": [TASK], "length": length,
                             "collector_id": str(keys[a, 0]), "episode_id": int(keys[a, 1])})
            for name in features:
                frames_all[name].append(values[name])
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": "unitree_go1", "fps": FPS,
            "total_episodes": len(episodes), "total_frames": index, "total_tasks": 1, "total_videos": 0,
            "total_chunks": (len(episodes) - 1) // CHUNK_SIZE + 1, "chunks_size": CHUNK_SIZE,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": None,
            "features": {k: {kk: v[kk] for kk in ("dtype", "shape", "names", "units", "description")}
                         for k, v in features.items()},
            "loco": {"run_id": run.run_id, "obs_dim": obs_dim, "source": str(run.path)},
        }
        stats = {name: _stats(np.concatenate(parts)) for name, parts in frames_all.items()}
        (staging / "meta" / "info.json").write_text(json.dumps(info, indent=2) + "\n")
        (staging / "meta" / "stats.json").write_text(json.dumps(stats) + "\n")
        (staging / "meta" / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in episodes))
        (staging / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": TASK}) + "\n")
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if out_dir.exists():
        shutil.rmtree(out_dir)
    staging.rename(out_dir)
    return {"out": str(out_dir), "episodes": len(episodes), "frames": index}
