"""Transition batch: round trips, upgrade from v1, and rejection of every kind of bad payload."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import SchemaError
from schemas.transition import (
    CURRENT_VERSION,
    FIELD_NAMES,
    FIELDS,
    FIELDS_BY_NAME,
    SCHEMA_NAME,
    BatchHeader,
    allocate_columns,
    arrow_schema,
    build_batch,
    concat,
    decode,
    encode,
    encode_columns,
    field_width,
    fields_for_version,
    header_of,
    to_numpy,
)

EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"
FLOAT_FIELDS = [f.name for f in FIELDS if f.is_float]
V1_FIELDS = [f for f in FIELDS if f.since == 1]


# ------------------------------------------------------------------------------------------ helpers


def _arrow_column(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """Arrow array for a (n,) or (n, w) numpy array, built with plain pyarrow (independent of schemas)."""
    if values.ndim == 1:
        return pa.array(values, type=type_)
    n, width = values.shape
    flat = pa.array(values.reshape(-1))
    if width == 0:
        return pa.FixedSizeListArray.from_buffers(type_, n, [None], children=[flat])
    return pa.FixedSizeListArray.from_arrays(flat, width)


def _metadata(header: BatchHeader, wire_version: int = 2, **overrides: bytes | None) -> dict[bytes, bytes]:
    """The header metadata as documented in schemas/README.md; ``key=None`` drops ``loco.<key>``."""
    meta = {
        b"loco.schema": SCHEMA_NAME.encode(),
        b"loco.version": str(wire_version).encode(),
        b"loco.run_id": header.run_id.encode(),
        b"loco.collector_id": header.collector_id.encode(),
        b"loco.seq": str(header.seq).encode(),
        b"loco.obs_dim": str(header.obs_dim).encode(),
        b"loco.policy_id": header.policy_id.encode(),
        b"loco.created_unix_ns": str(header.created_unix_ns).encode(),
    }
    if wire_version >= 2:
        meta[b"loco.reward_terms"] = json.dumps(list(header.reward_terms)).encode()
    for key, value in overrides.items():
        full = f"loco.{key}".encode()
        if value is None:
            meta.pop(full, None)
        else:
            meta[full] = value
    return meta


def _raw_payload(
    arrays: dict[str, pa.Array], metadata: dict[bytes, bytes] | None, n_batches: int = 1
) -> bytes:
    """An Arrow IPC stream written with plain pyarrow, bypassing build_batch's checks."""
    batch = pa.RecordBatch.from_pydict(arrays).replace_schema_metadata(metadata)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        for _ in range(n_batches):
            writer.write_batch(batch)
    return sink.getvalue().to_pybytes()


def _raw_arrays(header: BatchHeader, columns: dict[str, np.ndarray], version: int = 2) -> dict[str, pa.Array]:
    n_terms = header.n_terms if version >= 2 else 0
    return {
        f.name: _arrow_column(columns[f.name], f.arrow_type(header.obs_dim, n_terms))
        for f in fields_for_version(version)
    }


