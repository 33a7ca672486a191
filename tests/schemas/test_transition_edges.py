"""Edges of ``schemas/transition.py`` that ``make mutate`` found untested (docs/mutation.md): value
checks on sliced and chunked columns, integer ranges at their limits, 20-character header ints, a
scalar ``env_id``, ``concat`` of one batch, the exact one-line refusals of build/encode/concat, and
float64 overflow as a SchemaError rather than a numpy warning."""

from __future__ import annotations

import warnings

import numpy as np
import pyarrow as pa
import pytest

from schemas import SchemaError
from schemas.transition import (
    CURRENT_VERSION,
    FIELDS_BY_NAME,
    KEY_VERSION,
    _meta_int,
    _prepare_column,
    build_batch,
    check_column_values,
    concat,
    encode,
    to_numpy,
)


def test_value_checks_see_only_the_rows_of_a_sliced_or_chunked_column(header, columns) -> None:
    """A NaN in row 3 of ``qvel``: a slice or chunk without row 3 passes, any piece holding it fails
    (the check reads the slice's own values, not its parent buffer from the offset on)."""
    cols = {k: v.copy() for k, v in columns.items()}
    cols["qvel"][3, 5] = np.nan
    with pytest.raises(SchemaError, match="non-finite"):
        build_batch(header, cols)
    clean = build_batch(header, columns)
    qvel = clean.column("qvel")
    values = qvel.values.to_numpy(zero_copy_only=False).copy()
    values[3 * 18 + 5] = np.nan
    bad = pa.FixedSizeListArray.from_arrays(pa.array(values), 18)
    field = FIELDS_BY_NAME["qvel"]
    check_column_values(field, bad.slice(0, 3))
    check_column_values(field, bad.slice(4, 5))
    for piece in (bad.slice(2, 2), bad.slice(3, 1), bad):
        with pytest.raises(SchemaError, match="qvel"):
            check_column_values(field, piece)
    check_column_values(field, pa.chunked_array([bad.slice(0, 3), bad.slice(4, 2)]))
    with pytest.raises(SchemaError, match="qvel"):
        check_column_values(field, pa.chunked_array([bad.slice(0, 2), bad.slice(2, 2)]))


def test_int_columns_take_the_whole_range_of_their_dtype() -> None:
    field = FIELDS_BY_NAME["episode_id"]  # int64: wider inputs (uint64) are range-checked
    info = np.iinfo(np.int64)
    ok = _prepare_column(field, np.array([0, info.max], dtype=np.uint64), 2, None)
    assert ok.dtype == np.int64 and ok.tolist() == [0, info.max]
    with pytest.raises(SchemaError, match="outside the int64 range"):
        _prepare_column(field, np.array([0, info.max + 1], dtype=np.uint64), 2, None)
    step = FIELDS_BY_NAME["step"]  # int32 from int64
    i32 = np.iinfo(np.int32)
    assert _prepare_column(step, np.array([i32.min, i32.max]), 2, None).tolist() == [i32.min, i32.max]
    for bad in ([i32.min - 1, 0], [0, i32.max + 1]):
        with pytest.raises(SchemaError, match="outside the int32 range"):
            _prepare_column(step, np.array(bad), 2, None)


def test_header_ints_of_twenty_characters() -> None:
    """int64's extremes are up to 20 characters (``-9223372036854775808``): read; 21: refused."""
    assert _meta_int({b"k": b"-9223372036854775808"}, b"k") == -(2**63)
    assert _meta_int({b"k": b"9" * 20}, b"k") == int("9" * 20)
    with pytest.raises(SchemaError, match="not an integer"):
        _meta_int({b"k": b"1" * 21}, b"k")


def test_scalar_env_id_is_a_schema_error(header, columns) -> None:
    cols = dict(columns)
    cols["env_id"] = np.int32(0)
    with pytest.raises(SchemaError, match="'env_id' must have shape"):
        build_batch(header, cols)


def test_concat_of_one_batch_is_that_batch(header, columns) -> None:
    batch = build_batch(header, columns)
    one = concat([batch])
    assert one.num_rows == batch.num_rows
    got, want = to_numpy(one), to_numpy(batch)
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)


def test_refusals_are_the_one_line_message_naming_the_problem(header, columns) -> None:
    """build_batch, encode and concat refuse with exactly their message (the whole line, so a
    garbled or empty message fails): wrong header type, scalar env_id, no batches, an old version."""
    with pytest.raises(SchemaError, match=r"^transition batch: header must be a BatchHeader, got dict$"):
        build_batch({"run_id": "r"}, columns)  # type: ignore[arg-type]
    cols = dict(columns)
    cols["env_id"] = np.int32(0)
    with pytest.raises(SchemaError, match=r"^transition batch: column 'env_id' must have shape \(n,\)$"):
        build_batch(header, cols)
    with pytest.raises(SchemaError, match=r"^transition batch: concat needs at least one batch$"):
        concat([])
    batch = build_batch(header, columns)
    old = batch.replace_schema_metadata({**batch.schema.metadata, KEY_VERSION: b"1"})
    v = CURRENT_VERSION
    with pytest.raises(SchemaError, match=rf"^transition batch: concat needs version {v} batches, got 1$"):
        concat([old])
    with pytest.raises(SchemaError, match=rf"^transition batch: can only encode version {v}, batch has 1$"):
        encode(old)
    with pytest.raises(SchemaError, match=r"^transition batch: encode needs a pyarrow\.RecordBatch, got bytes$"):
        encode(b"not a batch")  # type: ignore[arg-type]


def test_float64_overflow_is_a_schema_error_not_a_numpy_warning(header, columns) -> None:
    """1e300 does not fit float32: the cast's overflow is silenced and the check names the column,
    with warnings as errors (a RuntimeWarning "overflow encountered in cast" would fail here)."""
    cols = dict(columns)
    cols["tau"] = np.full(columns["tau"].shape, 1e300)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(SchemaError, match="'tau' has non-finite value inf"):
            build_batch(header, cols)


def test_a_schema_name_that_is_not_utf8_is_named_in_the_schema_error(header, columns) -> None:
    """A payload whose ``loco.schema`` value has a byte that is no UTF-8 (0xff in place of its first
    byte) is refused with the schema-name message, the bad byte shown as U+FFFD, not with a decoding
    error from deeper down."""
    from schemas import decode

    good = encode(build_batch(header, columns))
    assert good.count(b"loco.TransitionBatch") == 1
    bad = good.replace(b"loco.TransitionBatch", b"\xffoco.TransitionBatch")
    message = r"^transition batch: schema name is '\ufffdoco\.TransitionBatch', expected 'loco\.TransitionBatch'$"
    with pytest.raises(SchemaError, match=message):
        decode(bad)


def test_a_chunked_vector_column_of_no_chunks_passes_the_value_checks(header) -> None:
    """No chunks, no rows: nothing to refuse, for every vector field (the flat values of an empty
    chunked column keep the column's value type rather than inferring one from no chunks)."""
    from schemas.transition import FIELDS, arrow_schema

    schema = arrow_schema(header)
    vectors = [f for f in FIELDS if f.is_vector]
    assert len(vectors) > 5
    for field in vectors:
        check_column_values(field, pa.chunked_array([], type=schema.field(field.name).type))
