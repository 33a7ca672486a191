"""Recordings other tools open: the mcap library's own reader, Foxglove (published schemas, sim-time
playback, the robot model), LeRobot v3.0 layout and Parquet metadata, ``export --collectors``.

The real LeRobot reading the LeRobot export is ``tests/pipeline/test_lerobot_real.py`` (its own venv)."""

from __future__ import annotations

import functools
import importlib
import json
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.exceptions import DecoderNotFoundError
from mcap.reader import make_reader

from pipeline.archive import export
from pipeline.archive.foxglove import SCENE_SCHEMA, SCENE_TOPIC, SCHEMAS, RobotModel, export_foxglove, schema_text
from pipeline.archive.foxglove_refresh import FOXGLOVE_TYPES, is_repeated, json_schema
from pipeline.archive.lerobot import QUANTILES, export_lerobot
from pipeline.archive.mcap_decoder import DecoderFactory
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.archive.writer import SegmentWriter, WriterConfig
from pipeline.sim import go1_constants as go1
from schemas import CURRENT_VERSION, FIELD_NAMES, FIELDS_BY_NAME, Event, StartInfo, encode_event, header_of
from schemas.transition import BatchHeader, build_batch, encode

PUBLISHED = Path(__file__).resolve().parents[1] / "data" / "foxglove"
_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def _need_published() -> None:
    """Skip (visibly) where Foxglove's published package is not installed (it is in the test extra)."""
    pytest.importorskip("foxglove_schemas_protobuf", reason="pip install -e '.[test]' (foxglove-schemas-protobuf)")


def validate(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """JSON-schema check of the keywords the Foxglove and loco schemas use (type, properties, required,
    items, minimum, maximum, oneOf of consts); raises AssertionError naming the first violation."""
    kind = schema.get("type")
    if kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), f"{where}: {value!r} is not an integer"
    elif kind == "number":
        assert isinstance(value, int | float) and not isinstance(value, bool), f"{where}: {value!r} is not a number"
    elif kind is not None:
        assert isinstance(value, _TYPES[kind]), f"{where}: {value!r} is not {kind}"
    if "oneOf" in schema:
        assert value in [c["const"] for c in schema["oneOf"]], f"{where}: {value!r} is none of the enum's values"
    if "minimum" in schema:
        assert value >= schema["minimum"], f"{where}: {value} < {schema['minimum']}"
    if "maximum" in schema:
        assert value <= schema["maximum"], f"{where}: {value} > {schema['maximum']}"
    for name in schema.get("required", ()):
        assert name in value, f"{where}: {name!r} missing"
    if isinstance(value, dict) and "properties" in schema:
        extra = set(value) - set(schema["properties"])
        assert not extra, f"{where}: unknown field(s) {sorted(extra)}"
    for name, sub in schema.get("properties", {}).items():
        if isinstance(value, dict) and name in value:
            validate(value[name], sub, f"{where}.{name}")
    if "items" in schema:
        for i, item in enumerate(value):
            validate(item, schema["items"], f"{where}[{i}]")


