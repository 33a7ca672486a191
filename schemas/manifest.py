"""Versioned JSON manifests: `runs/<run_id>/manifest.json`, `checkpoints/<variant>/<version>/manifest.json`.

Both are frozen dataclasses with ``to_json() -> str`` and ``from_json(text) -> Self``. The JSON object
carries ``"schema"`` (record name) and ``"schema_version"`` (its version; ``version`` is taken by the
checkpoint's own version number). ``from_json`` accepts every known version, upgrading older ones
step by step through ``_UPGRADES`` (empty while v1 is the only version), and rejects unknown or future
versions, unknown or missing keys and wrongly typed values with a one-line :class:`SchemaError`.

Sequences are stored as tuples (lists are accepted by the constructors); ``config`` / ``metrics`` /
``collectors`` are dicts (copied and validated on construction, excluded from the hash).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Self

from schemas._common import check_id, dumps, is_finite_number, is_int, json_safe, loads_strict
from schemas.errors import SchemaError

__all__ = [
    "CHECKPOINT_MANIFEST_SCHEMA",
    "CHECKPOINT_MANIFEST_VERSION",
    "RUN_MANIFEST_SCHEMA",
    "RUN_MANIFEST_VERSION",
    "CheckpointManifest",
    "CollectorAccount",
    "RunManifest",
]

RUN_MANIFEST_SCHEMA = "loco.RunManifest"
RUN_MANIFEST_VERSION = 1
CHECKPOINT_MANIFEST_SCHEMA = "loco.CheckpointManifest"
CHECKPOINT_MANIFEST_VERSION = 1

_SHA256_RE = re.compile(r"[0-9a-f]{64}")

# Upgrade functions per record: version v -> a function turning a v-object (dict) into a (v+1)-object.
_Upgrades = Mapping[int, Callable[[dict[str, Any]], dict[str, Any]]]
_RUN_UPGRADES: _Upgrades = {}
_CHECKPOINT_UPGRADES: _Upgrades = {}


# ----------------------------------------------------------------------------------------- checks


def _int(value: object, name: str, where: str, minimum: int = 0) -> int:
    if not is_int(value) or not minimum <= value < 2**63:
        raise SchemaError(f"{where}: {name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _float(value: object, name: str, where: str, positive: bool = False) -> float:
    ok = is_finite_number(value) and (value > 0 if positive else value >= 0)  # type: ignore[operator]
    if not ok:
        bound = "> 0" if positive else ">= 0"
        raise SchemaError(f"{where}: {name} must be a finite number {bound}, got {value!r}")
    return float(value)


def _bool(value: object, name: str, where: str) -> bool:
    if not isinstance(value, bool):
        raise SchemaError(f"{where}: {name} must be a bool, got {value!r}")
    return value


def _str(value: object, name: str, where: str, nonempty: bool = False) -> str:
    if not isinstance(value, str) or (nonempty and not value):
        raise SchemaError(f"{where}: {name} must be a {'non-empty ' if nonempty else ''}str, got {value!r}")
    return value


def _str_tuple(value: object, name: str, where: str) -> tuple[str, ...]:
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise SchemaError(f"{where}: {name} must be a list of str, got {value!r}")
    return tuple(value)


def _file_name(value: object, name: str, where: str) -> str:
    """A plain file name inside the record's directory: no separators, not ``.`` / ``..``."""
    if not isinstance(value, str) or not value or value in (".", "..") or "/" in value or "\\" in value:
        raise SchemaError(f"{where}: {name} must be a plain file name, got {value!r}")
    if "\x00" in value:
        raise SchemaError(f"{where}: {name} contains a NUL byte")
    return value


