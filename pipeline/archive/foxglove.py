"""``loco export RUN --format foxglove``: the robots as Foxglove channels, a file that plays in sim time.

Writes one MCAP file (``<run>/foxglove/<run_id>.mcap``; with ``--per-robot`` one file per robot in
``<run>/foxglove/``) of JSON messages with JSON-schema schemas, which Foxglove opens without a plugin.
Per collector ``C`` and robot ``k`` (topic prefix ``/loco/C/env<k>``, frames ``C/env<k>/...``):

=================== ========================== ==================================================================
topic               schema                     content
=================== ========================== ==================================================================
``…/tf``            ``foxglove.FrameTransforms`` ``world`` -> ``C/env<k>`` (the robot's grid offset), ``C/env<k>`` ->
                                               ``C/env<k>/trunk`` (base pose) and every link from its parent link
                                               (``…/trunk`` -> ``…/FL_hip`` -> ``…/FL_thigh`` -> ``…/FL_calf`` ->
                                               ``…/FL_foot``, ...), from MuJoCo's forward kinematics of the qpos
``…/base_pose``     ``foxglove.PoseInFrame``   the base pose in frame ``C/env<k>``
``…/joint_states``  ``foxglove.JointStates``   12 joints: angle (rad), velocity (rad/s), torque (N m)
``…/contacts``      ``loco.FootContacts``      feet FL FR RL RR: contact flags, forces (N, world)
``/loco/scene``     ``foxglove.SceneUpdate``   once, at the start: one entity per robot body, its geoms from the
                                               MJCF, locked to that body's frame, so the 3D panel draws the robots
=================== ========================== ==================================================================

The ``foxglove.*`` schemas are the published ones (derived from ``foxglove-schemas-protobuf`` by
:mod:`pipeline.archive.foxglove_refresh`, shipped in ``pipeline/archive/foxglove_schemas``); ``loco.*`` is
a plain JSON schema in the same folder. The run's facts (run id, time base, control period, each robot's
grid offset, policies) are an MCAP ``Metadata`` record ``loco.foxglove``.

Time: every message's log and publish time is *sim* time, ``t0 + n * ctrl_dt`` for the robot's ``n``-th
control step, where ``t0`` is its collector's ``start`` event (else the run's creation time) and ``n``
counts the robot's steps in batch (seq) order, a missing batch leaving its gap. Messages are written in
time order, so every channel's log times are non-decreasing in the file and one robot's are
``ctrl_dt`` apart: the recording plays back at the speed it was simulated, however fast the collectors
ran. The batches' wall-clock ``created_unix_ns`` (when a collector ran faster than real time, far
closer together than their sim time) is not used.

The scene holds the MJCF's collision geometry (boxes, cylinders, capsules as a cylinder and two spheres,
foot spheres) in the visual geoms' colours: the Go1's visual meshes are 206 k triangles, megabytes of
JSON per robot, where the collision shapes draw a recognisable Go1 in a few kilobytes.

Written as an export rather than by the recorder: recording keeps its Arrow-only write path (its
throughput is unchanged); this export costs one pass over the run (measured in docs/interop.md).
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import Run, open_run
from pipeline.provenance import package_path
from pipeline.sim import go1_constants as go1

__all__ = ["CTRL_DT_NS", "SCHEMAS", "TOPICS", "RobotModel", "export_foxglove", "schema_text"]

SCHEMAS: dict[str, str] = {
    "tf": "foxglove.FrameTransforms",
    "base_pose": "foxglove.PoseInFrame",
    "joint_states": "foxglove.JointStates",
    "contacts": "loco.FootContacts",
}
"""Per-robot topic suffix -> schema name."""
SCENE_TOPIC, SCENE_SCHEMA = "/loco/scene", "foxglove.SceneUpdate"
TOPICS = tuple(SCHEMAS)
CTRL_DT_NS = 20_000_000
"""Control period (0.02 s) used when the run states none."""
GRID_SPACING = 2.0
"""Default distance (m) between neighbouring robots' origins on the grid."""
_COLUMNS = ("env_id", "episode_id", "step", "qpos", "qvel", "tau", "foot_force", "foot_contact", "collector_id", "seq")
_MJ_BOX, _MJ_SPHERE, _MJ_CAPSULE, _MJ_CYLINDER = 6, 2, 3, 5


