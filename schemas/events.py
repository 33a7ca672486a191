"""Episode and lifecycle events: small JSON records published on ``loco/<run_id>/ev/<collector_id>``.

Wire format: one UTF-8 JSON object, keys sorted, no NaN/Infinity::

    {"collector_id": "c0", "data": {...}, "kind": "episode_end", "run_id": "run-1",
     "schema": "loco.Event", "time_unix_ns": 1700000000000000000, "version": 1}

``data`` depends on ``kind``:

* ``episode_end``: exactly ``env_id`` (int >= 0), ``episode_id`` (int >= 0), ``length`` (int >= 1,
  steps), ``return`` (float, finite; ints are stored as floats), ``reason`` (``"terminated"`` or
  ``"truncated"``).
* ``stop``: exactly ``last_seq`` (int >= -1; -1 when no batch was published), ``transitions``
  (int >= 0), ``reason`` (non-empty str, e.g. ``"done"``, ``"signal"``, ``"error"``).
* ``start``: exactly the fields of :class:`StartInfo` (the run layout the collector publishes in,
  and who it is); typed, every key required.
* ``heartbeat``, ``error``: any JSON object (string keys, JSON values); ``error`` conventionally
  carries ``{"message": str}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from schemas._common import check_id, dumps, is_finite_number, is_int, json_safe, loads_strict
from schemas.errors import SchemaError

__all__ = [
    "EPISODE_END_REASONS",
    "EVENT_KINDS",
    "EVENT_SCHEMA",
    "EVENT_VERSION",
    "LEGACY_START_KEYS",
    "START_KEYS",
    "Event",
    "RunLayout",
    "StartInfo",
    "decode_event",
    "encode_event",
    "upgrade_legacy_start",
]

EVENT_SCHEMA = "loco.Event"
EVENT_VERSION = 1
EVENT_KINDS: frozenset[str] = frozenset({"start", "stop", "episode_end", "heartbeat", "error"})
EPISODE_END_REASONS: frozenset[str] = frozenset({"terminated", "truncated"})
_TOP_KEYS = frozenset({"schema", "version", "run_id", "collector_id", "kind", "time_unix_ns", "data"})
_MAX_BYTES = 1 << 20


def _check_exact_keys(data: Mapping[str, Any], required: frozenset[str], where: str) -> None:
    missing = sorted(required - data.keys())
    if missing:
        raise SchemaError(f"{where}: missing key {missing[0]!r}")
    extra = sorted(data.keys() - required)
    if extra:
        raise SchemaError(f"{where}: unexpected key {extra[0]!r}")


def _require_int(data: Mapping[str, Any], key: str, minimum: int, where: str) -> None:
    value = data[key]
    if not is_int(value) or value < minimum:
        raise SchemaError(f"{where}: {key} must be an int >= {minimum}, got {value!r}")


_EPISODE_END_KEYS = frozenset({"env_id", "episode_id", "length", "return", "reason"})
_STOP_KEYS = frozenset({"last_seq", "transitions", "reason"})


@dataclass(frozen=True)
class RunLayout:
    """What every batch of one run shares; a run has one, pinned (see ``loco record``).

    Attributes:
        schema_version: transition schema version the batches are written in.
        obs_dim: observation width (the ``obs`` / ``next_obs`` columns).
        obs_extras: observation extras beyond the base layout, in order.
        action_dim: action width.
        ctrl_dt / sim_dt: control and physics step (s).
        reward_terms: reward term names (the ``reward_terms`` column's width and order).
    """

    schema_version: int
    obs_dim: int
    obs_extras: tuple[str, ...]
    action_dim: int
    ctrl_dt: float
    sim_dt: float
    reward_terms: tuple[str, ...]

    def mismatch(self, other: RunLayout) -> str | None:
        """The first field in which ``other`` differs, as ``"name X, the run's is Y"``; None if equal."""
        for name in ("schema_version", "obs_dim", "obs_extras", "action_dim", "ctrl_dt", "sim_dt", "reward_terms"):
            mine, theirs = getattr(self, name), getattr(other, name)
            if mine != theirs:
                return f"{name} {list(theirs) if isinstance(theirs, tuple) else theirs}, the run's is " \
                       f"{list(mine) if isinstance(mine, tuple) else mine}"
        return None

    def batch_mismatch(self, obs_dim: int, reward_terms: tuple[str, ...]) -> str | None:
        """What a batch header can be checked against (obs width, reward terms); None if they fit."""
        if obs_dim != self.obs_dim:
            return f"obs_dim {obs_dim}, the run's is {self.obs_dim}"
        if tuple(reward_terms) != self.reward_terms:
            return f"reward_terms {list(reward_terms)}, the run's are {list(self.reward_terms)}"
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"schema_version": self.schema_version, "obs_dim": self.obs_dim, "obs_extras": list(self.obs_extras),
                "action_dim": self.action_dim, "ctrl_dt": self.ctrl_dt, "sim_dt": self.sim_dt,
                "reward_terms": list(self.reward_terms)}


_START_TYPES: dict[str, str] = {
    "schema_version": "int>=1", "obs_dim": "int>=1", "obs_extras": "strs", "action_dim": "int>=1",
    "ctrl_dt": "float>0", "sim_dt": "float>0", "reward_terms": "strs", "policy_id": "str", "envs": "int>=1",
    "batch_steps": "int>=1", "seed": "int", "noise": "float>=0", "episode_s": "float>0", "checkpoint": "str?",
    "pid": "int>=0", "host": "str",
}
START_KEYS: frozenset[str] = frozenset(_START_TYPES)

LEGACY_START_KEYS: frozenset[str] = START_KEYS - {"schema_version", "action_dim"}
"""The keys of the untyped start events collectors wrote before :class:`StartInfo` (git 6e72f6e to
feeb884, 2026-12-13 .. 2026-12-17). Such an event decodes: :func:`decode_event` fills in what those
collectors implied (the transition schema version they wrote, 2, and the schema's fixed action width)
and checks the rest like any start event. Any other key set is still an error."""
LEGACY_START_SCHEMA_VERSION = 2
"""The transition schema version every collector of the legacy start events wrote."""
LEGACY_ACTION_DIM = 12
"""The action width of the transition schema (fixed since v1)."""


def upgrade_legacy_start(data: Mapping[str, Any]) -> dict[str, Any]:
    """A legacy (untyped) start event's ``data`` in the current form; other data unchanged (a copy)."""
    out = dict(data)
    if isinstance(data, Mapping) and set(data) == LEGACY_START_KEYS:
        out["schema_version"] = LEGACY_START_SCHEMA_VERSION
        out["action_dim"] = LEGACY_ACTION_DIM
    return out


def _start_value(key: str, value: Any, where: str) -> Any:
    kind = _START_TYPES[key]
    bad = SchemaError(f"{where}: {key} must be {kind.replace('strs', 'a list of str').replace('?', ' or null')}, "
                      f"got {value!r}"[:300])
    if kind.startswith("int"):
        if not is_int(value) or (kind == "int>=1" and value < 1) or (kind == "int>=0" and value < 0):
            raise bad
        return int(value)
    if kind.startswith("float"):
        if not is_finite_number(value) or (kind == "float>0" and value <= 0) or (kind == "float>=0" and value < 0):
            raise bad
        return float(value)
    if kind == "strs":
        if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
            raise bad
        return tuple(value)
    if kind == "str?" and value is None:
        return None
    if not isinstance(value, str):
        raise bad
    return value


@dataclass(frozen=True)
class StartInfo:
    """The typed ``data`` of a ``start`` event: the layout a collector publishes in, and who it is.

    Attributes:
        schema_version, obs_dim, obs_extras, action_dim, ctrl_dt, sim_dt, reward_terms: its
            :class:`RunLayout`.
        policy_id: policy name (as in the batch headers). envs: robots simulated together.
        batch_steps: control steps per batch. seed / noise / episode_s: rollout settings.
        checkpoint: the expert checkpoint it loaded, or None. pid / host: the process.
    """

    schema_version: int
    obs_dim: int
    obs_extras: tuple[str, ...]
    action_dim: int
    ctrl_dt: float
    sim_dt: float
    reward_terms: tuple[str, ...]
    policy_id: str
    envs: int
    batch_steps: int
    seed: int
    noise: float
    episode_s: float
    checkpoint: str | None
    pid: int
    host: str

    @classmethod
    def from_data(cls, data: Mapping[str, Any]) -> StartInfo:
        """Validate a start event's ``data`` (exact keys, types and ranges); raises :class:`SchemaError`."""
        where = "event start data"
        if not isinstance(data, Mapping):
            raise SchemaError(f"{where}: must be a JSON object")
        _check_exact_keys(data, START_KEYS, where)
        return cls(**{key: _start_value(key, data[key], where) for key in _START_TYPES})

    def to_data(self) -> dict[str, Any]:
        """The event's ``data`` (tuples as lists)."""
        return {key: list(v) if isinstance(v := getattr(self, key), tuple) else v for key in _START_TYPES}

    @property
    def layout(self) -> RunLayout:
        return RunLayout(self.schema_version, self.obs_dim, self.obs_extras, self.action_dim, self.ctrl_dt,
                         self.sim_dt, self.reward_terms)


def _check_data(kind: str, data: dict[str, Any]) -> dict[str, Any]:
    """Validate (and normalise) ``data`` for ``kind``; returns the stored dict."""
    where = f"event {kind} data"
    if kind == "episode_end":
        _check_exact_keys(data, _EPISODE_END_KEYS, where)
        _require_int(data, "env_id", 0, where)
        _require_int(data, "episode_id", 0, where)
        _require_int(data, "length", 1, where)
        ret = data["return"]
        if not is_finite_number(ret):
            raise SchemaError(f"{where}: return must be a finite number, got {ret!r}")
        data["return"] = float(ret)
        if not isinstance(data["reason"], str) or data["reason"] not in EPISODE_END_REASONS:
            allowed = sorted(EPISODE_END_REASONS)
            raise SchemaError(f"{where}: reason must be one of {allowed}, got {data['reason']!r}")
    elif kind == "start":
        data = StartInfo.from_data(data).to_data()
    elif kind == "stop":
        _check_exact_keys(data, _STOP_KEYS, where)
        _require_int(data, "last_seq", -1, where)
        _require_int(data, "transitions", 0, where)
        if not isinstance(data["reason"], str) or not data["reason"]:
            raise SchemaError(f"{where}: reason must be a non-empty str, got {data['reason']!r}")
    return data


@dataclass(frozen=True)
class Event:
    """One episode or lifecycle event of one collector.

    Attributes:
        run_id: run id (matches :data:`schemas.ID_PATTERN`).
        collector_id: emitting collector (same pattern).
        kind: one of :data:`EVENT_KINDS`.
        time_unix_ns: wall-clock time of the event, ns since the Unix epoch, >= 0.
        data: kind-specific JSON object (see module docstring); validated and deep-copied on
            construction, so later changes to the caller's dict do not leak in. Not part of the hash.
        version: schema version, always :data:`EVENT_VERSION`.
    """

    run_id: str
    collector_id: str
    kind: str
    time_unix_ns: int
    data: dict[str, Any] = field(default_factory=dict, hash=False)
    version: int = EVENT_VERSION

    def __post_init__(self) -> None:
        check_id(self.run_id, "run_id", "event")
        check_id(self.collector_id, "collector_id", "event")
        if not isinstance(self.kind, str) or self.kind not in EVENT_KINDS:
            raise SchemaError(f"event: unknown kind {self.kind!r}, expected one of {sorted(EVENT_KINDS)}")
        if not is_int(self.time_unix_ns) or not 0 <= self.time_unix_ns < 2**63:
            raise SchemaError(f"event: time_unix_ns must be an int >= 0, got {self.time_unix_ns!r}")
        if not is_int(self.version) or self.version != EVENT_VERSION:
            raise SchemaError(f"event: version must be {EVENT_VERSION}, got {self.version!r}")
        if not isinstance(self.data, Mapping):
            raise SchemaError(f"event: data must be a JSON object, got {type(self.data).__name__}")
        object.__setattr__(self, "data", _check_data(self.kind, json_safe(self.data, "event data")))

    @property
    def start(self) -> StartInfo:
        """The typed data of a ``start`` event (raises :class:`SchemaError` for another kind)."""
        if self.kind != "start":
            raise SchemaError(f"event: a {self.kind} event has no start info")
        return StartInfo.from_data(self.data)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object written by :func:`encode_event`."""
        return {
            "schema": EVENT_SCHEMA,
            "version": self.version,
            "run_id": self.run_id,
            "collector_id": self.collector_id,
            "kind": self.kind,
            "time_unix_ns": self.time_unix_ns,
            "data": self.data,
        }


def encode_event(event: Event) -> bytes:
    """UTF-8 JSON bytes of ``event`` (sorted keys, compact separators)."""
    if not isinstance(event, Event):
        raise SchemaError(f"event: encode_event needs an Event, got {type(event).__name__}")
    return dumps(event.to_dict()).encode("utf-8")


def decode_event(data: bytes | bytearray | memoryview | str) -> Event:
    """Parse and validate event bytes (or text).

    Raises:
        SchemaError: not UTF-8 / JSON, not an object, wrong schema name, unknown or future version,
            missing or unexpected key, unknown kind, wrong types, bad ``data`` for the kind.
    """
    if isinstance(data, bytes | bytearray | memoryview | str) and len(data) > _MAX_BYTES:
        raise SchemaError(f"event: {len(data)} bytes is larger than the {_MAX_BYTES} byte limit")
    obj = loads_strict(data, "event")
    if not isinstance(obj, dict):
        raise SchemaError(f"event: expected a JSON object, got {type(obj).__name__}")
    if obj.get("schema") != EVENT_SCHEMA:
        raise SchemaError(f"event: schema name is {obj.get('schema')!r}, expected {EVENT_SCHEMA!r}")
    version = obj.get("version")
    if not is_int(version):
        raise SchemaError(f"event: version must be an int, got {version!r}")
    if version > EVENT_VERSION:
        raise SchemaError(
            f"event: version {version} is newer than this reader (knows {EVENT_VERSION}); upgrade loco"
        )
    if version != EVENT_VERSION:
        raise SchemaError(f"event: unknown version {version}")
    _check_exact_keys(obj, _TOP_KEYS, "event")
    if not isinstance(obj["data"], dict):
        raise SchemaError(f"event: data must be a JSON object, got {type(obj['data']).__name__}")
    data = obj["data"]
    if obj["kind"] == "start":  # written before StartInfo: upgraded, then checked like a new one
        data = upgrade_legacy_start(data)
    return Event(
        run_id=obj["run_id"],
        collector_id=obj["collector_id"],
        kind=obj["kind"],
        time_unix_ns=obj["time_unix_ns"],
        data=data,
    )