def _assert_columns_equal(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(FIELD_NAMES)
    for name in FIELD_NAMES:
        assert got[name].dtype == np.dtype(FIELDS_BY_NAME[name].dtype), name
        assert got[name].shape == want[name].shape, name
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


# ---------------------------------------------------------------------------------------- layout


def test_fields_describe_the_documented_layout() -> None:
    assert FIELD_NAMES[:4] == ("env_id", "episode_id", "step", "sim_time")
    assert len(set(FIELD_NAMES)) == len(FIELD_NAMES) == 23
    assert field_width("obs", 42, 3) == 42
    assert field_width("next_obs", 48, 3) == 48
    assert field_width("reward_terms", 42, 5) == 5
    assert field_width("qpos", 42, 3) == 19
    assert field_width("foot_contact", 42, 3) == 4
    assert field_width("reward", 42, 3) is None
    name, dtype, width = FIELDS_BY_NAME["qvel"][:3]
    assert (name, dtype, width) == ("qvel", "float32", 18)
    assert {f.name for f in FIELDS if f.since == 2} == {"policy_action", "reward_terms"}
    with pytest.raises(SchemaError, match="unknown column 'nope'"):
        field_width("nope", 42, 3)


def test_arrow_schema_matches_fields(header: BatchHeader) -> None:
    schema = arrow_schema(header)
    assert tuple(schema.names) == FIELD_NAMES
    assert schema.field("obs").type == pa.list_(pa.float32(), 42)
    assert schema.field("foot_contact").type == pa.list_(pa.bool_(), 4)
    assert schema.field("sim_time").type == pa.float64()
    assert schema.metadata[b"loco.schema"] == b"loco.TransitionBatch"
    assert schema.metadata[b"loco.version"] == b"2"


def test_readme_documents_every_column_and_header_key() -> None:
    readme = (Path(__file__).parents[2] / "schemas" / "README.md").read_text()
    for name in FIELD_NAMES:
        assert f"| `{name}` |" in readme, name
    for key in _metadata(BatchHeader("r", "c", 0, 1, "p", 0, ())):
        assert f"`{key.decode()}`" in readme, key


# ------------------------------------------------------------------------------------ round trips


@pytest.mark.parametrize(
    ("n", "obs_dim", "terms"),
    [(16, 42, ("a", "b", "c")), (1, 45, ()), (0, 42, ("a",)), (257, 3, tuple("abcdefgh"))],
)
def test_round_trip_is_exact(make_header, make_columns, n: int, obs_dim: int, terms: tuple[str, ...]) -> None:
    header = make_header(obs_dim=obs_dim, reward_terms=terms)
    columns = make_columns(n=n, obs_dim=obs_dim, n_terms=len(terms))
    batch = build_batch(header, columns)
    assert batch.num_rows == n
    assert header_of(batch) == header
    decoded_header, decoded = decode(encode(batch))
    assert decoded_header == header
    assert decoded.equals(batch)
    assert decoded.schema.metadata == batch.schema.metadata
    _assert_columns_equal(to_numpy(decoded), columns)


def test_allocate_columns_builds_a_valid_batch(header: BatchHeader) -> None:
    columns = allocate_columns(5, header.obs_dim, header.n_terms)
    assert columns["obs"].shape == (5, 42) and columns["obs"].dtype == np.float32
    assert columns["foot_contact"].shape == (5, 4) and columns["foot_contact"].dtype == np.bool_
    columns["obs"][:] = 1.5
    _assert_columns_equal(to_numpy(decode(encode_columns(header, columns))[1]), columns)


def test_encode_columns_equals_encode_build(header: BatchHeader, columns) -> None:
    assert encode_columns(header, columns) == encode(build_batch(header, columns))


def test_decoded_batch_reencodes_identically(header: BatchHeader, columns) -> None:
    payload = encode(build_batch(header, columns))
    assert encode(decode(payload)[1]) == payload


def test_to_numpy_is_zero_copy_for_numeric_columns(header: BatchHeader, columns) -> None:
    payload = encode(build_batch(header, columns))
    raw = np.frombuffer(payload, dtype=np.uint8)
    arrays = to_numpy(decode(payload)[1])
    for name in ("obs", "qpos", "reward", "sim_time", "episode_id"):
        assert np.shares_memory(arrays[name], raw), name
        assert not arrays[name].flags.writeable, name
    assert arrays["foot_contact"].dtype == np.bool_
    assert arrays["foot_contact"].shape == (16, 4)


def test_build_batch_casts_float64_and_keeps_float32_zero_copy(header: BatchHeader, columns) -> None:
    columns["qvel"] = columns["qvel"].astype(np.float64)
    batch = build_batch(header, columns)
    assert batch.schema.field("qvel").type == pa.list_(pa.float32(), 18)
    np.testing.assert_array_equal(to_numpy(batch)["qvel"], columns["qvel"].astype(np.float32))
    assert np.shares_memory(to_numpy(batch)["obs"], columns["obs"])


@pytest.mark.parametrize("kind", [bytearray, memoryview, pa.py_buffer])
def test_decode_accepts_buffer_types(header: BatchHeader, columns, kind) -> None:
    payload = encode(build_batch(header, columns))
    assert decode(kind(payload))[0] == header


def test_decode_misaligned_memoryview(header: BatchHeader, columns) -> None:
    payload = encode(build_batch(header, columns))
    shifted = memoryview(b"x" + payload)[1:]  # data no longer 8-byte aligned
    _assert_columns_equal(to_numpy(decode(shifted)[1]), columns)


def test_concat_joins_batches_of_one_layout(make_header, make_columns) -> None:
    a, b = make_columns(n=5, seed=1), make_columns(n=7, seed=2)
    joined = concat([build_batch(make_header(seq=0), a), build_batch(make_header(seq=1), b)])
    assert joined.num_rows == 12
    arrays = to_numpy(joined)
    np.testing.assert_array_equal(arrays["obs"], np.concatenate([a["obs"], b["obs"]]))
    contact = np.concatenate([a["foot_contact"], b["foot_contact"]])
    np.testing.assert_array_equal(arrays["foot_contact"], contact)
    assert b"loco.seq" not in joined.schema.metadata
    other = build_batch(make_header(obs_dim=45), make_columns(n=2, obs_dim=45))
    with pytest.raises(SchemaError, match="different obs_dim"):
        concat([build_batch(make_header(), a), other])
    with pytest.raises(SchemaError):
        concat([])


# ------------------------------------------------------------------------------------- version 1


def test_v1_payload_decodes_and_is_upgraded(make_header, make_columns) -> None:
    header = make_header(reward_terms=())
    columns = make_columns(n=9, n_terms=0)
    v1 = {f.name: columns[f.name] for f in V1_FIELDS}
    payload = _raw_payload(_raw_arrays(header, v1, version=1), _metadata(header, wire_version=1))
    got_header, batch = decode(payload)
    assert got_header == header
    assert got_header.version == CURRENT_VERSION
    assert got_header.reward_terms == ()
    assert tuple(batch.schema.names) == FIELD_NAMES
    arrays = to_numpy(batch)
    np.testing.assert_array_equal(arrays["policy_action"], columns["action"])
    assert arrays["reward_terms"].shape == (9, 0)
    assert arrays["reward_terms"].dtype == np.float32
    for f in V1_FIELDS:
        np.testing.assert_array_equal(arrays[f.name], columns[f.name], err_msg=f.name)
    # The upgraded batch is a valid v2 batch: it re-encodes and decodes to the same thing.
    again_header, again = decode(encode(batch))
    assert again_header == header and again.equals(batch)


def test_v1_payload_with_v2_columns_is_rejected(header: BatchHeader, columns) -> None:
    payload = _raw_payload(_raw_arrays(header, columns, version=2), _metadata(header, wire_version=1))
    with pytest.raises(SchemaError, match="unexpected column 'policy_action'"):
        decode(payload)


def test_v2_payload_without_v2_columns_is_rejected(header: BatchHeader, columns) -> None:
    payload = _raw_payload(_raw_arrays(header, columns, version=1), _metadata(header, wire_version=2))
    with pytest.raises(SchemaError, match="missing column 'policy_action'"):
        decode(payload)


# ------------------------------------------------------------------------------ header / metadata


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"version": b"3"}, "version 3 is newer"),
        ({"version": b"99"}, "version 99 is newer"),
        ({"version": b"0"}, "unknown version 0"),
        ({"version": b"-1"}, "unknown version -1"),
        ({"version": b"two"}, "'loco.version' is not an integer"),
        ({"version": None}, "'loco.version' missing"),
        ({"schema": b"loco.Other"}, "schema name is 'loco.Other'"),
        ({"schema": None}, "no 'loco.schema'"),
        ({"obs_dim": b"40"}, "column 'obs' has width 42, header says obs_dim 40"),
        ({"obs_dim": b"0"}, "obs_dim 0 out of range"),
        ({"obs_dim": b"042"}, "not an integer"),
        ({"seq": b"-3"}, "seq must be an int >= 0"),
        ({"seq": b"1.5"}, "not an integer"),
        ({"seq": None}, "'loco.seq' missing"),
        ({"run_id": b"a/b"}, "run_id 'a/b' must match"),
        ({"run_id": b"\xff"}, "'loco.run_id' is not utf-8"),
        ({"collector_id": b""}, "collector_id '' must match"),
        ({"policy_id": b""}, "policy_id must be a non-empty str"),
        ({"created_unix_ns": b"soon"}, "not an integer"),
        ({"reward_terms": b"[1, 2]"}, "not a JSON list of strings"),
        ({"reward_terms": b"{"}, "not JSON"),
        ({"reward_terms": b'["a", "b"]'}, "column 'reward_terms' has width 3, header names 2 reward terms"),
        ({"reward_terms": None}, "'loco.reward_terms' missing"),
    ],
)
def test_bad_header_is_rejected(header: BatchHeader, columns, override: dict, match: str) -> None:
    payload = _raw_payload(_raw_arrays(header, columns), _metadata(header, **override))
    with pytest.raises(SchemaError, match=match):
        decode(payload)