def to_published(value: dict[str, Any], message: Any, where: str = "$") -> None:
    """Fill the official protobuf ``message`` (from ``foxglove-schemas-protobuf``) from Foxglove-JSON
    ``value``, strictly: an unknown field, a wrong type, an enum value the type lacks or a time outside
    ``{"sec", "nsec" < 1e9}`` raises AssertionError."""
    from google.protobuf.descriptor import FieldDescriptor as F

    desc = message.DESCRIPTOR
    assert isinstance(value, dict), f"{where}: {value!r} is not an object"
    for key, v in value.items():
        assert key in desc.fields_by_name, f"{where}: {desc.full_name} has no field {key!r}"
        field = desc.fields_by_name[key]
        repeated = is_repeated(field)
        items = v if repeated else [v]
        if repeated:
            assert isinstance(v, list), f"{where}.{key}: not an array"
        for i, item in enumerate(items):
            at = f"{where}.{key}[{i}]" if repeated else f"{where}.{key}"
            if field.type == F.TYPE_MESSAGE:
                sub = getattr(message, key).add() if repeated else getattr(message, key)
                if field.message_type.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
                    assert isinstance(item, dict) and set(item) == {"sec", "nsec"}, f"{at}: not {{sec, nsec}}"
                    assert all(type(item[k]) is int for k in item) and 0 <= item["nsec"] < 10**9, f"{at}: {item}"
                    if field.message_type.name == "Timestamp":  # Foxglove's time is unsigned
                        assert item["sec"] >= 0, f"{at}: negative time {item}"
                    sub.seconds, sub.nanos = item["sec"], item["nsec"]
                else:
                    to_published(item, sub, at)
                continue
            if field.type == F.TYPE_ENUM:
                assert type(item) is int and item in [e.number for e in field.enum_type.values], f"{at}: {item!r}"
            elif field.type in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
                assert type(item) in (int, float), f"{at}: {item!r} is not a number"
            elif field.type == F.TYPE_BOOL:
                assert type(item) is bool, f"{at}: {item!r} is not a boolean"
            elif field.type == F.TYPE_STRING:
                assert type(item) is str, f"{at}: {item!r} is not a string"
            else:
                assert type(item) is int, f"{at}: {item!r} is not an integer"
            if repeated:
                getattr(message, key).append(item)
            else:
                setattr(message, key, item)


def published_type(name: str) -> Any:
    short = name.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def test_the_validators_can_fail() -> None:
    _need_published()
    ft = json.loads((PUBLISHED / "FrameTransform.json").read_text())
    good = {"timestamp": {"sec": 1, "nsec": 2}, "parent_frame_id": "world", "child_frame_id": "a",
            "translation": {"x": 0.0, "y": 0, "z": 1.5}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1.0}}
    validate(good, ft)
    to_published(good, published_type("foxglove.FrameTransform")())
    bads = ({**good, "parent_frame_id": 3}, {**good, "timestamp": {"sec": 1, "nsec": 10**9}},
            {**good, "rotation": {"x": "0", "y": 0, "z": 0, "w": 1}}, {**good, "timestamp": {"sec": -1, "nsec": 0}},
            {**good, "torque": 1.0})
    for bad in bads:
        with pytest.raises(AssertionError):
            validate(bad, ft)
        with pytest.raises(AssertionError):
            to_published(bad, published_type("foxglove.FrameTransform")())
    with pytest.raises(AssertionError):  # a renamed field of JointState
        to_published({"joints": [{"name": "a", "torque": 1.0}]}, published_type("foxglove.JointStates")())


def _shape(schema: dict[str, Any]) -> Any:
    """The field tree of a JSON schema: names and types, recursively (descriptions and titles aside)."""
    if "properties" in schema:
        return {k: _shape(v) for k, v in schema["properties"].items()}
    if schema.get("type") == "array":
        return ["array", _shape(schema["items"])]
    return schema.get("type", "enum" if "oneOf" in schema else None)


def test_shipped_schema_copies_are_the_installed_published_ones() -> None:
    _need_published()
    for name in FOXGLOVE_TYPES:  # python -m pipeline.archive.foxglove_refresh rewrites them
        assert json.loads(schema_text(f"foxglove.{name}")) == json_schema(name), name
    # and the derivation agrees with Foxglove's own JSON schemas (copied verbatim in tests/data/foxglove)
    derived = json_schema("FrameTransforms")["properties"]["transforms"]["items"]
    assert _shape(derived) == _shape(json.loads((PUBLISHED / "FrameTransform.json").read_text()))
    assert _shape(json_schema("PoseInFrame")) == _shape(json.loads((PUBLISHED / "PoseInFrame.json").read_text()))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("interop") / "run-1"
    write_synthetic_run(d, "run-1", batches=4, envs=2, steps=5, episode_len=7)
    return d


