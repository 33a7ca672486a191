"""Run and checkpoint manifests: round trips, version handling, rejection of junk."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import schemas.manifest as manifest_module
from schemas import SchemaError
from schemas.manifest import CheckpointManifest, CollectorAccount, RunManifest

SHA = hashlib.sha256(b"weights").hexdigest()


def _account(**changes: object) -> CollectorAccount:
    base = {
        "received": 97,
        "recovered": 1,
        "duplicates": 2,
        "missing": 4,
        "gaps": ((3, 4), (10, 11)),
        "quarantined": 1,
        "transitions": 98 * 4096,
        "last_seq": 101,
        "lost": False,
        "stopped": True,
    }
    return CollectorAccount(**{**base, **changes})


def _run(**changes: object) -> RunManifest:
    base: dict = {
        "run_id": "run-1",
        "created_unix_ns": 1_700_000_000_000_000_000,
        "git_rev": "0123abcd",
        "ctrl_dt": 0.02,
        "sim_dt": 0.005,
        "obs_dim": 45,
        "obs_extras": ("base_ang_vel",),
        "config": {"n_envs": 64, "collectors": 2, "policy": {"kind": "expert", "noise": 0.1}, "tags": ["a"]},
        "collectors": {"c0": _account(), "c1": CollectorAccount(lost=True, last_seq=5, received=6)},
        "segments": ("run-1-0000.mcap", "run-1-0001.mcap"),
        "finished": True,
        "errors": ("c1: liveliness lost",),
    }
    return RunManifest(**{**base, **changes})


def _checkpoint(**changes: object) -> CheckpointManifest:
    base: dict = {
        "variant": "lnn_full",
        "version": 3,
        "created_unix_ns": 1_700_000_000_000_000_000,
        "git_rev": "0123abcd",
        "config": {"lr": 3e-4, "hidden": [256, 256]},
        "data_hash": "blake2b:" + "ab" * 16,
        "samples": 1_000_000,
        "wall_time_s": 3600.5,
        "metrics": {"val_loss": 0.0123, "rollout_err_1s": 0.2},
        "weights_file": "weights.pt",
        "sha256": SHA,
    }
    return CheckpointManifest(**{**base, **changes})


def _edit(text: str, **changes: object) -> str:
    obj = json.loads(text)
    for key, value in changes.items():
        if value is DROP:
            obj.pop(key)
        else:
            obj[key] = value
    return json.dumps(obj)


DROP = object()


# ---------------------------------------------------------------------------------------- run manifest


def test_run_manifest_round_trip() -> None:
    manifest = _run()
    text = manifest.to_json()
    assert RunManifest.from_json(text) == manifest
    assert RunManifest.from_json(text.encode()) == manifest
    assert RunManifest.from_json(text).to_json() == text
    obj = json.loads(text)
    assert obj["schema"] == "loco.RunManifest" and obj["schema_version"] == 1
    assert obj["collectors"]["c0"]["gaps"] == [[3, 4], [10, 11]]


def test_run_manifest_defaults_and_list_inputs() -> None:
    minimal = RunManifest("run-2", 0, "unknown", 0.02, 0.005, 42)
    assert minimal.collectors == {} and minimal.segments == () and not minimal.finished
    assert RunManifest.from_json(minimal.to_json()) == minimal
    listed = dataclasses.replace(minimal, segments=["run-2-0000.mcap"], errors=["x"], obs_extras=["imu"])
    assert listed.segments == ("run-2-0000.mcap",) and listed.errors == ("x",) and listed.obs_extras == ("imu",)
    from_dicts = dataclasses.replace(minimal, collectors={"c0": _account().to_dict()})
    assert from_dicts.collectors["c0"] == _account()


def test_manifest_copies_config() -> None:
    config = {"a": [1, 2]}
    manifest = _run(config=config)
    config["a"].append(3)
    assert manifest.config == {"a": [1, 2]}


def test_collector_account_rules() -> None:
    assert _account(gaps=[[3, 4], [5, 6]], missing=4).gaps == ((3, 6),)  # adjacent ranges merged
    assert CollectorAccount().last_seq == -1
    with pytest.raises(SchemaError, match="missing is 3 but gaps cover 4"):
        _account(missing=3)
    with pytest.raises(SchemaError, match="sorted and disjoint"):
        _account(gaps=((10, 11), (3, 4)))
    with pytest.raises(SchemaError, match="sorted and disjoint"):
        _account(gaps=((3, 10), (5, 6)), missing=10)
    with pytest.raises(SchemaError, match=r"not within 0\.\.last_seq"):
        _account(gaps=((3, 4), (100, 103)), missing=6)
    with pytest.raises(SchemaError, match="not within"):
        _account(gaps=((4, 3),), missing=0)
    with pytest.raises(SchemaError, match=r"not \[first, last\] ints"):
        _account(gaps=((3, 4, 5),), missing=3)
    with pytest.raises(SchemaError, match="last_seq must be an int >= -1"):
        _account(last_seq=-2, gaps=(), missing=0)
    with pytest.raises(SchemaError, match="received must be an int"):
        _account(received=-1)
    with pytest.raises(SchemaError, match="lost must be a bool"):
        _account(lost=1)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"schema": "loco.CheckpointManifest"}, "schema name is 'loco.CheckpointManifest'"),
        ({"schema": DROP}, "schema name is None"),
        ({"schema_version": 2}, "schema_version 2 is newer than this reader"),
        ({"schema_version": 0}, "unknown schema_version 0"),
        ({"schema_version": "1"}, "schema_version must be an int"),
        ({"run_id": "../etc"}, "run_id '../etc' must match"),
        ({"obs_dim": "45"}, "obs_dim must be an int >= 1"),
        ({"obs_dim": 0}, "obs_dim must be an int >= 1"),
        ({"ctrl_dt": 0}, "ctrl_dt must be a finite number > 0"),
        ({"sim_dt": "fast"}, "sim_dt must be a finite number > 0"),
        ({"sim_dt": 1e999}, "non-finite number Infinity in JSON"),
        ({"created_unix_ns": -1}, "created_unix_ns must be an int >= 0"),
        ({"git_rev": None}, "git_rev must be a str"),
        ({"finished": "yes"}, "finished must be a bool"),
        ({"config": [1]}, "config must be a JSON object"),
        ({"obs_extras": "imu"}, "obs_extras must be a JSON list"),
        ({"segments": ["../x.mcap"]}, "segment must be a plain file name"),
        ({"segments": [3]}, "segments must be a list of str"),
        ({"errors": [None]}, "errors must be a list of str"),
        ({"collectors": []}, "collectors must be a JSON object"),
        ({"collectors": {"c/0": CollectorAccount().to_dict()}}, "collector_id 'c/0' must match"),
        ({"collectors": {"c0": {"received": 1}}}, "collector account: missing key"),
        ({"collectors": {"c0": {**CollectorAccount().to_dict(), "extra": 1}}}, "unexpected key 'extra'"),
        ({"collectors": {"c0": 5}}, "collector account: expected a JSON object"),
        ({"extra": 1}, "unexpected key 'extra'"),
        ({"segments": DROP}, "missing key 'segments'"),
    ],
)
def test_run_manifest_rejects_bad_json(change: dict, match: str) -> None:
    with pytest.raises(SchemaError, match=match) as info:
        RunManifest.from_json(_edit(_run().to_json(), **change))
    assert "\n" not in str(info.value)


def test_older_known_version_is_upgraded(monkeypatch: pytest.MonkeyPatch) -> None:
    """Simulate two future versions: each upgrade step marks the manifest it rewrites, so a v1 file
    loads through both steps in order, a v2 file through the second only, and a v3 file through none."""
    def v1_to_v2(obj: dict) -> dict:
        return {**obj, "schema_version": 2, "errors": [*obj["errors"], "upgraded 1->2"]}

    def v2_to_v3(obj: dict) -> dict:
        return {**obj, "schema_version": 3, "errors": [*obj["errors"], "upgraded 2->3"]}

    text_v1 = _run().to_json()
    base = list(_run().errors)
    monkeypatch.setattr(manifest_module, "RUN_MANIFEST_VERSION", 3)
    monkeypatch.setattr(manifest_module, "_RUN_UPGRADES", {1: v1_to_v2, 2: v2_to_v3})
    assert list(RunManifest.from_json(text_v1).errors) == [*base, "upgraded 1->2", "upgraded 2->3"]
    assert list(RunManifest.from_json(_edit(text_v1, schema_version=2)).errors) == [*base, "upgraded 2->3"]
    assert RunManifest.from_json(_edit(text_v1, schema_version=3)) == _run()
    assert json.loads(_run().to_json())["schema_version"] == 3
    with pytest.raises(SchemaError, match="schema_version 4 is newer"):
        RunManifest.from_json(_edit(text_v1, schema_version=4))


# --------------------------------------------------------------------------------- checkpoint manifest


def test_checkpoint_manifest_round_trip() -> None:
    manifest = _checkpoint()
    text = manifest.to_json()
    assert CheckpointManifest.from_json(text) == manifest
    assert CheckpointManifest.from_json(text).to_json() == text
    obj = json.loads(text)
    assert obj["schema"] == "loco.CheckpointManifest" and obj["schema_version"] == 1 and obj["version"] == 3


def test_checkpoint_metrics_ints_become_floats() -> None:
    manifest = _checkpoint(metrics={"epochs": 10})
    assert manifest.metrics == {"epochs": 10.0} and isinstance(manifest.metrics["epochs"], float)
    assert CheckpointManifest.from_json(manifest.to_json()) == manifest


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"schema": "loco.RunManifest"}, "schema name is 'loco.RunManifest'"),
        ({"schema_version": 7}, "schema_version 7 is newer"),
        ({"variant": "a b"}, "variant 'a b' must match"),
        ({"version": -1}, "version must be an int >= 0"),
        ({"version": "3"}, "version must be an int >= 0"),
        ({"samples": 1.5}, "samples must be an int >= 0"),
        ({"wall_time_s": -1.0}, "wall_time_s must be a finite number >= 0"),
        ({"metrics": {"loss": "low"}}, "metric 'loss' must be a finite number"),
        ({"metrics": {"loss": True}}, "metric 'loss' must be a finite number"),
        ({"metrics": [1]}, "metrics must be a mapping"),
        ({"data_hash": ""}, "data_hash must be a non-empty str"),
        ({"weights_file": "../../etc/passwd"}, "weights_file must be a plain file name"),
        ({"weights_file": "/abs.pt"}, "weights_file must be a plain file name"),
        ({"weights_file": ".."}, "weights_file must be a plain file name"),
        ({"sha256": SHA.upper()}, "sha256 must be 64 lowercase hex digits"),
        ({"sha256": SHA[:-1]}, "sha256 must be 64 lowercase hex digits"),
        ({"sha256": DROP}, "missing key 'sha256'"),
        ({"pickle": "gASV"}, "unexpected key 'pickle'"),
    ],
)
def test_checkpoint_manifest_rejects_bad_json(change: dict, match: str) -> None:
    with pytest.raises(SchemaError, match=match):
        CheckpointManifest.from_json(_edit(_checkpoint().to_json(), **change))


def test_constructors_reject_non_json_values() -> None:
    with pytest.raises(SchemaError, match="non-finite"):
        _run(config={"x": float("nan")})
    with pytest.raises(SchemaError, match="not JSON-safe"):
        _run(config={"x": object()})
    with pytest.raises(SchemaError, match="metric 'loss' must be a finite number"):
        _checkpoint(metrics={"loss": float("inf")})


@pytest.mark.parametrize(
    "text",
    ["", "{", "[]", "null", '"loco.RunManifest"', "NaN", b"\xff", '{"schema": "loco.RunManifest"}'],
)
@pytest.mark.parametrize("cls", [RunManifest, CheckpointManifest])
def test_junk_is_rejected(cls, text: str | bytes) -> None:
    with pytest.raises(SchemaError):
        cls.from_json(text)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300) | st.binary(max_size=300))
def test_random_text_only_raises_schema_error(text: str | bytes) -> None:
    for cls in (RunManifest, CheckpointManifest):
        with pytest.raises(SchemaError):
            cls.from_json(text)


@settings(max_examples=200, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(sorted(json.loads(_run().to_json()))),
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5) | st.lists(st.integers()),
    )
)
def test_random_field_values_only_raise_schema_error(changes: dict) -> None:
    text = _edit(_run().to_json(), **changes)
    try:
        manifest = RunManifest.from_json(text)
    except SchemaError:
        return
    assert RunManifest.from_json(manifest.to_json()) == manifest