def test_no_metadata_is_rejected(header: BatchHeader, columns) -> None:
    with pytest.raises(SchemaError, match="no schema metadata"):
        decode(_raw_payload(_raw_arrays(header, columns), None))


@pytest.mark.parametrize(
    "change",
    [
        {"run_id": ""},
        {"run_id": "has space"},
        {"collector_id": "c*"},
        {"seq": -1},
        {"seq": True},
        {"seq": 1.0},
        {"obs_dim": 0},
        {"policy_id": ""},
        {"created_unix_ns": -5},
        {"reward_terms": ("a", "a")},
        {"reward_terms": ("a", "")},
        {"reward_terms": "abc"},
        {"version": 1},
        {"version": 3},
    ],
)
def test_header_constructor_validates(header: BatchHeader, change: dict) -> None:
    with pytest.raises(SchemaError, match="transition batch header"):
        dataclasses.replace(header, **change)


def test_header_accepts_list_of_terms(header: BatchHeader) -> None:
    assert dataclasses.replace(header, reward_terms=["x", "y"]).reward_terms == ("x", "y")


# ----------------------------------------------------------------------------------- build errors


def test_build_missing_and_extra_columns(header: BatchHeader, columns) -> None:
    missing = dict(columns)
    del missing["qacc"]
    with pytest.raises(SchemaError, match="missing column 'qacc'"):
        build_batch(header, missing)
    with pytest.raises(SchemaError, match="unexpected column 'extra'"):
        build_batch(header, {**columns, "extra": columns["reward"]})


