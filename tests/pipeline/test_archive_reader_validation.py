"""read_columns(validate=True): deferred, vectorised value checks give exactly the results of decoding
every stored batch one by one with ``schemas.decode`` (values, errors, skipped batches, error order)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

import pipeline.archive.reader as reader_module
from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import open_run
from pipeline.archive.synthetic import SyntheticCollector
from pipeline.archive.writer import SegmentWriter, WriterConfig
from schemas import FIELD_NAMES, FIELDS_BY_NAME, SchemaError, build_batch, decode, encode, to_numpy
from schemas.transition import check_column_values, decode_layout

ALL = [*FIELD_NAMES, "collector_id", "seq", "log_time_ns"]
Payloads = list[tuple[str, int, bytes]]  # (collector, seq, payload) in file order


# ------------------------------------------------------------------------------------------ helpers


def _payloads(sizes: dict[str, list[int]], obs_dim: dict[str, int] | None = None) -> Payloads:
    """Valid payloads, round-robin over the collectors; ``sizes[c][i]`` = rows (envs x 1 step) of batch i."""
    gens = {c: SyntheticCollector("r", c, envs=1, steps=1, seed=k, obs_dim=(obs_dim or {}).get(c, 42))
            for k, c in enumerate(sizes)}
    out: Payloads = []
    for i in range(max(len(v) for v in sizes.values())):
        for c, gen in gens.items():
            if i < len(sizes[c]):
                gen.envs = sizes[c][i]
                header, payload = gen.next_payload()
                out.append((c, header.seq, payload))
    return out


def _write(run_dir: Path, payloads: Payloads, chunk_size: int = 64 * 1024, close: bool = True, **config) -> Path:
    writer = SegmentWriter(run_dir, "r", WriterConfig(attach_mjcf=False, chunk_size=chunk_size, **config))
    for i, (collector, seq, payload) in enumerate(payloads):
        writer.write_batch(collector, seq, payload, 1_700_000_000_000_000_000 + i, time.time_ns())
    if close:
        writer.close()
    else:
        writer.flush()
    return run_dir


def _expected(payloads: Payloads) -> dict[str, np.ndarray]:
    """What a one-by-one decode gives: columns of every payload that decodes, in file order."""
    parts: dict[str, list[np.ndarray]] = {name: [] for name in ALL}
    for i, (collector, _, payload) in enumerate(payloads):
        try:
            header, batch = decode(payload)
        except SchemaError:
            continue
        for name, values in to_numpy(batch).items():
            parts[name].append(values)
        n = batch.num_rows
        parts["collector_id"].append(np.full(n, collector))
        parts["seq"].append(np.full(n, header.seq, np.int64))
        parts["log_time_ns"].append(np.full(n, 1_700_000_000_000_000_000 + i, np.int64))
    return {name: np.concatenate(arrays) for name, arrays in parts.items()}


def _assert_columns_equal(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    for name, values in want.items():
        assert got[name].shape == values.shape and got[name].dtype == values.dtype, name
        np.testing.assert_array_equal(got[name], values, err_msg=name)
        if name in FIELD_NAMES:
            assert got[name].flags.writeable and got[name].flags.c_contiguous and got[name].flags.owndata


def _tampered(payload: bytes, name: str, change: Callable[[np.ndarray], object]) -> bytes:
    """``payload`` with column ``name`` changed by ``change(values)`` (in place, on a copy), encoded
    without the value checks of ``build_batch`` (``encode`` checks the layout only)."""
    _, batch = decode(payload)
    values = to_numpy(batch)[name].copy()
    replaced = change(values)
    arrays = list(batch.columns)
    index = FIELD_NAMES.index(name)
    if isinstance(replaced, pa.Array):
        arrays[index] = replaced
    elif values.ndim == 1:
        arrays[index] = pa.array(values, type=batch.schema.field(index).type)
    else:
        arrays[index] = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
    return encode(pa.RecordBatch.from_arrays(arrays, schema=batch.schema))


def _set(row: int, value: float) -> Callable[[np.ndarray], None]:
    def change(values: np.ndarray) -> None:
        values[row] = value

    return change


def _null_at(row: int) -> Callable[[np.ndarray], pa.Array]:
    def change(values: np.ndarray) -> pa.Array:
        mask = np.zeros(len(values), bool)
        mask[row] = True
        return pa.array(values, mask=mask)

    return change


BAD_VALUES = {
    "nan obs": ("obs", _set(3, np.nan)),
    "inf reward": ("reward", _set(0, np.inf)),
    "-inf sim_time": ("sim_time", _set(2, -np.inf)),
    "negative env_id": ("env_id", _set(1, -1)),
    "negative sim_time": ("sim_time", _set(4, -0.5)),
    "null reward": ("reward", _null_at(2)),
}
CHUNK_SIZES = [1024, 256 * 1024, 8 * 2**20]  # one batch per chunk, a few, all of them


@pytest.fixture(autouse=True, params=["group-per-chunk", "default-groups"])
def _group_bytes(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Run every test with read_columns checking each MCAP chunk on its own, and with its default
    grouping (these small runs then mostly form one group per segment)."""
    if request.param == "group-per-chunk":
        monkeypatch.setattr(reader_module, "_GROUP_BYTES", 0)


