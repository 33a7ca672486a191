"""Events: round trips for every kind, and SchemaError for every malformed payload."""

from __future__ import annotations

import dataclasses
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import SchemaError
from schemas.events import EVENT_KINDS, EVENT_SCHEMA, EVENT_VERSION, Event, StartInfo, decode_event, encode_event

EPISODE_END = {"env_id": 3, "episode_id": 41, "length": 1000, "return": 812.5, "reason": "truncated"}
STOP = {"last_seq": 99, "transitions": 409600, "reason": "done"}


def _event(kind: str = "episode_end", data: dict | None = None) -> Event:
    if data is None:
        data = {"episode_end": EPISODE_END, "stop": STOP}.get(kind, {})
    return Event("run-1", "c0", kind, time_unix_ns=1_700_000_000_000_000_001, data=data)


def _wire(**changes: object) -> bytes:
    """Valid episode_end JSON with top-level keys changed (``key=...``) or removed (``key=DROP``)."""
    obj = json.loads(encode_event(_event()))
    for key, value in changes.items():
        if value is DROP:
            obj.pop(key)
        else:
            obj[key] = value
    return json.dumps(obj).encode()


DROP = object()

START = {"schema_version": 2, "obs_dim": 42, "obs_extras": ["imu"], "action_dim": 12, "ctrl_dt": 0.02,
         "sim_dt": 0.005, "reward_terms": ["tracking", "alive"], "policy_id": "expert/3", "envs": 64,
         "batch_steps": 64, "seed": 7, "noise": 0.0, "episode_s": 20.0, "checkpoint": None, "pid": 12, "host": "h"}


def test_start_event_is_typed_and_gives_the_layout() -> None:
    event = decode_event(encode_event(_event("start", START)))
    info = event.start
    assert info.obs_extras == ("imu",) and info.layout.obs_dim == 42
    assert info.layout.reward_terms == ("tracking", "alive")
    assert info.layout.mismatch(info.layout) is None
    other = StartInfo.from_data({**START, "obs_dim": 5}).layout
    assert info.layout.mismatch(other) == "obs_dim 5, the run's is 42"
    assert info.layout.batch_mismatch(42, ("tracking",)) is not None


@pytest.mark.parametrize(("change", "match"), [
    ({}, None), ({"obs_dim": 0}, "obs_dim must be int>=1"), ({"ctrl_dt": "0.02"}, "ctrl_dt must be float>0"),
    ({"reward_terms": [1]}, "reward_terms must be a list of str"), ({"host": None}, "host must be str"),
    ({"extra": 1}, "unexpected key 'extra'"), ({"policy_id": DROP}, "missing key 'policy_id'"),
])
def test_start_event_data_is_checked(change: dict, match: str | None) -> None:
    data = {k: v for k, v in {**START, **change}.items() if v is not DROP}
    if match is None:
        assert _event("start", data).data == data
        return
    with pytest.raises(SchemaError, match=match):
        _event("start", data)
    with pytest.raises(SchemaError):
        _event("start", {})


@pytest.mark.parametrize(
    ("kind", "data"),
    [
        ("episode_end", EPISODE_END),
        ("episode_end", {**EPISODE_END, "reason": "terminated", "return": -3.25, "length": 1}),
        ("stop", STOP),
        ("stop", {"last_seq": -1, "transitions": 0, "reason": "signal"}),
        ("start", START),
        ("heartbeat", {"transitions": 123, "rate_hz": 2450.5, "nested": {"a": [1, None, True, "x"]}}),
        ("error", {"message": "mujoco: simulation unstable at step 12"}),
    ],
)
def test_round_trip(kind: str, data: dict) -> None:
    event = _event(kind, data)
    payload = encode_event(event)
    assert isinstance(payload, bytes)
    decoded = decode_event(payload)
    assert decoded == event
    assert decoded.data == data
    assert decode_event(payload.decode()) == event
    assert decode_event(memoryview(payload)) == event
    assert encode_event(decoded) == payload


def test_wire_format() -> None:
    obj = json.loads(encode_event(_event()))
    assert obj == {
        "schema": "loco.Event",
        "version": 1,
        "run_id": "run-1",
        "collector_id": "c0",
        "kind": "episode_end",
        "time_unix_ns": 1_700_000_000_000_000_001,
        "data": EPISODE_END,
    }
    assert EVENT_SCHEMA == "loco.Event" and EVENT_VERSION == 1
    assert sorted(EVENT_KINDS) == ["episode_end", "error", "heartbeat", "start", "stop"]


def test_data_is_copied_and_normalised() -> None:
    data = {**EPISODE_END, "return": 12}
    event = _event(data=data)
    data["env_id"] = 99
    assert event.data["env_id"] == 3
    assert event.data["return"] == 12.0 and isinstance(event.data["return"], float)
    tupled = _event("heartbeat", {"extras": ("a", "b")})
    assert tupled.data == {"extras": ["a", "b"]}
    assert hash(event) == hash(_event())


