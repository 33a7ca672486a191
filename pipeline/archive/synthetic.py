"""Valid synthetic transition batches (real ``schemas`` payloads) for tests and benchmarks.

A synthetic collector steps ``envs`` robots for ``steps`` control steps per batch; each robot's
episodes last ``episode_len`` steps (truncated at the end), and episode ids are unique per collector:
``episode_id = env_id + envs * (episode index of that env)``. Float columns are Gaussian noise, so they
compress about as badly as real sensor data.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.archive.writer import SegmentInfo, SegmentWriter, WriterConfig
from schemas import FIELDS, BatchHeader, encode_columns

__all__ = [
    "REWARD_TERMS",
    "SyntheticCollector",
    "WrittenRun",
    "synthetic_columns",
    "synthetic_payloads",
    "write_synthetic_run",
]

REWARD_TERMS: tuple[str, ...] = ("tracking_lin_vel", "tracking_ang_vel", "torques")


def synthetic_columns(
    env_id: np.ndarray,
    episode_id: np.ndarray,
    step: np.ndarray,
    *,
    obs_dim: int = 42,
    n_terms: int = len(REWARD_TERMS),
    truncated: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> dict[str, np.ndarray]:
    """Columns for ``n = len(env_id)`` rows with the given ids and steps, other fields random.

    Shapes: ``env_id``, ``episode_id``, ``step``, ``truncated``: ``(n,)``; the result follows
    :data:`schemas.FIELDS` (scalars ``(n,)``, vectors ``(n, width)``).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    n = len(env_id)
    out: dict[str, np.ndarray] = {}
    for f in FIELDS:
        width = f.resolve_width(obs_dim, n_terms)
        shape = (n,) if width is None else (n, width)
        if f.dtype == "bool":
            out[f.name] = np.zeros(shape, bool) if width is None else rng.random(shape) < 0.5
        elif f.dtype.startswith("int"):
            out[f.name] = np.zeros(shape, f.dtype)
        else:
            out[f.name] = rng.standard_normal(shape).astype(f.dtype)
    out["env_id"] = np.asarray(env_id, np.int32)
    out["episode_id"] = np.asarray(episode_id, np.int64)
    out["step"] = np.asarray(step, np.int32)
    out["sim_time"] = out["step"].astype(np.float64) * 0.02
    out["friction"] = np.ones(n, np.float32)
    if truncated is not None:
        out["truncated"] = np.asarray(truncated, bool)
    return out