# ---------------------------------------------------------------------------------------- tests


@pytest.mark.parametrize("chunk_size", CHUNK_SIZES)
def test_columns_equal_a_one_by_one_decode_for_small_and_large_batches(tmp_path: Path, chunk_size: int) -> None:
    # c0's batches are large (copied into the result batch by batch), c1's small (concatenated first)
    payloads = _payloads({"c0": [700, 650, 3, 720, 690], "c1": [5, 1, 7, 0, 9, 4, 6]})
    run = open_run(_write(tmp_path, payloads, chunk_size))
    want = _expected(payloads)
    _assert_columns_equal(run.read_columns(ALL), want)
    _assert_columns_equal(run.read_columns(ALL, validate=False), want)
    some = run.read_columns(["obs", "seq", "reward"], collectors=["c1"])
    rows = want["collector_id"] == "c1"
    _assert_columns_equal(some, {"obs": want["obs"][rows], "seq": want["seq"][rows], "reward": want["reward"][rows]})


@pytest.mark.parametrize("chunk_size", CHUNK_SIZES)
@pytest.mark.parametrize("bad", list(BAD_VALUES))
def test_bad_stored_values_raise_decode_error_when_strict_and_are_dropped_when_lenient(
    tmp_path: Path, bad: str, chunk_size: int
) -> None:
    payloads = _payloads({"c0": [8] * 6, "c1": [600, 8, 600, 8]})
    name, change = BAD_VALUES[bad]
    collector, seq, payload = payloads[4]
    payloads[4] = (collector, seq, _tampered(payload, name, change))
    with pytest.raises(SchemaError) as decode_error:
        decode(payloads[4][2])
    run_dir = _write(tmp_path, payloads, chunk_size)

    with pytest.raises(ArchiveError) as error:
        open_run(run_dir).read_columns(["reward"])
    assert str(error.value) == f"r-0000.mcap: stored batch does not decode: {decode_error.value}"
    _assert_columns_equal(open_run(run_dir, strict=False).read_columns(ALL), _expected(payloads))
    assert len(open_run(run_dir, strict=False).read_columns(["reward"], validate=False)["reward"]) == sum(
        decode_layout(p)[1].num_rows for _, _, p in payloads  # trusted: the bad values pass
    )