def test_mcap_library_reader_decodes_arrow_ipc_with_the_shipped_factory(run_dir: Path) -> None:
    segment = open_run(run_dir).segments[0]
    with open(segment, "rb") as f, pytest.raises(DecoderNotFoundError):  # the mcap library alone cannot
        next(make_reader(f).iter_decoded_messages(topics=["loco/run-1/tx/c0"]))
    with open(segment, "rb") as f:
        decoded_all = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    tables = [(channel.topic, message.sequence, decoded)
              for _, channel, message, decoded in decoded_all if "/tx/" in channel.topic]
    events = [decoded for _, channel, _, decoded in decoded_all if "/ev/" in channel.topic]
    assert tables and all(isinstance(t, pa.Table) for _, _, t in tables)
    assert tuple(tables[0][2].column_names) == FIELD_NAMES
    ours = [(f"loco/run-1/tx/{h.collector_id}", h.seq, b.num_rows) for h, b in open_run(run_dir).iter_batches()]
    theirs = [(topic, header_of(t.to_batches()[0]).seq, t.num_rows) for topic, _, t in tables]
    assert sorted(theirs) == sorted(ours)
    assert events and all(isinstance(e, dict) and "kind" in e for e in events)


def test_pyarrow_alone_decodes_a_raw_transition_message(run_dir: Path) -> None:
    """docs/interop.md's recipe: a transition message is an Arrow IPC stream, no loco needed to read it."""
    with open(open_run(run_dir).segments[0], "rb") as f:
        _, channel, message = next(m for m in make_reader(f).iter_messages() if "/tx/" in m[1].topic)
    table = pa.ipc.open_stream(message.data).read_all()
    assert channel.message_encoding == "arrow.ipc" and table.num_rows == 10 and "qpos" in table.column_names


# ------------------------------------------------------------------------------------------------ Foxglove

ROBOTS, BATCHES, STEPS = 2, 3, 25


def _write_fast_go1_run(run_dir: Path) -> dict[str, Any]:
    """Two collectors of real MuJoCo Go1s (scripted trot) with their ``start`` events, each batch stamped
    (``created_unix_ns``, log time) as a collector running 2.5x faster than real time stamps it: 0.5 s of
    sim time every 0.2 s of wall clock (as the issue's 8 000-transition run did)."""
    from pipeline.sim.config import EnvConfig
    from pipeline.sim.env import Go1BatchEnv
    from pipeline.sim.policies import ScriptedTrot

    writer = SegmentWriter(run_dir, "fast", WriterConfig(attach_mjcf=False))
    created: list[int] = []
    qpos: dict[tuple[str, int], list[np.ndarray]] = defaultdict(list)
    env = Go1BatchEnv(EnvConfig(num_envs=ROBOTS, episode_s=20.0, seed=0))
    for k, collector in enumerate(("c0", "c1")):
        obs = env.reset()
        policy = ScriptedTrot(ROBOTS, env.ctrl_dt)
        info = StartInfo(CURRENT_VERSION, env.obs_dim, (), 12, float(env.ctrl_dt), 0.005, tuple(env.reward_terms),
                         "scripted", ROBOTS, STEPS, k, 0.0, 20.0, None, 1, "test")
        t_start = time.time_ns() + k * 123_456_789
        writer.write_event(collector, encode_event(Event("fast", collector, "start", t_start, info.to_data())), t_start)
        for seq in range(BATCHES):
            outs = []
            for _ in range(STEPS):
                outs.append(env.step(policy(obs)))
                obs = env.obs
            cols = {name: np.concatenate([getattr(o, name) for o in outs]) for name in FIELD_NAMES
                    if name != "policy_action"}
            cols["policy_action"] = cols["action"]
            stamp = t_start + (seq + 1) * round(STEPS * env.ctrl_dt * 1e9 / 2.5)
            header = BatchHeader(run_id="fast", collector_id=collector, seq=seq, obs_dim=env.obs_dim,
                                 policy_id="scripted", created_unix_ns=stamp, reward_terms=env.reward_terms)
            created.append(stamp)
            writer.write_batch(collector, seq, encode(build_batch(header, cols)), stamp, stamp)
            for e in range(ROBOTS):
                qpos[(collector, e)].extend(cols["qpos"][cols["env_id"] == e])
    writer.close()
    return {"created": created, "qpos": qpos}


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], Path, dict[str, Any]]:
    d = tmp_path_factory.mktemp("fox") / "fast"
    facts = _write_fast_go1_run(d)
    result = export_foxglove(d, d.parent / "fast.mcap")
    return d, facts, Path(result["out"]), result