def _json_object(value: object, name: str, where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise SchemaError(f"{where}: {name} must be a JSON object, got {type(value).__name__}")
    return json_safe(value, f"{where}: {name}")


def _check_keys(obj: Mapping[str, Any], required: frozenset[str], where: str) -> None:
    missing = sorted(required - obj.keys())
    if missing:
        raise SchemaError(f"{where}: missing key {missing[0]!r}")
    extra = sorted(obj.keys() - required)
    if extra:
        raise SchemaError(f"{where}: unexpected key {extra[0]!r}")


def _load(text: object, schema: str, current: int, upgrades: _Upgrades) -> dict[str, Any]:
    """Parse JSON text, check ``schema`` / ``schema_version`` and upgrade to ``current``."""
    where = schema
    obj = loads_strict(text, where)
    if not isinstance(obj, dict):
        raise SchemaError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    if obj.get("schema") != schema:
        raise SchemaError(f"{where}: schema name is {obj.get('schema')!r}, expected {schema!r}")
    version = obj.get("schema_version")
    if not is_int(version):
        raise SchemaError(f"{where}: schema_version must be an int, got {version!r}")
    if version > current:
        raise SchemaError(f"{where}: schema_version {version} is newer than this reader (knows {current})")
    if version < 1 or any(v not in upgrades for v in range(version, current)):
        raise SchemaError(f"{where}: unknown schema_version {version}")
    for v in range(version, current):
        obj = upgrades[v](obj)
    obj.pop("schema")
    obj.pop("schema_version")
    return obj


# --------------------------------------------------------------------------------------- run manifest


@dataclass(frozen=True)
class CollectorAccount:
    """What the recorder saw of one collector (counts are batches unless noted).

    Attributes:
        received: distinct batches received live and written.
        recovered: distinct batches obtained after the fact (re-requested or recovered from disk).
        duplicates: batches received again with an already-seen ``seq`` (dropped).
        missing: sequence numbers in ``0..last_seq`` never received; equals the total size of ``gaps``.
        gaps: sorted, disjoint, inclusive ``(first, last)`` ranges of missing sequence numbers
            (adjacent ranges are merged on construction).
        quarantined: payloads that failed to decode and were set aside.
        transitions: rows (env steps) written.
        last_seq: highest sequence number known (seen, or announced by the stop event); -1 if none.
        lost: liveliness was lost without a stop event.
        stopped: a stop event was received.
    """

    received: int = 0
    recovered: int = 0
    duplicates: int = 0
    missing: int = 0
    gaps: tuple[tuple[int, int], ...] = ()
    quarantined: int = 0
    transitions: int = 0
    last_seq: int = -1
    lost: bool = False
    stopped: bool = False

    def __post_init__(self) -> None:
        where = "collector account"
        for name in ("received", "recovered", "duplicates", "missing", "quarantined", "transitions"):
            _int(getattr(self, name), name, where)
        _int(self.last_seq, "last_seq", where, minimum=-1)
        _bool(self.lost, "lost", where)
        _bool(self.stopped, "stopped", where)
        if not isinstance(self.gaps, list | tuple):
            raise SchemaError(f"{where}: gaps must be a list of [first, last], got {self.gaps!r}")
        gaps: list[tuple[int, int]] = []
        for gap in self.gaps:
            if not isinstance(gap, list | tuple) or len(gap) != 2 or not all(is_int(g) for g in gap):
                raise SchemaError(f"{where}: gap {gap!r} is not [first, last] ints")
            first, last = int(gap[0]), int(gap[1])
            if not 0 <= first <= last <= self.last_seq:
                raise SchemaError(f"{where}: gap {[first, last]} not within 0..last_seq {self.last_seq}")
            if gaps and first <= gaps[-1][1]:
                raise SchemaError(f"{where}: gaps must be sorted and disjoint, got {self.gaps!r}")
            if gaps and first == gaps[-1][1] + 1:  # adjacent ranges: store merged
                gaps[-1] = (gaps[-1][0], last)
            else:
                gaps.append((first, last))
        total = sum(last - first + 1 for first, last in gaps)
        if total != self.missing:
            raise SchemaError(f"{where}: missing is {self.missing} but gaps cover {total} sequence numbers")
        object.__setattr__(self, "gaps", tuple(gaps))

    def to_dict(self) -> dict[str, Any]:
        """JSON object (gaps as lists of ``[first, last]``)."""
        return {
            "received": self.received,
            "recovered": self.recovered,
            "duplicates": self.duplicates,
            "missing": self.missing,
            "gaps": [list(gap) for gap in self.gaps],
            "quarantined": self.quarantined,
            "transitions": self.transitions,
            "last_seq": self.last_seq,
            "lost": self.lost,
            "stopped": self.stopped,
        }

    @classmethod
    def from_dict(cls, obj: object) -> CollectorAccount:
        """Inverse of :meth:`to_dict`; SchemaError on missing / unexpected keys or bad values."""
        if not isinstance(obj, Mapping):
            raise SchemaError(f"collector account: expected a JSON object, got {type(obj).__name__}")
        _check_keys(obj, _ACCOUNT_KEYS, "collector account")
        return cls(**obj)


_ACCOUNT_KEYS = frozenset(CollectorAccount.__dataclass_fields__)


@dataclass(frozen=True)
class RunManifest:
    """``runs/<run_id>/manifest.json``: what a run is and what the recorder got.

    Attributes:
        run_id: run id (matches :data:`schemas.ID_PATTERN`).
        created_unix_ns: run creation time, ns since the Unix epoch.
        git_rev: git revision of the code that produced the run (``"unknown"`` if not in git).
        ctrl_dt: control period, s (> 0; 0.02 by convention).
        sim_dt: physics step, s (> 0; 0.005 by convention).
        obs_dim: observation width (``obs`` column of every batch).
        obs_extras: names of the optional observation extras switched on, in order.
        config: the run's full configuration, a JSON object.
        collectors: collector_id -> :class:`CollectorAccount`.
        segments: MCAP segment file names (``<run_id>-<NNNN>.mcap``) in write order.
        finished: the recorder closed the run cleanly.
        errors: one-line error messages recorded during the run.
    """

    run_id: str
    created_unix_ns: int
    git_rev: str
    ctrl_dt: float
    sim_dt: float
    obs_dim: int
    obs_extras: tuple[str, ...] = ()
    config: dict[str, Any] = field(default_factory=dict, hash=False)
    collectors: dict[str, CollectorAccount] = field(default_factory=dict, hash=False)
    segments: tuple[str, ...] = ()
    finished: bool = False
    errors: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        where = RUN_MANIFEST_SCHEMA
        check_id(self.run_id, "run_id", where)
        _int(self.created_unix_ns, "created_unix_ns", where)
        _str(self.git_rev, "git_rev", where)
        set_ = object.__setattr__
        set_(self, "ctrl_dt", _float(self.ctrl_dt, "ctrl_dt", where, positive=True))
        set_(self, "sim_dt", _float(self.sim_dt, "sim_dt", where, positive=True))
        _int(self.obs_dim, "obs_dim", where, minimum=1)
        set_(self, "obs_extras", _str_tuple(self.obs_extras, "obs_extras", where))
        set_(self, "config", _json_object(self.config, "config", where))
        if not isinstance(self.collectors, Mapping):
            raise SchemaError(f"{where}: collectors must be a mapping, got {type(self.collectors).__name__}")
        collectors: dict[str, CollectorAccount] = {}
        for collector_id, account in self.collectors.items():
            check_id(collector_id, "collector_id", where)
            if isinstance(account, Mapping):
                account = CollectorAccount.from_dict(account)
            if not isinstance(account, CollectorAccount):
                raise SchemaError(f"{where}: collector {collector_id!r} is not a CollectorAccount")
            collectors[collector_id] = account
        set_(self, "collectors", collectors)
        segments = _str_tuple(self.segments, "segments", where)
        for segment in segments:
            _file_name(segment, "segment", where)
        set_(self, "segments", segments)
        _bool(self.finished, "finished", where)
        set_(self, "errors", _str_tuple(self.errors, "errors", where))

    def to_dict(self) -> dict[str, Any]:
        """The JSON object written by :meth:`to_json` (with ``schema`` and ``schema_version``)."""
        return {
            "schema": RUN_MANIFEST_SCHEMA,
            "schema_version": RUN_MANIFEST_VERSION,
            "run_id": self.run_id,
            "created_unix_ns": self.created_unix_ns,
            "git_rev": self.git_rev,
            "ctrl_dt": self.ctrl_dt,
            "sim_dt": self.sim_dt,
            "obs_dim": self.obs_dim,
            "obs_extras": list(self.obs_extras),
            "config": self.config,
            "collectors": {cid: account.to_dict() for cid, account in self.collectors.items()},
            "segments": list(self.segments),
            "finished": self.finished,
            "errors": list(self.errors),
        }

    def to_json(self) -> str:
        """Indented, key-sorted JSON text."""
        return dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str | bytes) -> Self:
        """Parse :meth:`to_json` output of any known version; SchemaError on anything else."""
        obj = _load(text, RUN_MANIFEST_SCHEMA, RUN_MANIFEST_VERSION, _RUN_UPGRADES)
        _check_keys(obj, _RUN_KEYS, RUN_MANIFEST_SCHEMA)
        collectors = obj["collectors"]
        if not isinstance(collectors, dict):
            raise SchemaError(f"{RUN_MANIFEST_SCHEMA}: collectors must be a JSON object")
        obj["collectors"] = {cid: CollectorAccount.from_dict(acc) for cid, acc in collectors.items()}
        for name in ("obs_extras", "segments", "errors"):
            if not isinstance(obj[name], list):
                raise SchemaError(f"{RUN_MANIFEST_SCHEMA}: {name} must be a JSON list")
        return cls(**obj)


