"""Recordings other tools open: the mcap library's own reader, Foxglove schemas, LeRobot and Parquet metadata."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.exceptions import DecoderNotFoundError
from mcap.reader import make_reader

from pipeline.archive import export
from pipeline.archive.foxglove import SCHEMAS, export_foxglove, schema_text
from pipeline.archive.lerobot import export_lerobot
from pipeline.archive.mcap_decoder import DecoderFactory
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.sim import go1_constants as go1
from schemas import FIELD_NAMES, FIELDS_BY_NAME, header_of

PUBLISHED = Path(__file__).resolve().parents[1] / "data" / "foxglove"
_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def validate(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """JSON-schema check of the keywords the Foxglove and loco schemas use (type, properties, required,
    items, minimum, maximum); raises AssertionError naming the first violation."""
    kind = schema.get("type")
    if kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), f"{where}: {value!r} is not an integer"
    elif kind == "number":
        assert isinstance(value, int | float) and not isinstance(value, bool), f"{where}: {value!r} is not a number"
    elif kind is not None:
        assert isinstance(value, _TYPES[kind]), f"{where}: {value!r} is not {kind}"
    if "minimum" in schema:
        assert value >= schema["minimum"], f"{where}: {value} < {schema['minimum']}"
    if "maximum" in schema:
        assert value <= schema["maximum"], f"{where}: {value} > {schema['maximum']}"
    for name in schema.get("required", ()):
        assert name in value, f"{where}: {name!r} missing"
    for name, sub in schema.get("properties", {}).items():
        if isinstance(value, dict) and name in value:
            validate(value[name], sub, f"{where}.{name}")
    if "items" in schema:
        for i, item in enumerate(value):
            validate(item, schema["items"], f"{where}[{i}]")


def test_the_validator_can_fail() -> None:
    ft = json.loads((PUBLISHED / "FrameTransform.json").read_text())
    good = {"timestamp": {"sec": 1, "nsec": 2}, "parent_frame_id": "world", "child_frame_id": "a",
            "translation": {"x": 0.0, "y": 0, "z": 1.5}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1.0}}
    validate(good, ft)
    for bad in ({**good, "parent_frame_id": 3}, {**good, "timestamp": {"sec": 1, "nsec": 10**9}},
                {**good, "rotation": {"x": "0", "y": 0, "z": 0, "w": 1}}, {**good, "timestamp": {"sec": -1}}):
        with pytest.raises(AssertionError):
            validate(bad, ft)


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


def test_foxglove_channels_validate_against_the_published_schemas(run_dir: Path, tmp_path: Path) -> None:
    result = export_foxglove(run_dir, tmp_path / "fox.mcap")
    rows = sum(b.num_rows for _, b in open_run(run_dir).iter_batches())
    assert result["rows"] == rows and result["messages"] == 4 * rows
    published = {name: json.loads((PUBLISHED / f"{name.split('.')[1]}.json").read_text())
                 for name in ("foxglove.FrameTransform", "foxglove.PoseInFrame")}
    seen: dict[str, int] = {}
    last_time: dict[str, int] = {}
    with open(tmp_path / "fox.mcap", "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            own = json.loads(schema.data)
            if schema.name in published:  # the embedded schema is the published one, and the data fit it
                assert own == published[schema.name]
            body = json.loads(message.data)
            validate(body, published.get(schema.name, own), channel.topic)
            seen[schema.name] = seen.get(schema.name, 0) + 1
            assert message.log_time >= last_time.get(channel.topic, 0)  # each robot's messages in time order
            last_time[channel.topic] = message.log_time
            if schema.name == "foxglove.FrameTransform":
                q = body["rotation"]
                assert body["parent_frame_id"] == "world" and body["child_frame_id"].endswith("/trunk")
                assert {"x", "y", "z", "w"} == set(q)
            if schema.name == "loco.JointState":
                assert body["name"] == list(go1.JOINT_NAMES) and len(body["position"]) == 12
    assert seen == {name: rows for name in SCHEMAS.values()}
    assert json.loads(schema_text("loco.JointState"))["title"] == "loco.JointState"


def test_foxglove_pose_is_the_recorded_qpos(run_dir: Path, tmp_path: Path) -> None:
    export_foxglove(run_dir, tmp_path / "fox.mcap")
    header, batch = next(open_run(run_dir).iter_batches())
    qpos = np.stack(batch.column("qpos").to_numpy(zero_copy_only=False))
    env = batch.column("env_id").to_numpy()
    with open(tmp_path / "fox.mcap", "rb") as f:
        poses = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages(
            topics=[f"/loco/{header.collector_id}/env{int(env[0])}/base_pose"])]
    p = poses[0]["pose"]
    want = qpos[0]
    got = [p["position"]["x"], p["position"]["y"], p["position"]["z"], p["orientation"]["w"], p["orientation"]["x"]]
    np.testing.assert_allclose(got, want[[0, 1, 2, 3, 4]], rtol=1e-6)


def test_lerobot_export_info_and_parquet_columns(run_dir: Path, tmp_path: Path) -> None:
    result = export_lerobot(run_dir, tmp_path / "lr")
    out = Path(result["out"])
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 50 and info["codebase_version"] == "v2.1" and info["robot_type"] == "unitree_go1"
    cols = open_run(run_dir).read_columns(["episode_id", "collector_id", "step", "action", "reward"])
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
    files = sorted((out / "data").rglob("episode_*.parquet"))
    assert len(files) == len(keys)
    table = pq.read_table(files[0])
    assert set(table.column_names) == set(features)
    assert table.schema.field("action").type == pa.list_(pa.float32(), 12)
    assert table.column("frame_index").to_pylist() == sorted(table.column("frame_index").to_pylist())
    assert len(set(table.column("episode_index").to_pylist())) == 1
    meta = json.loads(table.schema.metadata[b"loco.features"])
    assert meta["observation.tau"]["units"] == ["N m"] * 12
    episodes = [json.loads(line) for line in (out / "meta" / "episodes.jsonl").read_text().splitlines()]
    assert sum(e["length"] for e in episodes) == info["total_frames"]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["next.reward"]["mean"][0] == pytest.approx(float(np.mean(cols["reward"])), rel=1e-5)
    assert stats["action"]["count"] == [info["total_frames"]] and len(stats["action"]["std"]) == 12


def test_parquet_export_carries_joint_names_and_units(run_dir: Path, tmp_path: Path) -> None:
    assert export.main([str(run_dir), "--out", str(tmp_path / "pq"), "--no-progress"]) == 0
    schema = pq.read_schema(next((tmp_path / "pq").rglob("*.parquet")))
    assert json.loads(schema.metadata[b"loco.joint_names"]) == list(go1.JOINT_NAMES)
    units = json.loads(schema.metadata[b"loco.units"])
    assert units["tau"] == "N m" and units["sim_time"] == "s" == FIELDS_BY_NAME["sim_time"].unit
    assert schema.field("tau").metadata[b"unit"] == b"N m"


def test_export_cli_formats(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert export.main([str(run_dir), "--format", "foxglove", "--out", str(tmp_path / "f.mcap")]) == 0
    assert json.loads(capsys.readouterr().out)["messages"] > 0
    assert export.main([str(run_dir), "--format", "lerobot", "--out", str(tmp_path / "l"), "--no-progress"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] > 0
    assert export.main([str(run_dir), "--format", "lerobot", "--out", str(tmp_path / "l")]) == 2
    assert "not empty" in capsys.readouterr().err