@functools.lru_cache(maxsize=4)
def _file_order(path: Path) -> list[tuple[Any, Any, Any]]:
    """Every message as stored, in FILE order (``iter_messages`` would sort by log time and hide overlaps)."""
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


def test_the_fast_run_was_recorded_faster_than_real_time(fast_run: tuple[Path, dict[str, Any], Path, Any]) -> None:
    _, facts, _, _ = fast_run
    per_collector = np.diff(np.asarray(facts["created"][:BATCHES]))
    assert np.all(per_collector < STEPS * 0.02 * 1e9)  # wall-clock batch spacing < the 0.5 s of sim in a batch
    run_dir, _, _, _ = fast_run
    stamps = [h.created_unix_ns for h, _ in open_run(run_dir).iter_batches()]
    assert stamps == facts["created"]  # as stored: the wall clock, not sim time


def test_foxglove_log_times_are_sim_time_in_file_order(fast_run: tuple[Path, dict[str, Any], Path, Any]) -> None:
    run_dir, _, path, result = fast_run
    assert result["rows"] == 2 * ROBOTS * BATCHES * STEPS and result["ctrl_dt"] == 0.02 and not result["warnings"]
    starts = {e.collector_id: e.time_unix_ns for e in open_run(run_dir).iter_events() if e.kind == "start"}
    times: dict[str, list[int]] = defaultdict(list)
    for _, channel, message in _file_order(path):
        assert message.publish_time == message.log_time
        times[channel.topic].append(message.log_time)
        if channel.topic != SCENE_TOPIC:
            body = json.loads(message.data)
            stamp = body["transforms"][0]["timestamp"] if "transforms" in body else body["timestamp"]
            assert stamp["sec"] * 10**9 + stamp["nsec"] == message.log_time
    robot_topics = [t for t in times if t != SCENE_TOPIC]
    assert len(robot_topics) == 2 * ROBOTS * len(SCHEMAS)
    for topic, ts in times.items():
        if topic == SCENE_TOPIC:
            continue
        collector = topic.split("/")[2]
        steps = np.diff(np.asarray(ts))
        assert np.all(steps >= 0), f"{topic}: log time goes back {int((steps < 0).sum())} times in file order"
        assert np.all(steps == 20_000_000), f"{topic}: spacing {sorted(set(steps.tolist()))[:5]} ns, not 20 ms"
        assert ts[0] == starts[collector] and len(ts) == BATCHES * STEPS  # t0 = the collector's start event
    file_times = [m.log_time for _, c, m in _file_order(path)]
    assert file_times == sorted(file_times)  # the file itself is in log-time order


def test_every_foxglove_message_is_a_published_type(fast_run: tuple[Path, dict[str, Any], Path, Any]) -> None:
    _need_published()
    _, _, path, _ = fast_run
    seen: dict[str, int] = defaultdict(int)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for schema in summary.schemas.values():
        assert schema.encoding == "jsonschema"
        if schema.name.startswith("foxglove."):  # the embedded schema is the installed package's
            assert json.loads(schema.data) == json_schema(schema.name.split(".", 1)[1])
    for schema, channel, message in _file_order(path):
        assert channel.message_encoding == "json"
        body = json.loads(message.data)
        validate(body, json.loads(schema.data), channel.topic)
        if schema.name.startswith("foxglove."):
            proto = published_type(schema.name)()
            to_published(body, proto, channel.topic)
            assert type(proto).FromString(proto.SerializeToString()) == proto
        seen[schema.name] += 1
    rows = 2 * ROBOTS * BATCHES * STEPS
    assert dict(seen) == {**{name: rows for name in SCHEMAS.values()}, SCENE_SCHEMA: 1}