def test_unicode_survives() -> None:
    event = _event("error", {"message": "Schrittweite zu groß — ünstable ✗"})
    assert decode_event(encode_event(event)) == event


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (b"", "not valid JSON"),
        (b"{", "not valid JSON"),
        (b"\xff\xfe", "not utf-8"),
        (b"[1, 2]", "expected a JSON object, got list"),
        (b'"episode_end"', "expected a JSON object, got str"),
        (b"null", "expected a JSON object, got NoneType"),
        (_wire(schema="loco.Other"), "schema name is 'loco.Other'"),
        (_wire(schema=DROP), "schema name is None"),
        (_wire(version=2), "version 2 is newer than this reader"),
        (_wire(version=0), "unknown version 0"),
        (_wire(version="1"), "version must be an int"),
        (_wire(version=True), "version must be an int"),
        (_wire(version=1.0), "version must be an int"),
        (_wire(kind="explode"), "unknown kind 'explode'"),
        (_wire(kind=DROP), "missing key 'kind'"),
        (_wire(extra=1), "unexpected key 'extra'"),
        (_wire(run_id="a/b"), "run_id 'a/b' must match"),
        (_wire(run_id=7), "run_id 7 must match"),
        (_wire(collector_id=""), "collector_id '' must match"),
        (_wire(time_unix_ns=-1), "time_unix_ns must be an int >= 0"),
        (_wire(time_unix_ns=1.5), "time_unix_ns must be an int >= 0"),
        (_wire(time_unix_ns=2**64), "time_unix_ns must be an int >= 0"),
        (_wire(data=[1]), "data must be a JSON object"),
        (_wire(data={**EPISODE_END, "length": 0}), "length must be an int >= 1"),
        (_wire(data={**EPISODE_END, "env_id": -1}), "env_id must be an int >= 0"),
        (_wire(data={**EPISODE_END, "episode_id": "41"}), "episode_id must be an int >= 0"),
        (_wire(data={**EPISODE_END, "length": True}), "length must be an int >= 1"),
        (_wire(data={**EPISODE_END, "return": "high"}), "return must be a finite number"),
        (_wire(data={**EPISODE_END, "return": 10**400}), "return must be a finite number"),
        (_wire(data={**EPISODE_END, "reason": "crashed"}), "reason must be one of"),
        (_wire(data={**EPISODE_END, "bonus": 1}), "unexpected key 'bonus'"),
        (_wire(data={"env_id": 3}), "missing key"),
        (_wire(kind="stop", data={**STOP, "last_seq": -2}), "last_seq must be an int >= -1"),
        (_wire(kind="stop", data={**STOP, "transitions": 1.0}), "transitions must be an int >= 0"),
        (_wire(kind="stop", data={**STOP, "reason": ""}), "reason must be a non-empty str"),
        (_wire(kind="stop", data=EPISODE_END), "missing key 'last_seq'"),
        (b'{"schema": "loco.Event", "schema": "loco.Event"}', "duplicate key 'schema'"),
        (encode_event(_event()).replace(b"812.5", b"NaN"), "non-finite number NaN"),
        (encode_event(_event()).replace(b"812.5", b"-Infinity"), "non-finite number -Infinity"),
        (encode_event(_event()).replace(b"812.5", b"1e999"), "non-finite number inf"),
        (b"[" * 100_000 + b"]" * 100_000, "not valid JSON"),
        (b" " * (2 << 20), "larger than"),
    ],
)
def test_bad_payload_is_rejected(payload: bytes, match: str) -> None:
    with pytest.raises(SchemaError, match=match) as info:
        decode_event(payload)
    assert "\n" not in str(info.value)
    assert str(info.value).startswith("event")


def test_deeply_nested_free_data_is_rejected() -> None:
    nested: object = 1
    for _ in range(100):
        nested = [nested]
    with pytest.raises(SchemaError, match="nested deeper than"):
        _event("heartbeat", {"x": nested})
    wire = _wire(kind="heartbeat", data={"x": nested})
    with pytest.raises(SchemaError, match="nested deeper than"):
        decode_event(wire)


@pytest.mark.parametrize(
    "change",
    [
        {"kind": "nope"},
        {"run_id": ""},
        {"time_unix_ns": True},
        {"version": 2},
        {"data": {**EPISODE_END, "return": float("nan")}},
        {"data": {**EPISODE_END, "return": float("inf")}},
        {"data": "x"},
    ],
)
def test_constructor_validates(change: dict) -> None:
    with pytest.raises(SchemaError):
        dataclasses.replace(_event(), **change)


@pytest.mark.parametrize(
    "data", [{1: "x"}, {"x": object()}, {"x": {1, 2}}, {"x": b"bytes"}, {"x": float("nan")}]
)
def test_free_data_must_be_json_safe(data: dict) -> None:
    with pytest.raises(SchemaError):
        _event("heartbeat", data)


def test_encode_needs_an_event() -> None:
    with pytest.raises(SchemaError):
        encode_event({"kind": "stop"})  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_only_raise_schema_error(data: bytes) -> None:
    try:
        decode_event(data)
    except SchemaError:
        return
    raise AssertionError(f"decoded random bytes {data!r}")


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=4), children, max_size=3),
    max_leaves=6,
)


@settings(max_examples=200, deadline=None)
@given(
    st.fixed_dictionaries(
        {},
        optional={
            "schema": st.sampled_from(["loco.Event", "x"]) | _json_values,
            "version": st.sampled_from([1, 2]) | _json_values,
            "run_id": st.sampled_from(["run-1"]) | _json_values,
            "collector_id": st.sampled_from(["c0"]) | _json_values,
            "kind": st.sampled_from(sorted(EVENT_KINDS)) | _json_values,
            "time_unix_ns": st.integers(-5, 2**64) | _json_values,
            "data": st.sampled_from([EPISODE_END, STOP, {}]) | _json_values,
        },
    )
)
def test_random_objects_decode_or_raise_schema_error(obj: dict) -> None:
    payload = json.dumps(obj).encode()
    try:
        event = decode_event(payload)
    except SchemaError:
        return
    assert decode_event(encode_event(event)) == event