_RUN_KEYS = frozenset(RunManifest.__dataclass_fields__)


# -------------------------------------------------------------------------------- checkpoint manifest


@dataclass(frozen=True)
class CheckpointManifest:
    """``checkpoints/<variant>/<version>/manifest.json``: what a checkpoint is and how it was made.

    Attributes:
        variant: model variant, e.g. ``"expert"``, ``"lnn_fd"`` (matches :data:`schemas.ID_PATTERN`).
        version: checkpoint version within the variant, int >= 0 (``loco/ckpt/<variant>/<version>``).
        created_unix_ns: creation time, ns since the Unix epoch.
        git_rev: git revision of the training code.
        config: the training configuration, a JSON object.
        data_hash: identifier (hash) of the training data set, non-empty.
        samples: number of training samples (transitions) seen.
        wall_time_s: training wall-clock time, s.
        metrics: name -> finite float (ints accepted, stored as floats).
        weights_file: weights file name inside the checkpoint directory (no path separators).
        sha256: lowercase hex sha256 of the weights file (64 chars).
    """

    variant: str
    version: int
    created_unix_ns: int
    git_rev: str
    config: dict[str, Any] = field(hash=False)
    data_hash: str
    samples: int
    wall_time_s: float
    metrics: dict[str, float] = field(hash=False)
    weights_file: str
    sha256: str

    def __post_init__(self) -> None:
        where = CHECKPOINT_MANIFEST_SCHEMA
        check_id(self.variant, "variant", where)
        _int(self.version, "version", where)
        _int(self.created_unix_ns, "created_unix_ns", where)
        _str(self.git_rev, "git_rev", where)
        object.__setattr__(self, "config", _json_object(self.config, "config", where))
        _str(self.data_hash, "data_hash", where, nonempty=True)
        _int(self.samples, "samples", where)
        object.__setattr__(self, "wall_time_s", _float(self.wall_time_s, "wall_time_s", where))
        if not isinstance(self.metrics, Mapping):
            raise SchemaError(f"{where}: metrics must be a mapping, got {type(self.metrics).__name__}")
        metrics: dict[str, float] = {}
        for name, value in self.metrics.items():
            if not isinstance(name, str) or not name:
                raise SchemaError(f"{where}: metric name {name!r} must be a non-empty str")
            if not is_finite_number(value):
                raise SchemaError(f"{where}: metric {name!r} must be a finite number, got {value!r}")
            metrics[name] = float(value)
        object.__setattr__(self, "metrics", metrics)
        _file_name(self.weights_file, "weights_file", where)
        if not isinstance(self.sha256, str) or not _SHA256_RE.fullmatch(self.sha256):
            raise SchemaError(f"{where}: sha256 must be 64 lowercase hex digits, got {self.sha256!r}")

    def to_dict(self) -> dict[str, Any]:
        """The JSON object written by :meth:`to_json` (with ``schema`` and ``schema_version``)."""
        return {
            "schema": CHECKPOINT_MANIFEST_SCHEMA,
            "schema_version": CHECKPOINT_MANIFEST_VERSION,
            "variant": self.variant,
            "version": self.version,
            "created_unix_ns": self.created_unix_ns,
            "git_rev": self.git_rev,
            "config": self.config,
            "data_hash": self.data_hash,
            "samples": self.samples,
            "wall_time_s": self.wall_time_s,
            "metrics": self.metrics,
            "weights_file": self.weights_file,
            "sha256": self.sha256,
        }

    def to_json(self) -> str:
        """Indented, key-sorted JSON text."""
        return dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str | bytes) -> Self:
        """Parse :meth:`to_json` output of any known version; SchemaError on anything else."""
        obj = _load(text, CHECKPOINT_MANIFEST_SCHEMA, CHECKPOINT_MANIFEST_VERSION, _CHECKPOINT_UPGRADES)
        _check_keys(obj, _CHECKPOINT_KEYS, CHECKPOINT_MANIFEST_SCHEMA)
        return cls(**obj)


_CHECKPOINT_KEYS = frozenset(CheckpointManifest.__dataclass_fields__)