def schema_text(name: str) -> bytes:
    """The JSON schema of ``name`` as shipped in ``pipeline/archive/foxglove_schemas/<name>.json``."""
    return package_path("pipeline.archive", "foxglove_schemas", f"{name}.json").read_bytes()


def _time(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _vec(v: Iterable[float]) -> dict[str, float]:
    x, y, z = (float(a) for a in v)
    return {"x": x, "y": y, "z": z}


def _quat(wxyz: Iterable[float]) -> dict[str, float]:
    w, x, y, z = (float(a) for a in wxyz)  # MuJoCo wxyz -> Foxglove xyzw
    return {"x": x, "y": y, "z": z, "w": w}


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions, ``[..., 4]``."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v [..., 3]`` by wxyz quaternions ``q [..., 4]``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


@dataclass(frozen=True)
class RobotModel:
    """The Go1's link tree and geoms from the MJCF (:func:`pipeline.sim.scene.build_model`).

    Attributes:
        bodies: link names (MuJoCo bodies but the world), shape ``[B]``.
        parents: index into ``bodies`` of each link's parent, -1 for the trunk.
        geoms: per link, its Foxglove primitives ``{"cubes": [...], "spheres": [...], "cylinders": [...]}``
            with poses in the link's frame.
    """

    bodies: tuple[str, ...]
    parents: tuple[int, ...]
    geoms: tuple[dict[str, list[dict[str, Any]]], ...]

    @classmethod
    def go1(cls) -> RobotModel:
        import mujoco

        model = _go1_model()
        ids = list(range(1, model.nbody))
        bodies = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in ids)
        parents = tuple(ids.index(int(model.body_parentid[b])) if model.body_parentid[b] != 0 else -1 for b in ids)
        colour = {b: model.geom_rgba[g].tolist() for g in range(model.ngeom) if model.geom_group[g] == 2
                  for b in [int(model.geom_bodyid[g])]}
        geoms: list[dict[str, list[dict[str, Any]]]] = [{"cubes": [], "spheres": [], "cylinders": []} for _ in ids]
        for g in range(model.ngeom):
            body = int(model.geom_bodyid[g])
            if body == 0 or model.geom_group[g] != 3:
                continue
            r, g_, b_, a = colour.get(body, [0.3, 0.3, 0.3, 1.0])
            rgba = {"r": float(r), "g": float(g_), "b": float(b_), "a": float(a)}
            pos, quat, size = model.geom_pos[g], model.geom_quat[g], model.geom_size[g]
            pose = {"position": _vec(pos), "orientation": _quat(quat)}
            out = geoms[ids.index(body)]
            kind = int(model.geom_type[g])
            if kind == _MJ_BOX:
                out["cubes"].append({"pose": pose, "size": _vec(2 * size), "color": rgba})
            elif kind == _MJ_SPHERE:
                out["spheres"].append({"pose": pose, "size": _vec([2 * size[0]] * 3), "color": rgba})
            elif kind in (_MJ_CYLINDER, _MJ_CAPSULE):
                d, h = 2 * float(size[0]), 2 * float(size[1])
                out["cylinders"].append({"pose": pose, "size": _vec([d, d, h]), "bottom_scale": 1.0,
                                         "top_scale": 1.0, "color": rgba})
                if kind == _MJ_CAPSULE:  # the two caps, at +-half length along the geom's z axis
                    for sign in (1.0, -1.0):
                        centre = pos + _qrot(quat, np.array([0.0, 0.0, sign * size[1]]))
                        out["spheres"].append({"pose": {"position": _vec(centre), "orientation": _quat(quat)},
                                               "size": _vec([d] * 3), "color": rgba})
        return cls(bodies, parents, tuple(geoms))

    def link_poses(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each link's pose relative to its parent link (the trunk's: relative to the robot's origin).

        ``qpos [n, 19]`` -> positions ``[n, B, 3]`` and wxyz quaternions ``[n, B, 4]``, from MuJoCo's
        forward kinematics (``mj_kinematics``) of each row."""
        import mujoco

        model = _go1_model()
        data = mujoco.MjData(model)
        n, nb = len(qpos), len(self.bodies)
        xpos, xquat = np.empty((n, nb, 3)), np.empty((n, nb, 4))
        for i in range(n):
            data.qpos[:] = qpos[i]
            mujoco.mj_kinematics(model, data)
            xpos[i], xquat[i] = data.xpos[1:], data.xquat[1:]
        parents = np.array(self.parents)
        has = parents >= 0
        ppos, pquat = xpos[:, np.where(has, parents, 0)], xquat[:, np.where(has, parents, 0)]
        inv = pquat * np.array([1.0, -1.0, -1.0, -1.0])
        rel_pos = np.where(has[None, :, None], _qrot(inv, xpos - ppos), xpos)
        rel_quat = np.where(has[None, :, None], _qmul(inv, xquat), xquat)
        return rel_pos, rel_quat


_model_cache: dict[str, Any] = {}


def _go1_model() -> Any:
    """The simulator's Go1 ``mujoco.MjModel`` (:func:`pipeline.sim.scene.build_model`), built once."""
    if "go1" not in _model_cache:
        from pipeline.sim.scene import build_model

        _model_cache["go1"] = build_model()
    return _model_cache["go1"]


def _grid(robots: list[tuple[str, int]], spacing: float) -> dict[tuple[str, int], tuple[float, float]]:
    """Robot -> ``(x, y)`` origin on a square grid ``spacing`` apart, in sorted (collector, env) order."""
    cols = max(1, math.ceil(math.sqrt(len(robots))))
    return {r: (float((i % cols) * spacing), float((i // cols) * spacing)) for i, r in enumerate(sorted(robots))}


def _time_base(run: Run) -> tuple[dict[str, int], int, int, list[str]]:
    """Per collector its ``t0`` (ns), the run's ``t0``, ``ctrl_dt`` (ns) and warnings.

    ``t0`` of a collector: its first ``start`` event's time; the run's: the manifest's or the first
    segment's ``created_unix_ns``. ``ctrl_dt``: the manifest's, else the start events' (else 0.02 s,
    with a warning)."""
    warnings: list[str] = []
    starts: dict[str, int] = {}
    dts: set[float] = set()
    try:
        for event in run.iter_events():
            if event.kind == "start" and event.collector_id not in starts:
                starts[event.collector_id] = event.time_unix_ns
                if isinstance(event.data, dict) and isinstance(event.data.get("ctrl_dt"), int | float):
                    dts.add(float(event.data["ctrl_dt"]))
    except ArchiveError as exc:
        warnings.append(f"events unreadable ({exc}); collectors' start times unknown")
    run_t0 = None
    if run.manifest is not None:
        run_t0 = int(run.manifest.created_unix_ns)
        dts = {float(run.manifest.ctrl_dt)}
    else:
        meta = run.metadata().get("loco.run", {})
        if str(meta.get("created_unix_ns", "")).isdigit():
            run_t0 = int(meta["created_unix_ns"])
    if len(dts) > 1:
        raise ArchiveError(f"collectors of this run have different control periods {sorted(dts)}; "
                           "export them separately (--collectors)")
    if dts:
        dt_ns = round(next(iter(dts)) * 1e9)
    else:
        dt_ns = CTRL_DT_NS
        warnings.append("the run states no ctrl_dt (no manifest, no start event): using 0.02 s")
    return starts, run_t0 if run_t0 is not None else min(starts.values(), default=0), dt_ns, warnings


def _robot_steps(robot: np.ndarray, seq: np.ndarray) -> np.ndarray:
    """Per row (rows sorted by robot, then seq, then recording order): the robot's control step ``n``,
    counting from 0, where a missing batch (a seq jump) leaves as many steps as the robot's previous batch
    held."""
    n = np.empty(len(robot), np.int64)
    for r in np.unique(robot):
        rows = np.flatnonzero(robot == r)
        s = seq[rows]
        starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
        sizes = np.diff(np.r_[starts, len(rows)])
        jumps = np.r_[1, np.diff(s[starts])]
        prev = np.r_[sizes[0], sizes[:-1]]
        offsets = np.cumsum(np.r_[0, sizes[:-1]] + (np.maximum(jumps, 1) - 1) * prev)
        n[rows] = np.repeat(offsets, sizes) + (np.arange(len(rows)) - np.repeat(starts, sizes))
    return n


def _messages(robot_names: list[tuple[str, int]], model: RobotModel, cols: dict[str, np.ndarray], rows: np.ndarray,
              times: np.ndarray, offsets: dict[tuple[str, int], tuple[float, float]],
              ) -> Iterator[tuple[tuple[str, int], str, int, dict[str, Any]]]:
    """``(robot, topic suffix, time ns, message)`` for ``rows`` (in time order), 4 messages a row.

    Values are written to 8 decimals (1e-8 m, rad, N: below the float32 recording's own resolution for
    anything larger than 0.1), which keeps the JSON short."""
    joints, feet = list(go1.JOINT_NAMES), list(go1.LEGS)
    qpos64 = cols["qpos"][rows].astype(np.float64)
    rel_pos, rel_quat = model.link_poses(qpos64)
    rp, rq = np.round(rel_pos, 8).tolist(), np.round(rel_quat, 8).tolist()
    qpos = np.round(qpos64, 8).tolist()
    qvel = np.round(cols["qvel"][rows].astype(float), 8).tolist()
    tau = np.round(cols["tau"][rows].astype(float), 8).tolist()
    force = np.round(cols["foot_force"][rows].astype(float), 8).reshape(-1, 4, 3).tolist()
    contact = cols["foot_contact"][rows].astype(bool).tolist()
    robot_of, t_of = cols["robot"][rows].tolist(), times.tolist()
    names = {r: (f"{r[0]}/env{r[1]}", [f"{r[0]}/env{r[1]}/{b}" for b in model.bodies]) for r in robot_names}
    parents = model.parents
    for i in range(len(rows)):
        robot = robot_names[robot_of[i]]
        frame, links = names[robot]
        t = t_of[i]
        stamp = {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}
        ox, oy = offsets[robot]
        transforms = [{"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": frame,
                       "translation": {"x": ox, "y": oy, "z": 0.0},
                       "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]
        pi, qi = rp[i], rq[i]
        for b, child in enumerate(links):
            (x, y, z), (qw, qx, qy, qz) = pi[b], qi[b]
            transforms.append({"timestamp": stamp, "parent_frame_id": frame if parents[b] < 0 else links[parents[b]],
                               "child_frame_id": child, "translation": {"x": x, "y": y, "z": z},
                               "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}})
        yield robot, "tf", t, {"transforms": transforms}
        q = qpos[i]
        yield robot, "base_pose", t, {"timestamp": stamp, "frame_id": frame, "pose": {
            "position": {"x": q[0], "y": q[1], "z": q[2]}, "orientation": {"x": q[4], "y": q[5], "z": q[6], "w": q[3]}}}
        v, e = qvel[i], tau[i]
        yield robot, "joint_states", t, {"timestamp": stamp, "joints": [
            {"name": joints[j], "position": q[7 + j], "velocity": v[6 + j], "effort": e[j]} for j in range(12)]}
        yield robot, "contacts", t, {"timestamp": stamp, "name": feet, "contact": contact[i],
                                     "force": [{"x": f[0], "y": f[1], "z": f[2]} for f in force[i]]}


def scene_update(model: RobotModel, robots: list[tuple[str, int]], t0: int) -> dict[str, Any]:
    """The ``foxglove.SceneUpdate``: one entity per robot body (``id`` = its frame), lifetime forever."""
    entities = []
    for collector, env in robots:
        for b, name in enumerate(model.bodies):
            frame = f"{collector}/env{env}/{name}"
            entities.append({"timestamp": _time(t0), "frame_id": frame, "id": frame,
                             "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True,
                             "metadata": [{"key": "robot", "value": f"{collector}/env{env}"},
                                          {"key": "body", "value": name}],
                             **{k: list(v) for k, v in model.geoms[b].items()}})
    return {"deletions": [], "entities": entities}


class _Files:
    """One MCAP writer (shared) or one per robot, each with its schemas and channels registered lazily."""

    def __init__(self, target: Path, per_robot: bool, run_id: str) -> None:
        self.target, self.per_robot, self.run_id = target, per_robot, run_id
        self.open: dict[Any, tuple[Any, Writer, Path, dict[str, int], dict[str, int]]] = {}

    def path_of(self, robot: tuple[str, int] | None) -> Path:
        if not self.per_robot:
            return self.target
        assert robot is not None
        return self.target / f"{self.run_id}.{robot[0]}.env{robot[1]}.mcap"

    def writer(self, robot: tuple[str, int] | None) -> tuple[Writer, dict[str, int], dict[str, int]]:
        key = robot if self.per_robot else None
        if key not in self.open:
            final = self.path_of(robot)
            tmp = final.with_name(f".{final.name}.partial")
            f = open(tmp, "wb")  # noqa: SIM115 (closed in finish / abandon)
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(profile="", library="loco export --format foxglove")
            self.open[key] = (f, writer, tmp, {}, {})
        _, writer, _, schemas, channels = self.open[key]
        return writer, schemas, channels

    def channel(self, robot: tuple[str, int] | None, topic: str, schema: str) -> tuple[Writer, int]:
        writer, schemas, channels = self.writer(robot)
        if schema not in schemas:
            schemas[schema] = writer.register_schema(schema, "jsonschema", schema_text(schema))
        if topic not in channels:
            channels[topic] = writer.register_channel(topic, "json", schemas[schema])
        return writer, channels[topic]

    def finish(self) -> list[Path]:
        done = []
        for key, (f, writer, tmp, _, _) in self.open.items():
            writer.finish()
            f.close()
            final = self.path_of(key)
            os.replace(tmp, final)
            done.append(final)
        self.open.clear()
        return done

    def abandon(self) -> None:
        for f, _, tmp, _, _ in self.open.values():
            f.close()
            tmp.unlink(missing_ok=True)
        self.open.clear()


def export_foxglove(path: Path | str, out: Path | str | None = None, *, overwrite: bool = False,
                    strict: bool = True, collectors: Iterable[str] | None = None, per_robot: bool = False,
                    grid_spacing: float = GRID_SPACING) -> dict[str, Any]:
    """Write the run at ``path`` as a Foxglove MCAP file (or, ``per_robot``, one file per robot).

    Args:
        out: the ``.mcap`` file (default ``<run>/foxglove/<run_id>.mcap``; a folder gets
            ``<run_id>.mcap`` inside); with ``per_robot`` the folder (default ``<run>/foxglove``).
        collectors: only these collector ids (default all).
        per_robot: one file per robot, ``<run_id>.<collector>.env<k>.mcap``, each robot at the origin.
        grid_spacing: distance (m) between robots' origins in a shared file (0: all at the origin).

    Returns:
        ``{"out", "files", "rows", "messages", "topics", "robots", "ctrl_dt", "duplicates_dropped",
        "warnings"}``. Files are written under temporary names and renamed into place when complete.
    """
    if grid_spacing < 0 or not math.isfinite(grid_spacing):
        raise ArchiveError(f"grid spacing must be a finite number >= 0, got {grid_spacing}")
    run = open_run(path, strict=strict)
    base = run.path if run.path.is_dir() else run.path.parent
    run_id = run.run_id or base.name
    if per_robot:
        target = Path(out) if out is not None else base / "foxglove"
        if target.suffix == ".mcap":
            raise ArchiveError(f"--per-robot writes a folder of files: {target} names a file")
    else:
        target = Path(out) if out is not None else base / "foxglove" / f"{run_id}.mcap"
        if target.suffix != ".mcap":
            target = target / f"{run_id}.mcap"
    cols = run.read_columns(list(_COLUMNS), collectors)
    n = len(cols["env_id"])
    if n == 0:
        raise ArchiveError(f"{run.path} holds no transition batch")
    collector = np.asarray(cols["collector_id"]).astype(str)
    env = cols["env_id"].astype(np.int64)
    robot_names = sorted(set(zip(collector.tolist(), env.tolist())))
    robot_index = {r: i for i, r in enumerate(robot_names)}
    robot = np.array([robot_index[(c, e)] for c, e in zip(collector.tolist(), env.tolist())], np.int64)
    cols["robot"] = robot
    # a robot's rows in time order: by seq, then episode (ids grow over time), then step; a row equal to
    # the previous one in all four is a second copy of a batch stored twice
    order = np.lexsort((np.arange(n), cols["step"], cols["episode_id"], cols["seq"], robot))
    keep = np.r_[True, ~((robot[order][1:] == robot[order][:-1]) & (cols["seq"][order][1:] == cols["seq"][order][:-1])
                         & (cols["episode_id"][order][1:] == cols["episode_id"][order][:-1])
                         & (cols["step"][order][1:] == cols["step"][order][:-1]))]
    dups = int((~keep).sum())
    order = order[keep]
    steps = _robot_steps(robot[order], cols["seq"][order])
    starts, run_t0, dt_ns, warnings = _time_base(run)
    t0 = np.array([starts.get(c, run_t0) for c, _ in robot_names], np.int64)
    times = t0[robot[order]] + steps * dt_ns
    by_time = np.lexsort((robot[order], times))
    rows, times = order[by_time], times[by_time]
    offsets = {r: (0.0, 0.0) for r in robot_names} if per_robot else _grid(robot_names, grid_spacing)
    files = [target / f"{run_id}.{c}.env{e}.mcap" for c, e in robot_names] if per_robot else [target]
    existing = [f for f in files if f.exists()]
    if existing and not overwrite:
        raise ArchiveError(f"{existing[0]} exists (pass --overwrite to replace it)")
    (target if per_robot else target.parent).mkdir(parents=True, exist_ok=True)
    model = RobotModel.go1()
    policies = _policies(run, collectors)
    meta = {
        "run_id": run_id, "source": str(run.path), "ctrl_dt": str(dt_ns / 1e9),
        "time_base": "log_time = t0 of the robot's collector + n * ctrl_dt for its n-th control step (sim time)",
        "t0_unix_ns": json.dumps({c: int(starts.get(c, run_t0)) for c in sorted({c for c, _ in robot_names})}),
        "grid_spacing_m": str(0.0 if per_robot else grid_spacing),
        "robots": json.dumps([{"collector_id": c, "env_id": e, "topic_prefix": f"/loco/{c}/env{e}",
                               "frame": f"{c}/env{e}", "grid_offset_m": [*list(offsets[c, e]), 0.0]}
                              for c, e in robot_names]),
        "policies": json.dumps(policies), "bodies": json.dumps(list(model.bodies)),
        "joints": json.dumps(list(go1.JOINT_NAMES)),
    }
    writers = _Files(target, per_robot, run_id)
    messages = 0
    topics: set[str] = set()
    try:
        first_t = int(times[0])
        scene_groups = [[r] for r in robot_names] if per_robot else [robot_names]
        for group in scene_groups:
            key = group[0] if per_robot else None
            writer, _, _ = writers.writer(key)
            writer.add_metadata("loco.foxglove", meta if not per_robot else {**meta, "robots": json.dumps(
                [json.loads(meta["robots"])[robot_index[group[0]]]])})
            writer, channel = writers.channel(key, SCENE_TOPIC, SCENE_SCHEMA)
            t_scene = int(t0[robot_index[group[0]]]) if per_robot else min(first_t, int(t0.min()))
            writer.add_message(channel, log_time=t_scene, publish_time=t_scene, sequence=0,
                               data=_dumps(scene_update(model, group, t_scene)))
            messages += 1
            topics.add(SCENE_TOPIC)
        chunk = 4096
        for a in range(0, len(rows), chunk):
            for robot_key, suffix, t, msg in _messages(robot_names, model, cols, rows[a:a + chunk],
                                                       times[a:a + chunk], offsets):
                topic = f"/loco/{robot_key[0]}/env{robot_key[1]}/{suffix}"
                writer, channel = writers.channel(robot_key if per_robot else None, topic, SCHEMAS[suffix])
                writer.add_message(channel, log_time=t, publish_time=t, data=_dumps(msg))
                messages += 1
                topics.add(topic)
        written = writers.finish()
    except BaseException:
        writers.abandon()
        raise
    for line in warnings:
        print(f"loco export: warning: {line}", file=sys.stderr)
    return {"out": str(target), "files": len(written), "rows": len(rows), "messages": messages,
            "topics": len(topics), "robots": len(robot_names), "ctrl_dt": dt_ns / 1e9,
            "duplicates_dropped": dups, "warnings": warnings}


def _dumps(msg: dict[str, Any]) -> bytes:
    return json.dumps(msg, separators=(",", ":")).encode()


def _policies(run: Run, collectors: Iterable[str] | None) -> dict[str, list[str]]:
    """Collector -> the policy ids of its batches (in first-seen order), from the batch headers."""
    out: dict[str, list[str]] = {}
    for record in run.iter_batch_records(collectors, validate=False):
        seen = out.setdefault(record.header.collector_id, [])
        if record.header.policy_id not in seen:
            seen.append(record.header.policy_id)
    return out