def test_scene_has_one_entity_per_robot_body_on_the_link_frames(
    fast_run: tuple[Path, dict[str, Any], Path, Any],
) -> None:
    _, _, path, _ = fast_run
    model = RobotModel.go1()
    assert len(model.bodies) == 17 and model.bodies[0] == "trunk"  # trunk + 4 x (hip, thigh, calf, foot)
    scene = [json.loads(m.data) for _, c, m in _file_order(path) if c.topic == SCENE_TOPIC]
    assert len(scene) == 1
    entities = scene[0]["entities"]
    robots = [(c, e) for c in ("c0", "c1") for e in range(ROBOTS)]
    assert sorted(x["id"] for x in entities) == sorted(f"{c}/env{e}/{b}" for c, e in robots for b in model.bodies)
    tf_children = {t["child_frame_id"] for _, c, m in _file_order(path) if c.topic.endswith("/tf")
                   for t in json.loads(m.data)["transforms"]}
    for entity in entities:
        assert entity["frame_id"] == entity["id"] in tf_children and entity["frame_locked"]
        assert entity["lifetime"] == {"sec": 0, "nsec": 0}
        assert sum(len(entity[k]) for k in ("cubes", "spheres", "cylinders")) >= 1, entity["id"]
    feet = [x for x in entities if x["id"].endswith("FL_foot")]
    assert all(abs(s["size"]["x"] - 0.046) < 1e-9 for f in feet for s in f["spheres"])  # the MJCF foot sphere


def _compose(tf: list[dict[str, Any]], frame: str) -> tuple[np.ndarray, np.ndarray]:
    """World position and wxyz rotation of ``frame`` by chaining one FrameTransforms message's links."""
    from pipeline.archive.foxglove import _qmul, _qrot

    by_child = {t["child_frame_id"]: t for t in tf}
    chain = []
    while frame in by_child:
        chain.append(by_child[frame])
        frame = by_child[frame]["parent_frame_id"]
    assert frame == "world"
    pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
    for t in reversed(chain):
        r, p = t["rotation"], t["translation"]
        pos = pos + _qrot(quat, np.array([p["x"], p["y"], p["z"]]))
        quat = _qmul(quat, np.array([r["w"], r["x"], r["y"], r["z"]]))
    return pos, quat