@pytest.mark.parametrize(
    ("name", "shape", "match"),
    [
        ("obs", (16, 40), r"'obs' has shape \(16, 40\), expected \(16, 42\)"),
        ("next_obs", (16,), r"'next_obs' has shape \(16,\), expected \(16, 42\)"),
        ("qpos", (15, 19), r"'qpos' has shape \(15, 19\), expected \(16, 19\)"),
        ("reward", (16, 1), r"'reward' has shape \(16, 1\), expected \(16,\)"),
        ("reward_terms", (16, 2), r"'reward_terms' has shape \(16, 2\), expected \(16, 3\)"),
        ("foot_contact", (16, 3), r"'foot_contact' has shape \(16, 3\), expected \(16, 4\)"),
    ],
)
def test_build_wrong_shape(header: BatchHeader, columns, name: str, shape: tuple, match: str) -> None:
    columns[name] = np.zeros(shape, dtype=columns[name].dtype)
    with pytest.raises(SchemaError, match=match):
        build_batch(header, columns)


@pytest.mark.parametrize("name", FLOAT_FIELDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_build_rejects_non_finite(header: BatchHeader, columns, name: str, bad: float) -> None:
    values = columns[name].copy()
    values.reshape(16, -1)[5, -1] = bad
    columns[name] = values
    with pytest.raises(SchemaError, match=rf"column '{name}' has non-finite value .* at row 5"):
        build_batch(header, columns)


def test_build_rejects_float64_overflow(header: BatchHeader, columns) -> None:
    columns["tau"] = np.full((16, 12), 1e300)
    with pytest.raises(SchemaError, match="'tau' has non-finite value inf"):
        build_batch(header, columns)


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("obs", np.zeros((16, 42), dtype=bool), "dtype bool, expected float32"),
        ("step", np.zeros(16, dtype=np.float32), "dtype float32, expected int32"),
        ("terminated", np.zeros(16, dtype=np.int8), "dtype int8, expected bool"),
        ("env_id", np.full(16, 2**40), "outside the int32 range"),
        ("step", np.full(16, -1, dtype=np.int32), "'step' has negative values"),
        ("sim_time", np.full(16, -0.5), "'sim_time' has negative values"),
        ("obs", np.full((16, 42), "x"), "dtype <U1, expected float32"),
    ],
)
def test_build_rejects_bad_values(header: BatchHeader, columns, name: str, value, match: str) -> None:
    columns[name] = value
    with pytest.raises(SchemaError, match=match):
        build_batch(header, columns)


def test_build_accepts_non_contiguous_input(header: BatchHeader, columns) -> None:
    columns["obs"] = np.asfortranarray(columns["obs"])
    columns["qpos"] = np.concatenate([columns["qpos"], columns["qpos"]], axis=1)[:, ::2]
    _assert_columns_equal(to_numpy(build_batch(header, columns)), columns)


def test_encode_rejects_foreign_batch() -> None:
    with pytest.raises(SchemaError, match="no schema metadata"):
        encode(pa.record_batch({"x": [1, 2]}))
    with pytest.raises(SchemaError, match=r"needs a pyarrow\.RecordBatch"):
        encode(b"not a batch")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- decode errors