@pytest.mark.parametrize("chunk_size", CHUNK_SIZES)
def test_strict_errors_come_in_file_order(tmp_path: Path, chunk_size: int) -> None:
    payloads = _payloads({"c0": [8] * 8})
    nan = _tampered(payloads[2][2], "obs", _set(0, np.nan))
    junk = b"\xff\xff\xff\xff" + bytes(40)
    first = _write(tmp_path / "value-first", [*payloads[:2], ("c0", 2, nan), *payloads[3:5], ("c0", 5, junk)],
                   chunk_size)
    with pytest.raises(ArchiveError, match="non-finite value nan"):
        open_run(first).read_columns(["reward"])
    second = _write(tmp_path / "junk-first", [*payloads[:2], ("c0", 2, junk), *payloads[3:5], ("c0", 5, nan)],
                    chunk_size)
    with pytest.raises(ArchiveError, match=r"not a valid Arrow IPC stream|end-of-stream"):
        open_run(second).read_columns(["reward"])


def test_a_bad_batch_before_lost_data_is_reported_first(tmp_path: Path) -> None:
    payloads = _payloads({"c0": [8] * 12})
    payloads[1] = ("c0", 1, _tampered(payloads[1][2], "reward", _set(0, np.nan)))
    run_dir = _write(tmp_path, payloads, chunk_size=4096)
    (path,) = run_dir.glob("*.mcap")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(ArchiveError, match="column 'reward' has non-finite value nan"):
        open_run(run_dir).read_columns(["obs"])
    payloads[1] = ("c0", 1, _payloads({"c0": [8] * 2})[1][2])  # the same cut without the bad batch
    run_dir = _write(tmp_path / "clean", payloads, chunk_size=4096)
    (path,) = run_dir.glob("*.mcap")
    path.write_bytes(path.read_bytes()[: len(data) * 2 // 3])
    with pytest.raises(ArchiveError, match="cut off"):
        open_run(run_dir).read_columns(["obs"])


def test_payloads_decode_upgrades_or_reorders_are_read_like_decode(tmp_path: Path) -> None:
    payloads = _payloads({"c0": [8] * 4, "c1": [700] * 3})
    _, batch = decode(payloads[2][2])
    names = list(reversed(FIELD_NAMES))
    reordered = pa.RecordBatch.from_arrays([batch.column(n) for n in names],
                                           schema=pa.schema([batch.schema.field(n) for n in names],
                                                            metadata=batch.schema.metadata))
    payloads[2] = (payloads[2][0], payloads[2][1], encode(reordered))
    assert decode_layout(payloads[2][2]) is None  # not the canonical layout: decode takes it
    run = open_run(_write(tmp_path, payloads, 256 * 1024))
    _assert_columns_equal(run.read_columns(ALL), _expected(payloads))


def test_widths_that_differ_raise_like_a_concatenation(tmp_path: Path) -> None:
    payloads = _payloads({"c0": [8] * 3, "c1": [8] * 3}, obs_dim={"c1": 48})
    run = open_run(_write(tmp_path / "one", payloads, 256 * 1024))
    with pytest.raises(ArchiveError, match=r"column 'obs' has different widths across batches: \[42, 48\]"):
        run.read_columns(["reward", "obs"])
    with pytest.raises(ArchiveError, match=r"column 'obs' has different widths across batches: \[42, 48\]"):
        run.read_columns(["collector_id", "obs"])  # a column the payloads do not store comes first
    assert len(run.read_columns(["reward", "action"])["reward"]) == 48  # obs not asked for: fine
    assert run.read_columns(["obs"], collectors=["c1"])["obs"].shape == (24, 48)
    # between segments (c1 only in the second one): raised once everything is read
    split = _payloads({"c0": [8] * 3}) + _payloads({"c1": [8] * 3}, obs_dim={"c1": 48})
    run = open_run(_write(tmp_path / "two", split, 1024, rotate_bytes=8000))
    assert len(run.segments) >= 2
    with pytest.raises(ArchiveError, match=r"'next_obs' has different widths across batches: \[42, 48\]"):
        run.read_columns(["next_obs", "obs"])


@pytest.mark.parametrize("hint", [0, 1, None])
def test_result_arrays_grow_past_a_small_capacity_hint(tmp_path: Path, monkeypatch, hint: int | None) -> None:
    payloads = _payloads({"c0": [700, 3, 650, 8, 9], "c1": [5, 700, 7]})
    run_dir = _write(tmp_path, payloads, 4096, close=hint is not None)  # None: unfinished, no summary
    if hint is not None:
        monkeypatch.setattr(reader_module, "_capacity_hint", lambda segments: hint)
    _assert_columns_equal(open_run(run_dir).read_columns(ALL), _expected(payloads))


def _check_result(name: str, column: pa.Array | pa.ChunkedArray, values: np.ndarray | None = None) -> str | None:
    try:
        check_column_values(FIELDS_BY_NAME[name], column, values)
    except SchemaError as exc:
        return str(exc)
    return None


@pytest.mark.parametrize("name", ["qvel", "env_id", "foot_contact"])
def test_check_column_values_on_concatenated_and_chunked_columns(name: str) -> None:
    good = [decode(p)[1] for _, _, p in _payloads({"c0": [5, 6, 7]})]
    bad = decode_layout(_tampered(_payloads({"c0": [5]})[0][2], "qvel", _set(1, np.nan)))[1]
    for batches in (good, [*good, bad]):
        pieces = [b.column(name) for b in batches]
        combined = pa.concat_arrays(pieces)
        results = {_check_result(name, combined), _check_result(name, pa.chunked_array(pieces))}
        if name == "qvel":
            results.add(_check_result(name, combined, combined.values.to_numpy().reshape(len(combined), -1).copy()))
        assert len(results) == 1, results
        (result,) = results
        if batches is good or name != "qvel":
            assert result is None
        else:  # the row is counted from the start of the concatenation: 5 + 6 + 7 rows, then row 1
            assert result == "transition batch: column 'qvel' has non-finite value nan at row 19"


def test_huge_finite_floats_pass_even_though_their_float32_sum_overflows() -> None:
    header, batch = decode(_payloads({"c0": [4]})[0][2])
    columns = to_numpy(batch)
    columns = {k: v.copy() for k, v in columns.items()}
    columns["reward"][:] = np.float32(3e38)
    columns["obs"][:, :] = np.float32(-3e38)
    got = decode(encode(build_batch(header, columns)))[1]
    assert to_numpy(got)["reward"].tolist() == [np.float32(3e38)] * 4


def test_uncompressed_size_comes_from_the_summary_of_finished_segments(tmp_path: Path) -> None:
    from pipeline.archive.mcapio import SegmentReader, uncompressed_size

    payloads = _payloads({"c0": [30] * 5})
    (finished,) = _write(tmp_path / "done", payloads, 8192).glob("*.mcap")
    report = SegmentReader(finished).read_report()
    assert uncompressed_size(finished) == report.uncompressed_bytes > 0
    (unfinished,) = _write(tmp_path / "open", payloads, 8192, close=False).glob("*.mcap")
    assert uncompressed_size(unfinished) is None
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"nope")
    assert uncompressed_size(junk) is None and uncompressed_size(tmp_path / "missing.mcap") is None


@pytest.mark.parametrize("prefetch", [0, 1, 2])
def test_read_ahead_thread_gives_the_same_records_and_columns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, prefetch: int
) -> None:
    import pipeline.archive.mcapio as mcapio

    payloads = _payloads({"c0": [60] * 10, "c1": [3, 700, 5]})
    run_dir = _write(tmp_path, payloads, 16 * 1024)
    (path,) = run_dir.glob("*.mcap")
    want = [(type(r).__name__, getattr(r, "data", None) and bytes(r.data)) for r in mcapio.SegmentReader(
        path, prefetch=0).records()]
    reader = mcapio.SegmentReader(path, prefetch=prefetch)
    assert [(type(r).__name__, getattr(r, "data", None) and bytes(r.data)) for r in reader.records()] == want
    assert reader.report is not None and reader.report.complete
    monkeypatch.setattr(mcapio, "default_prefetch", lambda: prefetch)
    _assert_columns_equal(open_run(run_dir).read_columns(ALL), _expected(payloads))