def test_foxglove_poses_are_the_recorded_qpos_and_feet_touch_the_ground(
    fast_run: tuple[Path, dict[str, Any], Path, Any],
) -> None:
    _, facts, path, _ = fast_run
    messages = _file_order(path)
    meta = {}
    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            meta[record.name] = record.metadata
    robots = {(r["collector_id"], r["env_id"]): r for r in json.loads(meta["loco.foxglove"]["robots"])}
    assert len({tuple(r["grid_offset_m"]) for r in robots.values()}) == len(robots) == 2 * ROBOTS  # placed apart
    assert meta["loco.foxglove"]["ctrl_dt"] == "0.02" and meta["loco.foxglove"]["run_id"] == "fast"
    heights, contact_heights = [], []
    for (collector, env), want in facts["qpos"].items():
        prefix = f"/loco/{collector}/env{env}"
        poses = [json.loads(m.data)["pose"] for _, c, m in messages if c.topic == f"{prefix}/base_pose"]
        got = np.array([[p["position"][a] for a in "xyz"] + [p["orientation"][a] for a in "wxyz"] for p in poses])
        np.testing.assert_allclose(got, np.asarray(want)[:, :7], rtol=1e-6, atol=1e-7)  # every pose, all of it
        tfs = [json.loads(m.data)["transforms"] for _, c, m in messages if c.topic == f"{prefix}/tf"]
        offset = np.array(robots[(collector, env)]["grid_offset_m"])
        for i, tf in enumerate(tfs):
            trunk, quat = _compose(tf, f"{collector}/env{env}/trunk")
            np.testing.assert_allclose(trunk - offset, want[i][:3], atol=1e-6)
            assert abs(abs(float(quat @ want[i][3:7])) - 1) < 1e-6
            if i % 5 == 0:
                heights += [_compose(tf, f"{collector}/env{env}/{leg}_foot")[0][2] for leg in go1.LEGS]
        joints = [json.loads(m.data)["joints"] for _, c, m in messages if c.topic == f"{prefix}/joint_states"]
        assert [j["name"] for j in joints[0]] == list(go1.JOINT_NAMES)
        np.testing.assert_allclose([[j["position"] for j in js] for js in joints], np.asarray(want)[:, 7:19],
                                   rtol=1e-6, atol=1e-7)
    # an independent check of the link tree: a foot in contact is a sphere of radius 0.023 m on the floor
    # (softly: MuJoCo's contacts let it sink some millimetres on landing)
    tf_at = {(c.topic.rsplit("/", 1)[0], m.log_time): m for _, c, m in messages if c.topic.endswith("/tf")}
    for _, c, m in messages:
        if c.topic.endswith("/contacts") and len(contact_heights) < 300:
            prefix = c.topic.rsplit("/", 1)[0]
            tf = json.loads(tf_at[(prefix, m.log_time)].data)["transforms"]
            frame = prefix.removeprefix("/loco/")
            for leg, touching in zip(go1.LEGS, json.loads(m.data)["contact"]):
                if touching:
                    contact_heights.append(_compose(tf, f"{frame}/{leg}_foot")[0][2])
    h = np.asarray(contact_heights)
    assert len(h) > 200 and np.all((h > 0.0) & (h < 0.045)), np.percentile(h, [0, 50, 100])
    assert abs(np.median(h) - 0.023) < 0.006, np.median(h)
    assert min(heights) > 0.0 and max(heights) < 0.2  # no foot below the floor or up at the trunk


def test_foxglove_one_file_per_robot(fast_run: tuple[Path, dict[str, Any], Path, Any], tmp_path: Path) -> None:
    run_dir, _, _, _ = fast_run
    result = export_foxglove(run_dir, tmp_path / "each", per_robot=True, collectors=["c1"])
    files = sorted((tmp_path / "each").glob("*.mcap"))
    assert result["files"] == len(files) == ROBOTS
    assert [f.name for f in files] == ["fast.c1.env0.mcap", "fast.c1.env1.mcap"]
    for k, f in enumerate(files):
        topics = {c.topic for _, c, _ in _file_order(f)}
        assert topics == {SCENE_TOPIC} | {f"/loco/c1/env{k}/{s}" for s in SCHEMAS}
        first_tf = next(json.loads(m.data) for _, c, m in _file_order(f) if c.topic.endswith("/tf"))
        assert first_tf["transforms"][0]["translation"] == {"x": 0.0, "y": 0.0, "z": 0.0}


def test_foxglove_exports_of_a_manifest_run_use_its_ctrl_dt(run_dir: Path, tmp_path: Path) -> None:
    result = export_foxglove(run_dir, tmp_path / "fox.mcap")
    rows = sum(b.num_rows for _, b in open_run(run_dir).iter_batches())
    assert result["rows"] == rows and result["messages"] == 4 * rows + 1
    if open_run(run_dir).manifest is None:
        assert result["warnings"]  # no ctrl_dt stated anywhere: said, not silent


# ------------------------------------------------------------------------------------------------ LeRobot