def test_decode_wrong_width_message(header: BatchHeader, columns) -> None:
    columns["obs"] = columns["obs"][:, :40]
    payload = _raw_payload(_raw_arrays(header, columns), _metadata(header))
    with pytest.raises(SchemaError) as info:
        decode(payload)
    assert str(info.value) == "transition batch: column 'obs' has width 40, header says obs_dim 42"


def test_decode_wrong_fixed_width(header: BatchHeader, columns) -> None:
    arrays = _raw_arrays(header, columns)
    arrays["qvel"] = _arrow_column(columns["qvel"][:, :17], pa.list_(pa.float32(), 17))
    with pytest.raises(SchemaError, match="'qvel' has width 17, expected 18"):
        decode(_raw_payload(arrays, _metadata(header)))


@pytest.mark.parametrize(
    ("name", "values", "match"),
    [
        ("obs", pa.array(np.zeros(16, np.float32)), "'obs' has type float, expected fixed_size_list"),
        ("reward", pa.array(np.zeros(16, np.float64)), "'reward' has type double, expected float"),
        ("step", pa.array(np.zeros(16, np.int64)), "'step' has type int64, expected int32"),
        ("terminated", pa.array(np.zeros(16, np.uint8)), "'terminated' has type uint8, expected bool"),
        ("obs", pa.array([[0.0] * 42] * 16, type=pa.list_(pa.float32())), "expected fixed_size_list"),
        ("qpos", pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(304)), 19), "fixed_size_list<float>"),
    ],
)
def test_decode_wrong_type(header: BatchHeader, columns, name: str, values: pa.Array, match: str) -> None:
    arrays = _raw_arrays(header, columns)
    arrays[name] = values
    with pytest.raises(SchemaError, match=match):
        decode(_raw_payload(arrays, _metadata(header)))


def test_decode_missing_extra_duplicate_column(header: BatchHeader, columns) -> None:
    arrays = _raw_arrays(header, columns)
    del arrays["next_qvel"]
    with pytest.raises(SchemaError, match="missing column 'next_qvel'"):
        decode(_raw_payload(arrays, _metadata(header)))
    arrays = _raw_arrays(header, columns)
    arrays["bonus"] = arrays["reward"]
    with pytest.raises(SchemaError, match="unexpected column 'bonus'"):
        decode(_raw_payload(arrays, _metadata(header)))
    arrays = _raw_arrays(header, columns)
    table = pa.RecordBatch.from_arrays([*arrays.values(), arrays["reward"]], names=[*arrays, "reward"])
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema.with_metadata(_metadata(header))) as writer:
        writer.write_batch(table.replace_schema_metadata(_metadata(header)))
    with pytest.raises(SchemaError, match="duplicate column 'reward'"):
        decode(sink.getvalue().to_pybytes())


def test_decode_reordered_columns_come_back_in_canonical_order(header: BatchHeader, columns) -> None:
    arrays = _raw_arrays(header, columns)
    reordered = dict(reversed(list(arrays.items())))
    got_header, batch = decode(_raw_payload(reordered, _metadata(header)))
    assert got_header == header
    assert tuple(batch.schema.names) == FIELD_NAMES
    _assert_columns_equal(to_numpy(batch), columns)