def test_decode_layout_takes_only_what_decode_takes_unchanged() -> None:
    (_, _, good), = _payloads({"c0": [6]})
    header, batch = decode(good)
    got_header, got_batch = decode_layout(good)
    assert got_header == header and got_batch.equals(batch)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch)
        writer.write_batch(batch)
    two = sink.getvalue().to_pybytes()
    eos = b"\xff\xff\xff\xff\x00\x00\x00\x00"
    future = encode(batch).replace(b"loco.version", b"loco.versioX")  # no version key: decode names it
    no_eos_then_junk = good[:-8] + b"\x00" * 8  # the batch, then 8 bytes that are not the marker
    # A body only full Arrow validation refuses: the reward column claims one null, its bitmap none.
    at = batch.schema.get_field_index("reward")
    reward = batch.column(at)
    all_valid = pa.py_buffer(b"\xff" * (len(reward) // 8 + 1))
    forged = pa.Array.from_buffers(reward.type, len(reward), [all_valid, reward.buffers()[1]], null_count=1)
    forged.validate()  # the cheap validation passes it
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch.set_column(at, batch.schema.field(at), forged))
    null_count_lies = sink.getvalue().to_pybytes()
    for bad in (two, good + eos, good[:-8], good[:-1], b"", future, good[:100] + eos, no_eos_then_junk,
                null_count_lies):
        assert decode_layout(bad) is None
        with pytest.raises(SchemaError):
            decode(bad)
    assert decode_layout(memoryview(b"x" + good)[1:])[1].equals(batch)  # misaligned views are fine


def test_iter_batch_records_validate_by_default_and_say_where_each_batch_was_stored(tmp_path: Path) -> None:
    """Strict ``iter_batches`` decodes every stored batch with all of decode's checks (a NaN stored past
    the recorder is an ArchiveError, not a batch; ``validate=False`` trusts it), and each record names
    its segment and the log and publish times it was written with."""
    payloads = _payloads({"c0": [3, 4], "c1": [2]})
    run_dir = _write(tmp_path / "good", payloads)
    run = open_run(run_dir)
    records = list(run.iter_batch_records())
    assert [(r.header.collector_id, r.header.seq) for r in records] == [(c, s) for c, s, _ in payloads]
    assert [r.log_time_ns for r in records] == [1_700_000_000_000_000_000 + i for i in range(len(payloads))]
    assert [r.segment for r in records] == [run.segments[0]] * len(payloads)
    assert all(r.publish_time_ns > 1_700_000_000_000_000_000 for r in records)  # time.time_ns() at write
    bad = list(payloads)
    bad[1] = (bad[1][0], bad[1][1], _tampered(bad[1][2], "qvel", _set(1, np.nan)))
    bad_run = open_run(_write(tmp_path / "bad", bad))
    with pytest.raises(ArchiveError, match="non-finite"):
        list(bad_run.iter_batches())
    assert len(list(bad_run.iter_batch_records(validate=False))) == len(bad)


def test_episodes_of_some_collectors_sum_their_rewards_in_float64(tmp_path: Path) -> None:
    """``episodes(collectors)`` and ``episode_keys(collectors)`` see only those collectors; ``reward_sum``
    is each episode's reward summed in float64, checked against a sum by hand."""
    run = open_run(_write(tmp_path / "run", _payloads({"c0": [3, 4, 2], "c1": [2, 5]})))
    cols = run.read_columns(["collector_id", "episode_id", "reward"], ["c1"])
    want: dict[tuple[str, int], float] = {}
    for c, e, r in zip(cols["collector_id"], cols["episode_id"], cols["reward"], strict=True):
        want[(str(c), int(e))] = want.get((str(c), int(e)), 0.0) + float(r)
    table = run.episodes(["c1"])
    assert table.column("reward_sum").type == pa.float64()
    keys = list(zip(table["collector_id"].to_pylist(), table["episode_id"].to_pylist(), strict=True))
    assert keys == sorted(want) and run.episode_keys(["c1"]) == sorted(want)
    assert dict(zip(keys, table["reward_sum"].to_pylist(), strict=True)) == pytest.approx(want, rel=1e-12)
    assert {c for c, _ in run.episode_keys()} == {"c0", "c1"}


def test_columns_of_no_rows_keep_each_column_dtype_and_width(tmp_path: Path) -> None:
    """``read_columns`` of collectors with no batches gives, for every column, an array of 0 rows with
    the dtype the column has when rows exist, and its width where the layout fixes it (the widths of
    ``obs`` and ``reward_terms`` come from a batch header: 0 without one)."""
    run = open_run(_write(tmp_path / "run", _payloads({"c0": [3]})))
    full, empty = run.read_columns(ALL), run.read_columns(ALL, ["nobody"])
    for name in ALL:
        width = getattr(FIELDS_BY_NAME.get(name), "width", None)
        want = full[name].shape[1:] if isinstance(width, int) or full[name].ndim == 1 else (0,)
        assert empty[name].shape == (0, *want), name
        if name == "collector_id":  # numpy strings: the kind (unicode), not the length of the ids
            assert empty[name].dtype.kind == "U" and empty[name].dtype.itemsize == np.dtype("<U1").itemsize
        else:
            assert empty[name].dtype == full[name].dtype, name
    assert empty["obs"].shape == (0, 0) and empty["qpos"].shape == (0, 19)


def _reordered(payload: bytes) -> bytes:
    """``payload`` with its columns in reverse order: still a good batch, not the canonical layout."""
    _, batch = decode(payload)
    names = list(reversed(FIELD_NAMES))
    return encode(pa.RecordBatch.from_arrays(
        [batch.column(n) for n in names],
        schema=pa.schema([batch.schema.field(n) for n in names], metadata=batch.schema.metadata)))


def test_unvalidated_records_of_a_non_canonical_payload_fall_back_to_decode(tmp_path: Path) -> None:
    """``iter_batch_records(validate=False)`` trusts canonical payloads and hands any other (columns
    reordered here) to ``decode``: every batch comes back, equal to what ``decode`` makes of it."""
    payloads = _payloads({"c0": [3, 4, 5]})
    payloads[1] = (payloads[1][0], payloads[1][1], _reordered(payloads[1][2]))
    assert decode_layout(payloads[1][2]) is None
    for strict in (True, False):
        records = list(open_run(_write(tmp_path / str(strict), payloads), strict=strict).iter_batch_records(
            validate=False))
        assert len(records) == 3
        for record, (_, _, payload) in zip(records, payloads, strict=True):
            assert record.batch.equals(decode(payload)[1])


def test_recovered_or_takes_a_recovered_copy_only_when_it_is_finished(tmp_path: Path) -> None:
    """No copy: the segment. A copy still being written (no footer): the segment. A finished copy:
    the copy."""
    from pipeline.archive.reader import recovered_copy, recovered_or

    (segment,) = _write(tmp_path / "run", _payloads({"c0": [3]})).glob("*.mcap")
    (unfinished,) = _write(tmp_path / "open", _payloads({"c0": [3]}), close=False).glob("*.mcap")
    assert recovered_or(segment) == segment
    copy = recovered_copy(segment)
    copy.write_bytes(unfinished.read_bytes())
    assert recovered_or(segment) == segment
    copy.write_bytes(segment.read_bytes())
    assert recovered_or(segment) == copy


def test_quarantine_records_keep_their_log_time_and_a_bad_envelope_names_its_segment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each quarantined payload comes back with the log time it was written at; an envelope that does
    not parse is skipped when lenient and, when strict, an ArchiveError naming the segment and why."""
    import re

    import pipeline.archive.layout as layout

    writer = SegmentWriter(tmp_path, "r", WriterConfig(attach_mjcf=False))
    writer.write_quarantine("loco/r/tx/c0", b"junk", "not arrow", 1_700_000_000_000_000_123)
    writer.write_quarantine("loco/r/tx/c1", b"more", "too short", 1_700_000_000_000_000_456)
    monkeypatch.setattr(layout, "encode_quarantine", lambda *_: b"\x01")  # an envelope of one byte
    writer.write_quarantine("loco/r/tx/c0", b"lost", "x", 1_700_000_000_000_000_789)
    writer.close()
    (segment,) = tmp_path.glob("*.mcap")
    lenient = open_run(tmp_path, strict=False)
    got = [(q.source_key, q.reason, q.payload, q.log_time_ns) for q in lenient.iter_quarantine()]
    assert got == [("loco/r/tx/c0", "not arrow", b"junk", 1_700_000_000_000_000_123),
                   ("loco/r/tx/c1", "too short", b"more", 1_700_000_000_000_000_456)]
    message = rf"^{re.escape(segment.name)}: bad quarantine envelope: quarantine envelope: too short$"
    with pytest.raises(ArchiveError, match=message):
        list(open_run(tmp_path).iter_quarantine())


def test_check_keeps_each_segment_report(tmp_path: Path) -> None:
    """``Run.check`` returns one report per segment and keeps each as ``run.reports[segment]``."""
    run = open_run(_write(tmp_path, _payloads({"c0": [8] * 6}), 1024, rotate_bytes=8000))
    assert len(run.segments) >= 2
    reports = run.check()
    assert all(r.complete for r in reports)
    assert run.reports == dict(zip(run.segments, reports, strict=True))


def _mixed_widths_then_cut_off(run_dir: Path) -> Path:
    """Three segments, ``obs`` 42 wide (c0) and 48 wide (c1) in the first already; the last cut in half."""
    payloads = _payloads({"c0": [8] * 4, "c1": [8] * 4}, obs_dim={"c1": 48})
    run = open_run(_write(run_dir, payloads, 1024, rotate_bytes=25000))
    assert len(run.segments) == 3
    first = {r.header.obs_dim for r in open_run(run_dir).iter_batch_records() if r.segment == run.segments[0]}
    assert first == {42, 48}
    last = run.segments[-1]
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    return run_dir


def test_widths_that_differ_inside_a_segment_raise_before_later_segments_are_read(tmp_path: Path) -> None:
    """Errors come in file order: two widths inside the first segment are the error, not the cut-off
    tail of the last segment that a reader going on would meet next."""
    run_dir = _mixed_widths_then_cut_off(tmp_path)
    with pytest.raises(ArchiveError, match=r"^column 'obs' has different widths across batches: \[42, 48\]"):
        open_run(run_dir).read_columns(["obs"])


def test_iter_raw_strict_argument_overrides_the_run(tmp_path: Path) -> None:
    """``iter_raw(strict=True)`` on a lenient run raises at the cut-off segment; ``strict=False`` on a
    strict run yields what is readable (every message of the two whole segments and more)."""
    run_dir = _mixed_widths_then_cut_off(tmp_path)
    with pytest.raises(ArchiveError, match="is cut off"):
        list(open_run(run_dir, strict=False).iter_raw(("tx",), strict=True))
    with pytest.raises(ArchiveError, match="is cut off"):
        list(open_run(run_dir).iter_raw(("tx",)))
    whole = sum(1 for s, _, _ in open_run(run_dir, strict=False).iter_raw(("tx",)) if s.name != "r-0002.mcap")
    assert len(list(open_run(run_dir).iter_raw(("tx",), strict=False))) > whole > 0
