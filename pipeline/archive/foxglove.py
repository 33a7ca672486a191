"""``loco export RUN --format foxglove``: the robots' pose, joints and contacts as Foxglove channels.

Writes one MCAP file (``<run>/foxglove/<run_id>.mcap``, JSON messages with JSON-schema schemas) that
opens in Foxglove without a plugin. Per collector ``C`` and robot ``k`` (topic prefix
``/loco/C/env<k>``):

================== ========================== ==================================================
topic              schema                     content
================== ========================== ==================================================
``…/base_tf``      ``foxglove.FrameTransform`` ``world`` -> ``C/env<k>/trunk`` (base position, quaternion)
``…/base_pose``    ``foxglove.PoseInFrame``    the same pose in frame ``world``
``…/joints``       ``loco.JointState``         12 joint names, angles (rad), velocities (rad/s), torques (N m)
``…/contacts``     ``loco.FootContacts``       feet FL FR RL RR: contact flags, forces (N, world)
================== ========================== ==================================================

The two ``foxglove.*`` schemas are the published ones (``pipeline/archive/foxglove_schemas``, copied
from github.com/foxglove/schemas); the two ``loco.*`` ones are plain JSON schemas of the same files.
Message time: a batch's rows of one robot end at the batch's creation time and step back by the
control period (0.02 s), so each robot's messages are evenly spaced in time.

Written as an export rather than by the recorder: recording keeps its Arrow-only write path (its
throughput is unchanged); this export costs one pass over the run (measured in docs/interop.md).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from mcap.writer import CompressionType, Writer

from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.provenance import package_path
from pipeline.sim import go1_constants as go1
from schemas import BatchHeader, to_numpy

__all__ = ["SCHEMAS", "TOPICS", "export_foxglove", "messages_of_batch", "schema_text"]

SCHEMAS: dict[str, str] = {
    "base_tf": "foxglove.FrameTransform",
    "base_pose": "foxglove.PoseInFrame",
    "joints": "loco.JointState",
    "contacts": "loco.FootContacts",
}
"""Topic suffix -> schema name."""
TOPICS = tuple(SCHEMAS)
CTRL_DT_NS = 20_000_000
"""Control period (0.02 s), spacing of one robot's messages."""
_FILES = {"foxglove.FrameTransform": "FrameTransform.json", "foxglove.PoseInFrame": "PoseInFrame.json",
          "loco.JointState": "JointState.json", "loco.FootContacts": "FootContacts.json"}


def schema_text(name: str) -> bytes:
    """The JSON schema of ``name`` as shipped in ``pipeline/archive/foxglove_schemas``."""
    return package_path("pipeline.archive", "foxglove_schemas", _FILES[name]).read_bytes()


def _time(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _row_times(env: np.ndarray, created_ns: int) -> np.ndarray:
    """Per row: the batch's creation time minus (rows of that robot still to come) x the control period."""
    times = np.empty(len(env), dtype=np.int64)
    for k in np.unique(env):
        rows = np.flatnonzero(env == k)
        times[rows] = created_ns - (len(rows) - 1 - np.arange(len(rows))) * CTRL_DT_NS
    return times


def messages_of_batch(header: BatchHeader, batch: pa.RecordBatch) -> Iterator[tuple[str, str, int, dict[str, Any]]]:
    """``(topic, schema name, time ns, message)`` for every row of a transition batch, 4 per row."""
    cols = to_numpy(batch)
    env = cols["env_id"].astype(np.int64)
    times = _row_times(env, header.created_unix_ns)
    qpos, qvel, tau = cols["qpos"].astype(float), cols["qvel"].astype(float), cols["tau"].astype(float)
    force, contact = cols["foot_force"].astype(float).reshape(-1, 4, 3), cols["foot_contact"].astype(bool)
    joints = list(go1.JOINT_NAMES)
    feet = list(go1.LEGS)
    for i in range(len(env)):
        prefix = f"/loco/{header.collector_id}/env{int(env[i])}"
        stamp = _time(int(times[i]))
        x, y, z = (float(v) for v in qpos[i, 0:3])
        w, qx, qy, qz = (float(v) for v in qpos[i, 3:7])  # MuJoCo wxyz -> Foxglove xyzw
        position = {"x": x, "y": y, "z": z}
        orientation = {"x": qx, "y": qy, "z": qz, "w": w}
        yield (f"{prefix}/base_tf", SCHEMAS["base_tf"], int(times[i]),
               {"timestamp": stamp, "parent_frame_id": "world",
                "child_frame_id": f"{header.collector_id}/env{int(env[i])}/trunk",
                "translation": position, "rotation": orientation})
        yield (f"{prefix}/base_pose", SCHEMAS["base_pose"], int(times[i]),
               {"timestamp": stamp, "frame_id": "world", "pose": {"position": position, "orientation": orientation}})
        yield (f"{prefix}/joints", SCHEMAS["joints"], int(times[i]),
               {"timestamp": stamp, "name": joints, "position": qpos[i, 7:19].tolist(),
                "velocity": qvel[i, 6:18].tolist(), "effort": tau[i].tolist()})
        yield (f"{prefix}/contacts", SCHEMAS["contacts"], int(times[i]),
               {"timestamp": stamp, "name": feet, "contact": contact[i].tolist(),
                "force": [{"x": f[0], "y": f[1], "z": f[2]} for f in force[i].tolist()]})


def export_foxglove(path: Path | str, out: Path | str | None = None, *, overwrite: bool = False,
                    strict: bool = True) -> dict[str, Any]:
    """Write the run at ``path`` as one Foxglove-ready MCAP file; returns ``{"out", "rows", "messages", "topics"}``.

    The file is written under a temporary name and renamed into place when complete.
    """
    run = open_run(path, strict=strict)
    base = run.path if run.path.is_dir() else run.path.parent
    run_id = run.run_id or base.name
    target = Path(out) if out is not None else base / "foxglove" / f"{run_id}.mcap"
    if target.suffix != ".mcap":
        target = target / f"{run_id}.mcap"
    if target.exists() and not overwrite:
        raise ArchiveError(f"{target} exists (pass --overwrite to replace it)")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.partial")
    rows = messages = 0
    channels: dict[str, int] = {}
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(profile="", library="loco export --format foxglove")
            schema_ids = {name: writer.register_schema(name, "jsonschema", schema_text(name))
                          for name in SCHEMAS.values()}
            for header, batch in run.iter_batches():
                rows += batch.num_rows
                for topic, schema, t, msg in messages_of_batch(header, batch):
                    if topic not in channels:
                        channels[topic] = writer.register_channel(topic, "json", schema_ids[schema])
                    writer.add_message(channels[topic], log_time=t, publish_time=t,
                                       data=json.dumps(msg, separators=(",", ":")).encode())
                    messages += 1
            writer.finish()
        if rows == 0:
            raise ArchiveError(f"{run.path} holds no transition batch")
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return {"out": str(target), "rows": rows, "messages": messages, "topics": len(channels)}