@dataclass
class SyntheticCollector:
    """Produces consecutive batches of one collector (``next_payload()`` / ``payloads(k)``)."""

    run_id: str
    collector_id: str
    envs: int = 4
    steps: int = 8
    episode_len: int = 20
    obs_dim: int = 42
    seed: int = 0
    reward_terms: tuple[str, ...] = REWARD_TERMS
    policy_id: str = "scripted"

    def __post_init__(self) -> None:
        self.seq = 0
        self.t = 0
        self.rng = np.random.default_rng(self.seed)

    @property
    def rows_per_batch(self) -> int:
        """Rows (transitions) in every batch: ``envs * steps``."""
        return self.envs * self.steps

    def next_columns(self) -> tuple[BatchHeader, dict[str, np.ndarray]]:
        """Header and columns of the next batch (rows ordered step-major, then env)."""
        t = self.t + np.repeat(np.arange(self.steps), self.envs)
        env = np.tile(np.arange(self.envs), self.steps)
        episode = env + self.envs * (t // self.episode_len)
        step = t % self.episode_len
        truncated = step == self.episode_len - 1
        header = BatchHeader(
            run_id=self.run_id,
            collector_id=self.collector_id,
            seq=self.seq,
            obs_dim=self.obs_dim,
            policy_id=self.policy_id,
            created_unix_ns=1_700_000_000_000_000_000 + self.seq * 1_000_000,
            reward_terms=self.reward_terms,
        )
        columns = synthetic_columns(
            env, episode, step, obs_dim=self.obs_dim, n_terms=len(self.reward_terms), truncated=truncated,
            rng=self.rng,
        )
        self.seq += 1
        self.t += self.steps
        return header, columns

    def next_payload(self) -> tuple[BatchHeader, bytes]:
        """Header and encoded bytes of the next batch."""
        header, columns = self.next_columns()
        return header, encode_columns(header, columns)

    def payloads(self, count: int) -> Iterator[tuple[BatchHeader, bytes]]:
        """The next ``count`` batches."""
        for _ in range(count):
            yield self.next_payload()


def synthetic_payloads(
    count: int, *, run_id: str = "bench", collector_ids: Sequence[str] = ("c0",), envs: int = 16, steps: int = 8,
    obs_dim: int = 42, seed: int = 0,
) -> list[tuple[BatchHeader, bytes]]:
    """``count`` batches per collector, interleaved round-robin across ``collector_ids``."""
    collectors = [
        SyntheticCollector(run_id, cid, envs=envs, steps=steps, obs_dim=obs_dim, seed=seed + i)
        for i, cid in enumerate(collector_ids)
    ]
    return [c.next_payload() for _ in range(count) for c in collectors]


@dataclass
class WrittenRun:
    """What :func:`write_synthetic_run` wrote: payloads per collector (in seq order), events, segments."""

    run_dir: Path
    run_id: str
    batches: dict[str, list[tuple[BatchHeader, bytes]]]
    events: list[bytes]
    quarantined: list[tuple[str, bytes, str]]
    segments: list[SegmentInfo]

    @property
    def transitions(self) -> int:
        """Rows written over all collectors."""
        return sum(_rows(p) for batches in self.batches.values() for _, p in batches)


def _rows(payload: bytes) -> int:
    from schemas import decode

    return decode(payload)[1].num_rows


def write_synthetic_run(
    run_dir: Path | str,
    run_id: str = "run-1",
    *,
    collectors: Sequence[str] = ("c0", "c1"),
    batches: int = 6,
    envs: int = 2,
    steps: int = 5,
    episode_len: int = 7,
    config: WriterConfig | None = None,
    skip: Mapping[str, Sequence[int]] | None = None,
    events: bool = True,
    quarantine: int = 0,
    close: bool = True,
    **writer_kwargs: Any,
) -> tuple[WrittenRun, SegmentWriter]:
    """Write a small run with :class:`SegmentWriter`: ``batches`` batches per collector (round-robin),
    ``episode_end`` events for every finished episode and a ``stop`` event per collector (if
    ``events``), ``quarantine`` junk payloads. ``skip[c]`` lists sequence numbers of collector ``c``
    that are generated but not written (gaps). Returns the record and the writer (closed if ``close``).
    """
    from schemas import Event, encode_event

    run_dir = Path(run_dir)
    config = config or WriterConfig(attach_mjcf=False, chunk_size=64 * 1024)
    finished: list[SegmentInfo] = []
    writer = SegmentWriter(run_dir, run_id, config, on_segment_closed=finished.append, **writer_kwargs)
    gens = {
        c: SyntheticCollector(run_id, c, envs=envs, steps=steps, episode_len=episode_len, seed=i)
        for i, c in enumerate(collectors)
    }
    written = WrittenRun(run_dir, run_id, {c: [] for c in collectors}, [], [], finished)
    t0 = 1_700_000_000_000_000_000
    clock = 0
    for _ in range(batches):
        for c, gen in gens.items():
            header, columns = gen.next_columns()
            if header.seq in (skip or {}).get(c, ()):
                continue
            payload = encode_columns(header, columns)
            clock += 1_000_000
            writer.write_batch(c, header.seq, payload, t0 + clock, header.created_unix_ns)
            written.batches[c].append((header, payload))
            if events:
                ends = np.flatnonzero(columns["truncated"])
                for row in ends:
                    data = {"env_id": int(columns["env_id"][row]), "episode_id": int(columns["episode_id"][row]),
                            "length": int(columns["step"][row]) + 1, "return": 0.0, "reason": "truncated"}
                    event = encode_event(Event(run_id, c, "episode_end", t0 + clock, data))
                    writer.write_event(c, event, t0 + clock)
                    written.events.append(event)
    for i in range(quarantine):
        clock += 1_000_000
        key = f"loco/{run_id}/tx/{collectors[i % len(collectors)]}"
        junk = bytes([i % 256]) * (10 + i)
        writer.write_quarantine(key, junk, f"transition batch: junk {i}", t0 + clock)
        written.quarantined.append((key, junk, f"transition batch: junk {i}"))
    if events:
        for c, gen in gens.items():
            clock += 1_000_000
            data = {"last_seq": gen.seq - 1, "transitions": gen.t * gen.envs, "reason": "done"}
            event = encode_event(Event(run_id, c, "stop", t0 + clock, data))
            writer.write_event(c, event, t0 + clock)
            written.events.append(event)
    if close:
        writer.close()
    return written, writer