def test_lerobot_export_is_the_v3_layout(run_dir: Path, tmp_path: Path) -> None:
    result = export_lerobot(run_dir, tmp_path / "lr", data_file_mb=0.001)  # tiny files: several, rolled over
    out = Path(result["out"])
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 50 and info["codebase_version"] == "v3.0" and info["robot_type"] == "unitree_go1"
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    cols = open_run(run_dir).read_columns(["episode_id", "collector_id", "step", "action", "reward", "qpos"])
    keys = set(zip(cols["collector_id"].astype(str), cols["episode_id"].tolist()))
    assert info["total_episodes"] == len(keys) == result["episodes"]
    assert info["total_frames"] == len(cols["episode_id"]) == result["frames"]
    features = info["features"]
    assert features["action"]["names"] == list(go1.JOINT_NAMES) and features["action"]["shape"] == [12]
    assert features["observation.tau"]["units"] == ["N m"] * 12
    assert features["observation.qvel"]["units"][:3] == ["m/s"] * 3
    assert len(features["observation.state"]["names"]) == features["observation.state"]["shape"][0] == 42
    for feat in features.values():
        assert len(feat["names"]) == len(feat["units"]) == feat["shape"][0]
    files = sorted((out / "data").rglob("*.parquet"))
    assert len(files) == result["files"] > 1
    frames = pa.concat_tables([pq.read_table(f) for f in files])
    assert set(frames.column_names) == set(features) and frames.num_rows == info["total_frames"]
    assert frames.schema.field("action").type == pa.list_(pa.float32(), 12)
    assert frames.column("index").to_pylist() == list(range(frames.num_rows))
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == list(range(len(keys)))
    for e in episodes:  # each episode's rows are where its metadata says, in step order, from frame 0
        part = frames.slice(e["dataset_from_index"], e["length"]).to_pydict()
        assert set(part["episode_index"]) == {e["episode_index"]}
        assert e["dataset_to_index"] - e["dataset_from_index"] == e["length"]
        assert part["frame_index"] == list(range(e["length"]))
        assert np.allclose(part["timestamp"], np.arange(e["length"]) / 50)
        file = out / info["data_path"].format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"])
        assert e["episode_index"] in set(pq.read_table(file).column("episode_index").to_pylist())
        sel = ((cols["collector_id"].astype(str) == e["loco/collector_id"])
               & (cols["episode_id"] == e["loco/episode_id"]))
        want = cols["qpos"][sel][np.argsort(cols["step"][sel])]
        np.testing.assert_array_equal(np.stack(part["observation.qpos"]), want)
        reward = np.asarray(part["next.reward"])
        assert e["stats/next.reward/mean"] == pytest.approx([reward.mean()], rel=1e-5)
        assert e["stats/next.reward/q50"] == pytest.approx([np.quantile(reward, 0.5)], rel=1e-5)
        assert e["stats/action/count"] == [e["length"]] and len(e["stats/action/std"]) == 12
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["next.reward"]["mean"][0] == pytest.approx(float(np.mean(cols["reward"])), rel=1e-5)
    assert stats["action"]["count"] == [info["total_frames"]] and len(stats["action"]["std"]) == 12
    quantiles = {f"q{round(q * 100):02d}" for q in QUANTILES}
    assert set(stats["action"]) == {"min", "max", "mean", "std", "count"} | quantiles
    tasks = pq.read_table(out / "meta" / "tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]


def test_lerobot_export_splits_episodes_at_lost_batches(tmp_path: Path) -> None:
    write_synthetic_run(tmp_path / "gappy", "gappy", collectors=("c0",), batches=6, envs=1, steps=5,
                        episode_len=30, skip={"c0": [2]})  # one 30-step episode, steps 10..14 lost
    result = export_lerobot(tmp_path / "gappy", tmp_path / "lr")
    episodes = pq.read_table(tmp_path / "lr" / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert result["split_at_gaps"] == 1
    assert [(e["loco/first_step"], e["length"]) for e in episodes] == [(0, 10), (15, 15)]


def test_parquet_export_carries_joint_names_and_units(run_dir: Path, tmp_path: Path) -> None:
    assert export.main([str(run_dir), "--out", str(tmp_path / "pq"), "--no-progress"]) == 0
    schema = pq.read_schema(next((tmp_path / "pq").rglob("*.parquet")))
    assert json.loads(schema.metadata[b"loco.joint_names"]) == list(go1.JOINT_NAMES)
    units = json.loads(schema.metadata[b"loco.units"])
    assert units["tau"] == "N m" and units["sim_time"] == "s" == FIELDS_BY_NAME["sim_time"].unit
    assert schema.field("tau").metadata[b"unit"] == b"N m"


def test_export_cli_formats_and_collectors(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert export.main([str(run_dir), "--format", "foxglove", "--out", str(tmp_path / "f.mcap")]) == 0
    assert json.loads(capsys.readouterr().out)["messages"] > 0
    assert export.main([str(run_dir), "--format", "lerobot", "--out", str(tmp_path / "l"), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] > 0
    assert export.main([str(run_dir), "--format", "lerobot", "--out", str(tmp_path / "l")]) == 2
    assert "not empty" in capsys.readouterr().err
    rows_c1 = len(open_run(run_dir).read_columns(["step"], ["c1"])["step"])
    for fmt, out, count in (("parquet", "p1", "rows"), ("lerobot", "l1", "frames"), ("foxglove", "f1.mcap", "rows")):
        assert export.main([str(run_dir), "--format", fmt, "--out", str(tmp_path / out), "--collectors", "c1",
                            "--no-progress"]) == 0
        assert json.loads(capsys.readouterr().out)[count] == rows_c1
    assert pq.read_table(tmp_path / "p1").num_rows == rows_c1
    lr = pq.read_table(tmp_path / "l1" / "meta" / "episodes").to_pydict()
    assert set(lr["loco/collector_id"]) == {"c1"} and sum(lr["length"]) == rows_c1
    assert {c.topic.split("/")[2] for _, c, _ in _file_order(tmp_path / "f1.mcap") if c.topic != SCENE_TOPIC} == {"c1"}
    argv = [str(run_dir), "--exclude-collectors", "c0", "--out", str(tmp_path / "p2"), "--no-progress"]
    assert export.main(argv) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == rows_c1
    assert export.main([str(run_dir), "--collectors", "nope", "--out", str(tmp_path / "p3")]) == 2
    err = capsys.readouterr().err
    assert "no collector 'nope'" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "p3").exists()


def test_foxglove_and_lerobot_keep_a_lost_batchs_gap_and_drop_a_duplicate(tmp_path: Path) -> None:
    """A lost batch leaves its gap in the robot's sim time (never a jump back); a batch stored twice is
    exported once (a second recorder, an ingest of what was already recorded)."""
    written, writer = write_synthetic_run(tmp_path / "r", "r", collectors=("c0",), batches=4, envs=2, steps=5,
                                          episode_len=100, skip={"c0": [1]}, close=False)
    header, payload = written.batches["c0"][-1]
    writer.write_batch("c0", header.seq, payload, 1_800_000_000_000_000_000, header.created_unix_ns)  # twice
    writer.close()
    result = export_foxglove(tmp_path / "r", tmp_path / "f.mcap")
    assert result["duplicates_dropped"] == 2 * 5 and result["rows"] == 3 * 2 * 5
    ts = [m.log_time for _, c, m in _file_order(tmp_path / "f.mcap") if c.topic == "/loco/c0/env0/tf"]
    steps = np.diff(ts) // 20_000_000
    assert steps.tolist() == [1] * 4 + [6] + [1] * 4 + [1] + [1] * 4  # seq 1's five steps missing, no repeat
    lr = export_lerobot(tmp_path / "r", tmp_path / "lr")
    assert lr["duplicates_dropped"] == 10 and lr["frames"] == 30 and lr["split_at_gaps"] == 2  # one per robot
