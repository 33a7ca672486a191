"""Reader API: columns, episodes, splits, tensors, unfinished segments, strict vs lenient, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.archive.errors import ArchiveError
from pipeline.archive.reader import (
    TEST,
    TRAIN,
    VAL,
    assign_split,
    episode_split,
    finished_segments,
    open_run,
    split_of,
    to_torch,
)
from pipeline.archive.synthetic import write_synthetic_run
from pipeline.archive.writer import WriterConfig
from schemas import FIELD_NAMES, decode, to_numpy


def test_read_columns_concatenates_every_batch_in_file_order(tmp_path) -> None:
    config = WriterConfig(attach_mjcf=False, chunk_size=8 * 1024, rotate_bytes=50_000)
    written, _ = write_synthetic_run(tmp_path, "r", batches=8, config=config)
    assert len(written.segments) >= 2
    run = open_run(tmp_path)
    fields = [*FIELD_NAMES, "collector_id", "seq", "log_time_ns"]
    cols = run.read_columns(fields)
    order = [(h, p) for s in range(8) for c in ("c0", "c1") for h, p in written.batches[c] if h.seq == s]
    want = [to_numpy(decode(p)[1]) for _, p in order]
    for name in FIELD_NAMES:
        np.testing.assert_array_equal(cols[name], np.concatenate([w[name] for w in want]))
        assert cols[name].flags.writeable and cols[name].flags.c_contiguous
    rows = [len(w["step"]) for w in want]
    assert cols["obs"].shape == (sum(rows), 42) and cols["foot_contact"].dtype == np.bool_
    np.testing.assert_array_equal(cols["collector_id"], np.repeat([h.collector_id for h, _ in order], rows))
    np.testing.assert_array_equal(cols["seq"], np.repeat([h.seq for h, _ in order], rows))
    assert np.all(np.diff(cols["log_time_ns"]) >= 0)

    only = run.read_columns(["episode_id", "collector_id"], collectors=["c1"])
    assert set(only["collector_id"]) == {"c1"} and len(only["episode_id"]) == sum(rows) // 2
    empty = run.read_columns(["obs", "reward"], collectors=["nobody"])
    assert empty["reward"].shape == (0,) and empty["obs"].shape[0] == 0
    with pytest.raises(ArchiveError, match="unknown column 'nope'"):
        run.read_columns(["nope"])


def test_episodes_table(tmp_path) -> None:
    # 2 envs x 5 steps per batch, 6 batches: 30 steps per env, episodes of 7 steps -> 4 full + 1 partial
    write_synthetic_run(tmp_path, "r", batches=6, envs=2, steps=5, episode_len=7)
    table = open_run(tmp_path).episodes()
    assert table.num_rows == 2 * 2 * 5
    c0 = [e for e in table.to_pylist() if e["collector_id"] == "c0"]
    assert [e["episode_id"] for e in c0] == list(range(10))
    assert [e["transitions"] for e in c0] == [7] * 8 + [2, 2]
    assert [e["complete"] for e in c0] == [True] * 8 + [False, False]
    assert all(e["truncated"] and not e["terminated"] for e in c0[:8])
    assert c0[3]["env_id"] == 1 and c0[3]["first_step"] == 0 and c0[3]["last_step"] == 6
    keys = open_run(tmp_path).episode_keys()
    assert keys[:2] == [("c0", 0), ("c0", 1)] and len(keys) == 20


def test_episode_split_is_deterministic_disjoint_and_stable() -> None:
    keys = [(f"c{c}", e) for c in range(4) for e in range(500)]
    a = episode_split(keys, val_frac=0.2, test_frac=0.1, seed=7)
    b = episode_split(list(reversed(keys)), val_frac=0.2, test_frac=0.1, seed=7)
    assert a == b
    train, val, test = set(a.train), set(a.val), set(a.test)
    assert not (train & val or train & test or val & test) and train | val | test == set(keys)
    assert abs(len(val) / len(keys) - 0.2) < 0.04 and abs(len(test) / len(keys) - 0.1) < 0.03
    # an episode's split does not depend on which other episodes exist
    subset = episode_split(keys[::3], val_frac=0.2, test_frac=0.1, seed=7)
    assert set(subset.val) == val & set(keys[::3])
    assert episode_split(keys, 0.2, 0.1, seed=8) != a
    assert split_of("c0", 5, 0.0, 0.0) == TRAIN and split_of("c0", 5, 0.0, 1.0) == TEST
    assert split_of("c0", 5, 1.0, 0.0) == VAL
    with pytest.raises(ArchiveError, match="sum to <= 1"):
        episode_split(keys, 0.7, 0.5)


def test_assign_split_matches_episode_split(tmp_path) -> None:
    write_synthetic_run(tmp_path, "r", batches=6)
    run = open_run(tmp_path)
    cols = run.read_columns(["collector_id", "episode_id"])
    labels = assign_split(cols["collector_id"], cols["episode_id"], 0.3, 0.3, seed=1)
    split = episode_split(run.episode_keys(), 0.3, 0.3, seed=1)
    for label, name in ((TRAIN, "train"), (VAL, "val"), (TEST, "test")):
        rows = labels == label
        got = set(zip(cols["collector_id"][rows].tolist(), cols["episode_id"][rows].tolist()))
        assert got == set(split.of(name))


def _split_by_hand(collector_id: str, episode_id: int, val_frac: float, test_frac: float, seed: int) -> int:
    """The rule :func:`split_of` documents, written out: u = blake2b-64 of "seed/collector/episode"
    read little-endian over 2**64; test below test_frac, val below test_frac + val_frac, else train."""
    import hashlib

    digest = hashlib.blake2b(f"{seed}/{collector_id}/{episode_id}".encode(), digest_size=8).digest()
    u = int.from_bytes(digest, "little") / 2.0**64
    return TEST if u < test_frac else VAL if u < test_frac + val_frac else TRAIN


def test_split_defaults_are_val_0_1_test_0_1_seed_0_and_follow_the_documented_hash() -> None:
    """Called with their defaults, ``split_of`` (seed 0), ``episode_split`` and ``assign_split``
    (val_frac 0.1, test_frac 0.1, seed 0) give the labels of the documented hash rule worked out
    here, per episode and per row (int8), and ``assign_split`` refuses ids not of one shape (N,)."""
    keys = [(f"c{c}", e) for c in range(3) for e in range(300)]
    want = {key: _split_by_hand(*key, 0.1, 0.1, 0) for key in keys}
    assert {want[k] for k in keys} == {TRAIN, VAL, TEST}  # every label occurs
    assert [split_of(c, e, 0.3, 0.2) for c, e in keys] == [_split_by_hand(c, e, 0.3, 0.2, 0) for c, e in keys]
    split = episode_split(keys)
    for label, name in ((TRAIN, "train"), (VAL, "val"), (TEST, "test")):
        assert set(split.of(name)) == {k for k in keys if want[k] == label}, name
    rows = [keys[i] for i in np.random.default_rng(0).integers(0, len(keys), 2000)]  # repeats, any order
    labels = assign_split(np.array([c for c, _ in rows]), np.array([e for _, e in rows]))
    assert labels.dtype == np.int8 and labels.tolist() == [want[k] for k in rows]
    message = r"^collector_ids and episode_ids must both have shape \(N,\)$"
    for collectors, episodes in ((["c0"] * 3, [0, 1, 2, 3]), ([["c0", "c0"]], [[0, 1]])):
        with pytest.raises(ArchiveError, match=message):
            assign_split(np.array(collectors), np.array(episodes))


def test_to_torch_shares_memory(tmp_path) -> None:
    write_synthetic_run(tmp_path, "r", batches=2)
    cols = open_run(tmp_path).read_columns(["obs", "terminated", "collector_id"])
    tensors = to_torch({k: v for k, v in cols.items() if k != "collector_id"})
    assert tensors["obs"].dtype == torch.float32 and tensors["terminated"].dtype == torch.bool
    tensors["obs"][0, 0] = 123.0
    assert cols["obs"][0, 0] == 123.0
    readonly = np.arange(3.0)
    readonly.flags.writeable = False
    assert to_torch({"x": readonly})["x"].tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(ArchiveError, match="collector_id"):
        to_torch(cols)


def test_unfinished_segment_reads_in_strict_mode(tmp_path) -> None:
    _, writer = write_synthetic_run(tmp_path, "r", batches=4, close=False)
    writer.flush()
    run = open_run(tmp_path)  # strict: nothing detectably lost
    assert run.collectors == ("c0", "c1")
    assert sum(1 for _ in run.iter_batches()) == 8
    (report,) = run.reports.values()
    assert not report.complete and report.error is None and not report.indexed
    assert "unfinished" in report.summary_line()
    assert finished_segments(tmp_path) == []  # a follower does not take it yet
    writer.close()
    assert all(r.complete for r in open_run(tmp_path).check())
    assert finished_segments(tmp_path) == list(open_run(tmp_path).segments)


def test_truncated_segment_strict_raises_one_line_lenient_gives_partial(tmp_path) -> None:
    written, _ = write_synthetic_run(tmp_path, "r", batches=6, config=WriterConfig(attach_mjcf=False,
                                                                                  chunk_size=4096))
    path = written.segments[0].path
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    strict = open_run(tmp_path)
    with pytest.raises(ArchiveError) as info:
        strict.read_columns(["reward"])
    message = str(info.value)
    assert "\n" not in message and "cut off" in message and "messages before it" in message
    assert strict.reports[path].error and strict.reports[path].messages > 0
    lenient = open_run(tmp_path, strict=False)
    got = lenient.read_columns(["reward", "seq"])
    assert 0 < len(got["reward"]) < written.transitions
    report = lenient.reports[path]
    assert report.error and not report.complete and report.dropped_bytes > 0


def test_single_file_and_bad_paths(tmp_path) -> None:
    written, _ = write_synthetic_run(tmp_path / "run-9", "run-9", batches=2)
    run = open_run(written.segments[0].path)
    assert run.run_id == "run-9" and sum(1 for _ in run.iter_batches(["c0"])) == 2
    assert run.collectors == ("c0", "c1")
    with pytest.raises(ArchiveError, match="does not exist"):
        open_run(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArchiveError, match="holds no MCAP segment"):
        open_run(tmp_path / "empty")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(ArchiveError, match="bad magic"):
        list(open_run(junk).iter_batches())
    assert open_run(junk, strict=False).check()[0].error == "not an MCAP file (bad magic)"