@pytest.mark.parametrize("name", FLOAT_FIELDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_decode_rejects_non_finite(header: BatchHeader, columns, name: str, bad: float) -> None:
    values = columns[name].copy()
    values.reshape(16, -1)[11, 0] = bad
    columns[name] = values
    payload = _raw_payload(_raw_arrays(header, columns), _metadata(header))
    with pytest.raises(SchemaError, match=rf"column '{name}' has non-finite value .* at row 11"):
        decode(payload)


@pytest.mark.parametrize("name", ["obs", "reward", "foot_contact", "env_id"])
def test_decode_rejects_nulls(header: BatchHeader, columns, name: str) -> None:
    arrays = _raw_arrays(header, columns)
    column = arrays[name]
    mask = pa.array([i == 3 for i in range(16)])
    if isinstance(column, pa.FixedSizeListArray):
        values = column.flatten()
        nulled = pa.FixedSizeListArray.from_arrays(
            pa.array([*values.to_pylist()[:-1], None], type=values.type), column.type.list_size
        )
    else:
        nulled = pa.array(column.to_pylist(), type=column.type, mask=mask.to_numpy(zero_copy_only=False))
    arrays[name] = nulled
    with pytest.raises(SchemaError, match=f"column '{name}' has null values"):
        decode(_raw_payload(arrays, _metadata(header)))


def test_decode_rejects_negative_step(header: BatchHeader, columns) -> None:
    columns["step"] = columns["step"] - 2000
    with pytest.raises(SchemaError, match="'step' has negative values"):
        decode(_raw_payload(_raw_arrays(header, columns), _metadata(header)))


def test_decode_needs_exactly_one_batch(header: BatchHeader, columns) -> None:
    arrays, meta = _raw_arrays(header, columns), _metadata(header)
    with pytest.raises(SchemaError, match="more than one record batch"):
        decode(_raw_payload(arrays, meta, n_batches=2))
    with pytest.raises(SchemaError, match="no record batch"):
        decode(_raw_payload(arrays, meta, n_batches=0))


def test_decode_rejects_trailing_bytes(header: BatchHeader, columns) -> None:
    payload = encode(build_batch(header, columns))
    with pytest.raises(SchemaError):
        decode(payload + b"\x00" * 8)
    with pytest.raises(SchemaError, match="bytes after the end of the stream"):
        decode(payload + EOS)


@pytest.mark.parametrize("data", [b"", b"\x00", EOS, b"ARROW1\x00\x00", b"{}" * 100, bytes(range(256))])
def test_decode_junk(data: bytes) -> None:
    with pytest.raises(SchemaError):
        decode(data)


@pytest.mark.parametrize("data", ["a string", 12, None, [b"x"]])
def test_decode_non_bytes(data) -> None:
    with pytest.raises(SchemaError, match="expected bytes"):
        decode(data)


def test_decode_arrow_file_format_is_rejected(header: BatchHeader, columns) -> None:
    batch = build_batch(header, columns)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_file(sink, batch.schema) as writer:
        writer.write_batch(batch)
    with pytest.raises(SchemaError):
        decode(sink.getvalue().to_pybytes())


# ------------------------------------------------------------------------------- truncation, fuzz


def _small_payload() -> bytes:
    rng = np.random.default_rng(3)
    header = BatchHeader("run-1", "c1", 0, 8, "random", 1, ("a", "b"))
    columns = {}
    for f in FIELDS:
        width = f.resolve_width(8, 2)
        shape = (4,) if width is None else (4, width)
        if f.dtype == "bool":
            columns[f.name] = rng.random(shape) < 0.5
        elif f.dtype.startswith("int"):
            columns[f.name] = rng.integers(0, 9, shape).astype(f.dtype)
        else:
            columns[f.name] = rng.random(shape).astype(f.dtype)
    return encode(build_batch(header, columns))


SMALL = _small_payload()


def test_every_prefix_is_rejected() -> None:
    cuts = sorted({*range(0, len(SMALL), 7), *range(len(SMALL) - 16, len(SMALL))})
    for cut in cuts:
        with pytest.raises(SchemaError):
            decode(SMALL[:cut])


def test_every_prefix_with_end_marker_is_rejected() -> None:
    # A cut stream that still ends in a well-formed end-of-stream marker must fail in the parser.
    for cut in range(0, len(SMALL) - len(EOS), 5):
        with pytest.raises(SchemaError):
            decode(SMALL[:cut] + EOS)


def test_large_payload_prefixes_are_rejected(header: BatchHeader, columns) -> None:
    payload = encode(build_batch(header, columns))
    for cut in (1, 8, 100, len(payload) // 3, len(payload) // 2, len(payload) - 9, len(payload) - 1):
        with pytest.raises(SchemaError):
            decode(payload[:cut])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=4096))
def test_random_bytes_only_raise_schema_error(data: bytes) -> None:
    with pytest.raises(SchemaError):
        decode(data)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=4096))
def test_random_bytes_after_a_valid_stream_start_only_raise_schema_error(tail: bytes) -> None:
    with pytest.raises(SchemaError):
        decode(SMALL[: len(SMALL) // 2] + tail)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, len(SMALL) - 1), st.integers(0, 255)), min_size=1, max_size=8))
def test_corrupted_payload_decodes_or_raises_schema_error(edits: list[tuple[int, int]]) -> None:
    data = bytearray(SMALL)
    for position, value in edits:
        data[position] = value
    try:
        header, batch = decode(bytes(data))
    except SchemaError:
        return
    # Whatever survives corruption is a fully valid batch.
    assert isinstance(header, BatchHeader)
    arrays = to_numpy(batch)
    assert all(np.isfinite(arrays[name]).all() for name in FLOAT_FIELDS)
