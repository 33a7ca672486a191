"""Transition batch: one Arrow IPC stream holding ``n`` env steps of one collector.

One row is one control step (``ctrl_dt``) of one simulated robot. The wire format is an Arrow IPC
*stream* with exactly one record batch; the :class:`BatchHeader` lives in the Arrow schema metadata
under ``b"loco.*"`` keys. Column layout is described once, in :data:`FIELDS`; everything else
(validation, the Arrow schema, ``to_numpy`` shapes, the README table) is derived from it.

Shapes below use ``n`` = rows, ``obs_dim`` = ``header.obs_dim``, ``K`` = ``len(header.reward_terms)``.

Versions:
    * v2 (current): all of :data:`FIELDS`.
    * v1: no ``policy_action`` / ``reward_terms`` columns and no ``loco.reward_terms`` metadata key.
      :func:`decode` upgrades it: ``policy_action := action``, ``reward_terms :=`` zero-width
      ``(n, 0)``, ``header.reward_terms = ()``, ``header.version = 2``.

Typical use::

    batch = build_batch(header, columns)        # columns: dict name -> np.ndarray (n,) or (n, width)
    payload = encode(batch)                     # bytes, Arrow IPC stream
    header, batch = decode(payload)             # validated, upgraded to the current version
    arrays = to_numpy(batch)                    # dict name -> np.ndarray, zero-copy where possible
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from schemas._common import ID_PATTERN, check_id, is_int
from schemas.errors import SchemaError

__all__ = [
    "CURRENT_VERSION",
    "FIELDS",
    "FIELDS_BY_NAME",
    "FIELD_NAMES",
    "ID_PATTERN",
    "SCHEMA_NAME",
    "SUPPORTED_VERSIONS",
    "BatchHeader",
    "Field",
    "allocate_columns",
    "arrow_schema",
    "build_batch",
    "check_column_values",
    "concat",
    "decode",
    "decode_layout",
    "encode",
    "encode_columns",
    "field_width",
    "fields_for_version",
    "header_of",
    "to_numpy",
]

SCHEMA_NAME = "loco.TransitionBatch"
CURRENT_VERSION = 2
SUPPORTED_VERSIONS: tuple[int, ...] = (1, 2)

_MAX_OBS_DIM = 1 << 16
_MAX_REWARD_TERMS = 1 << 10
_INT_RE = re.compile(r"-?(0|[1-9][0-9]*)")

# Metadata keys (bytes -> bytes in the Arrow schema). Integers are ASCII decimal, reward_terms is a
# JSON array of strings.
KEY_SCHEMA = b"loco.schema"
KEY_VERSION = b"loco.version"
KEY_RUN_ID = b"loco.run_id"
KEY_COLLECTOR_ID = b"loco.collector_id"
KEY_SEQ = b"loco.seq"
KEY_OBS_DIM = b"loco.obs_dim"
KEY_POLICY_ID = b"loco.policy_id"
KEY_CREATED = b"loco.created_unix_ns"
KEY_REWARD_TERMS = b"loco.reward_terms"

# Symbolic widths, resolved from the header.
OBS_DIM = "obs_dim"
N_TERMS = "reward_terms"

_ARROW_SCALAR = {
    "float32": pa.float32(),
    "float64": pa.float64(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "bool": pa.bool_(),
}


class Field(NamedTuple):
    """One column of the transition batch (a named tuple: ``name, dtype, width = field[:3]``).

    Attributes:
        name: column name.
        dtype: numpy dtype name of the element (``float32``, ``float64``, ``int32``, ``int64``, ``bool``).
        width: ``None`` for a scalar column (shape ``(n,)``), an int for a fixed vector (shape
            ``(n, width)``), or ``"obs_dim"`` / ``"reward_terms"`` for a width taken from the header.
        unit: physical unit(s), ``"-"`` if dimensionless.
        doc: one-line meaning.
        since: first schema version that has the column.
    """

    name: str
    dtype: str
    width: int | str | None
    unit: str
    doc: str
    since: int = 1

    @property
    def is_vector(self) -> bool:
        """True for ``(n, width)`` columns, False for ``(n,)`` columns."""
        return self.width is not None

    @property
    def is_float(self) -> bool:
        """True for float32 / float64 columns (these must be finite)."""
        return self.dtype.startswith("float")

    def resolve_width(self, obs_dim: int, n_terms: int) -> int | None:
        """Concrete width for a header with ``obs_dim`` and ``n_terms`` reward terms (None: scalar)."""
        if self.width == OBS_DIM:
            return obs_dim
        if self.width == N_TERMS:
            return n_terms
        assert self.width is None or isinstance(self.width, int)
        return self.width

    def arrow_type(self, obs_dim: int, n_terms: int) -> pa.DataType:
        """Arrow type: the scalar type, or ``pa.list_(scalar, width)`` (fixed-size list)."""
        scalar = _ARROW_SCALAR[self.dtype]
        width = self.resolve_width(obs_dim, n_terms)
        return scalar if width is None else pa.list_(scalar, width)


#: Ordered column layout of the current version (v2). ``since`` marks columns added after v1.
FIELDS: tuple[Field, ...] = (
    Field("env_id", "int32", None, "-", "index of the robot in the collector's vectorised sim, >= 0"),
    Field("episode_id", "int64", None, "-", "episode id, unique per collector, >= 0"),
    Field("step", "int32", None, "-", "index of this step within its episode, 0-based"),
    Field("sim_time", "float64", None, "s", "simulation time since episode start, at the start of the step"),
    Field("obs", "float32", OBS_DIM, "mixed", "policy observation before the step (see DESIGN.md)"),
    Field("action", "float32", 12, "-", "executed action (after exploration noise), joint-angle offsets"),
    Field("policy_action", "float32", 12, "-", "the policy's noiseless action", since=2),
    Field("reward", "float32", None, "-", "total reward of the step"),
    Field("reward_terms", "float32", N_TERMS, "-", "per-term rewards, named by header.reward_terms", since=2),
    Field("terminated", "bool", None, "-", "episode ended in a terminal state after this step"),
    Field("truncated", "bool", None, "-", "episode was cut (time limit, reset) after this step"),
    Field("command", "float32", 3, "m/s, m/s, rad/s", "velocity command (vx, vy, wz)"),
    Field("qpos", "float32", 19, "m, -, rad", "MuJoCo qpos before the step: base pos, quat wxyz, 12 joints"),
    Field("qvel", "float32", 18, "m/s, rad/s",
          "MuJoCo qvel before the step: base lin (world), ang (body), joints"),
    Field("qacc", "float32", 18, "m/s^2, rad/s^2", "MuJoCo qacc (generalized accelerations) of the step"),
    Field("tau", "float32", 12, "N m", "actuator torques, mean over the control step"),
    Field("foot_force", "float32", 12, "N", "contact force, 4 feet (FL FR RL RR) x xyz, world frame"),
    Field("foot_contact", "bool", 4, "-", "foot in contact, FL FR RL RR"),
    Field("friction", "float32", None, "-", "ground friction coefficient of the episode"),
    Field("push_force", "float32", 3, "N", "external push on the base during the step, world frame"),
    Field("next_obs", "float32", OBS_DIM, "mixed", "observation after the step"),
    Field("next_qpos", "float32", 19, "m, -, rad", "qpos after the step"),
    Field("next_qvel", "float32", 18, "m/s, rad/s", "qvel after the step"),
)
FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in FIELDS)
FIELDS_BY_NAME: Mapping[str, Field] = {f.name: f for f in FIELDS}
_NON_NEGATIVE = ("env_id", "episode_id", "step", "sim_time")


def fields_for_version(version: int) -> tuple[Field, ...]:
    """The ordered columns of schema ``version`` (1 or 2)."""
    if version not in SUPPORTED_VERSIONS:
        raise SchemaError(f"transition batch: unknown version {version}")
    return tuple(f for f in FIELDS if f.since <= version)


def field_width(name: str, obs_dim: int, n_terms: int) -> int | None:
    """Width of column ``name`` (``None`` for scalar columns), given ``obs_dim`` and the number of
    reward terms. Raises SchemaError for an unknown column name."""
    try:
        return FIELDS_BY_NAME[name].resolve_width(obs_dim, n_terms)
    except KeyError:
        raise SchemaError(f"transition batch: unknown column {name!r}") from None


# --------------------------------------------------------------------------------------------- header


@dataclass(frozen=True)
class BatchHeader:
    """Per-batch header, stored in the Arrow schema metadata.

    Attributes:
        run_id: run this batch belongs to (matches :data:`ID_PATTERN`).
        collector_id: publishing collector (matches :data:`ID_PATTERN`).
        seq: batch sequence number, strictly increasing per collector, starting at 0.
        obs_dim: width of ``obs`` / ``next_obs``, >= 1.
        policy_id: which policy produced the actions (e.g. ``"expert/3"``, ``"random"``), non-empty.
        created_unix_ns: wall-clock creation time of the batch, ns since the Unix epoch.
        reward_terms: names of the ``reward_terms`` columns, unique, non-empty. A list is accepted and
            stored as a tuple.
        version: schema version; always :data:`CURRENT_VERSION` (older payloads are upgraded on decode).
    """

    run_id: str
    collector_id: str
    seq: int
    obs_dim: int
    policy_id: str
    created_unix_ns: int
    reward_terms: tuple[str, ...]
    version: int = CURRENT_VERSION

    def __post_init__(self) -> None:
        where = "transition batch header"
        check_id(self.run_id, "run_id", where)
        check_id(self.collector_id, "collector_id", where)
        if not is_int(self.seq) or not 0 <= self.seq < 2**63:
            raise SchemaError(f"{where}: seq must be an int >= 0, got {self.seq!r}")
        if not is_int(self.obs_dim) or not 1 <= self.obs_dim <= _MAX_OBS_DIM:
            raise SchemaError(f"{where}: obs_dim must be an int in 1..{_MAX_OBS_DIM}, got {self.obs_dim!r}")
        if not isinstance(self.policy_id, str) or not self.policy_id:
            raise SchemaError(f"{where}: policy_id must be a non-empty str, got {self.policy_id!r}")
        if not is_int(self.created_unix_ns) or not 0 <= self.created_unix_ns < 2**63:
            raise SchemaError(f"{where}: created_unix_ns must be an int >= 0, got {self.created_unix_ns!r}")
        terms = self.reward_terms
        if isinstance(terms, list):
            terms = tuple(terms)
            object.__setattr__(self, "reward_terms", terms)
        if not isinstance(terms, tuple) or not all(isinstance(t, str) and t for t in terms):
            raise SchemaError(f"{where}: reward_terms must be a tuple of non-empty str, got {terms!r}")
        if len(set(terms)) != len(terms) or len(terms) > _MAX_REWARD_TERMS:
            raise SchemaError(f"{where}: reward_terms must be unique, at most {_MAX_REWARD_TERMS}: {terms!r}")
        if self.version != CURRENT_VERSION or not is_int(self.version):
            raise SchemaError(f"{where}: version must be {CURRENT_VERSION}, got {self.version!r}")

    @property
    def n_terms(self) -> int:
        """Number of reward terms ``K`` (width of the ``reward_terms`` column)."""
        return len(self.reward_terms)


def _header_to_metadata(header: BatchHeader) -> dict[bytes, bytes]:
    return {
        KEY_SCHEMA: SCHEMA_NAME.encode(),
        KEY_VERSION: str(header.version).encode(),
        KEY_RUN_ID: header.run_id.encode(),
        KEY_COLLECTOR_ID: header.collector_id.encode(),
        KEY_SEQ: str(header.seq).encode(),
        KEY_OBS_DIM: str(header.obs_dim).encode(),
        KEY_POLICY_ID: header.policy_id.encode(),
        KEY_CREATED: str(header.created_unix_ns).encode(),
        KEY_REWARD_TERMS: json.dumps(list(header.reward_terms), separators=(",", ":")).encode(),
    }


def _meta_str(metadata: Mapping[bytes, bytes], key: bytes) -> str:
    if key not in metadata:
        raise SchemaError(f"transition batch: header key {key.decode()!r} missing")
    try:
        return metadata[key].decode("utf-8")
    except UnicodeDecodeError:
        raise SchemaError(f"transition batch: header key {key.decode()!r} is not utf-8") from None


def _meta_int(metadata: Mapping[bytes, bytes], key: bytes) -> int:
    text = _meta_str(metadata, key)
    if len(text) > 20 or not _INT_RE.fullmatch(text):
        raise SchemaError(f"transition batch: header key {key.decode()!r} is not an integer: {text[:40]!r}")
    return int(text)


def _layout_from_metadata(metadata: Mapping[bytes, bytes] | None) -> tuple[int, int, int]:
    """``(version, obs_dim, n_terms)`` from schema metadata, checking name and version first."""
    if not metadata:
        raise SchemaError("transition batch: no schema metadata (not a loco.TransitionBatch)")
    if KEY_SCHEMA not in metadata:
        raise SchemaError("transition batch: no 'loco.schema' metadata key (not a loco.TransitionBatch)")
    name = metadata[KEY_SCHEMA].decode("utf-8", errors="replace")
    if name != SCHEMA_NAME:
        raise SchemaError(f"transition batch: schema name is {name[:60]!r}, expected {SCHEMA_NAME!r}")
    version = _meta_int(metadata, KEY_VERSION)
    if version > CURRENT_VERSION:
        raise SchemaError(
            f"transition batch: version {version} is newer than this reader "
            f"(knows {SUPPORTED_VERSIONS[0]}..{CURRENT_VERSION}); upgrade loco"
        )
    if version not in SUPPORTED_VERSIONS:
        raise SchemaError(f"transition batch: unknown version {version}")
    obs_dim = _meta_int(metadata, KEY_OBS_DIM)
    if not 1 <= obs_dim <= _MAX_OBS_DIM:
        raise SchemaError(f"transition batch: header obs_dim {obs_dim} out of range 1..{_MAX_OBS_DIM}")
    n_terms = len(_meta_reward_terms(metadata)) if version >= 2 else 0
    return version, obs_dim, n_terms


def _meta_reward_terms(metadata: Mapping[bytes, bytes]) -> tuple[str, ...]:
    if KEY_REWARD_TERMS not in metadata:
        raise SchemaError("transition batch: header key 'loco.reward_terms' missing")
    return _parse_reward_terms(metadata[KEY_REWARD_TERMS])


@functools.lru_cache(maxsize=256)
def _parse_reward_terms(raw: bytes) -> tuple[str, ...]:
    """The reward term names of a ``loco.reward_terms`` value (cached: every batch of a run repeats it;
    errors are raised again each time, not cached)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SchemaError("transition batch: header key 'loco.reward_terms' is not utf-8") from None
    try:
        terms = json.loads(text)
    except ValueError:
        raise SchemaError("transition batch: header key 'loco.reward_terms' is not JSON") from None
    if not isinstance(terms, list) or not all(isinstance(t, str) for t in terms):
        raise SchemaError("transition batch: header key 'loco.reward_terms' is not a JSON list of strings")
    return tuple(terms)


def _header_from_metadata(metadata: Mapping[bytes, bytes] | None) -> tuple[BatchHeader, int]:
    """Parse the header; returns it (already upgraded to the current version) and the wire version."""
    version, _, _ = _layout_from_metadata(metadata)
    assert metadata is not None
    terms = _meta_reward_terms(metadata) if version >= 2 else ()
    header = BatchHeader(
        run_id=_meta_str(metadata, KEY_RUN_ID),
        collector_id=_meta_str(metadata, KEY_COLLECTOR_ID),
        seq=_meta_int(metadata, KEY_SEQ),
        obs_dim=_meta_int(metadata, KEY_OBS_DIM),
        policy_id=_meta_str(metadata, KEY_POLICY_ID),
        created_unix_ns=_meta_int(metadata, KEY_CREATED),
        reward_terms=terms,
    )
    return header, version


def header_of(batch: pa.RecordBatch) -> BatchHeader:
    """The :class:`BatchHeader` stored in ``batch``'s schema metadata (SchemaError if absent/bad)."""
    return _header_from_metadata(batch.schema.metadata)[0]


@functools.lru_cache(maxsize=256)
def _base_schema(version: int, obs_dim: int, n_terms: int) -> pa.Schema:
    fields = fields_for_version(version)
    return pa.schema([pa.field(f.name, f.arrow_type(obs_dim, n_terms), nullable=False) for f in fields])


def arrow_schema(header: BatchHeader) -> pa.Schema:
    """The Arrow schema (fields and header metadata) of a current-version batch with ``header``."""
    return _base_schema(CURRENT_VERSION, header.obs_dim, header.n_terms).with_metadata(
        _header_to_metadata(header)
    )


# ---------------------------------------------------------------------------------------------- build


def _fixed_list(values: pa.Array, width: int, type_: pa.DataType, n: int) -> pa.FixedSizeListArray:
    """Fixed-size list array of ``n`` rows over flat ``values`` (length ``n * width``), zero-copy."""
    if width == 0:  # from_arrays divides by list_size; build zero-width lists from buffers instead.
        return pa.FixedSizeListArray.from_buffers(type_, n, [None], children=[values])
    return pa.FixedSizeListArray.from_arrays(values, width)


def _prepare_column(field: Field, value: object, n: int, width: int | None) -> np.ndarray:
    """Check one numpy column and return it flat, contiguous, with the field's dtype. Shape ``(n * w,)``."""
    where = f"transition batch: column {field.name!r}"
    arr = np.asarray(value)
    want = (n,) if width is None else (n, width)
    if arr.shape != want:
        raise SchemaError(f"{where} has shape {arr.shape}, expected {want}")
    kind = arr.dtype.kind
    if field.dtype == "bool":
        if kind != "b":
            raise SchemaError(f"{where} has dtype {arr.dtype}, expected bool")
    elif field.is_float:
        if kind not in "fiu":
            raise SchemaError(f"{where} has dtype {arr.dtype}, expected {field.dtype}")
    elif kind not in "iu":
        raise SchemaError(f"{where} has dtype {arr.dtype}, expected {field.dtype}")
    target = np.dtype(field.dtype)
    if kind in "iu" and target.kind == "i" and arr.size and not np.can_cast(arr.dtype, target):
        info = np.iinfo(target)
        if arr.min() < info.min or arr.max() > info.max:
            raise SchemaError(f"{where} has values outside the {field.dtype} range")
    with np.errstate(over="ignore", invalid="ignore"):
        flat = np.ascontiguousarray(arr, dtype=target).reshape(-1)
    if field.is_float:
        _check_finite(field.name, flat, 1 if width is None else width)
    return flat


def _check_finite(name: str, flat: np.ndarray, width: int) -> None:
    """Raise SchemaError naming ``name`` and the first bad row if ``flat`` holds NaN or +-inf."""
    # NaN or inf anywhere makes the sum non-finite; a sum of finite values is finite unless it
    # overflows. Summing in the column's own dtype (SIMD, ~4x faster than a float64 sum of float32)
    # can overflow for huge finite values, so the exact element-wise check runs whenever it is not.
    with np.errstate(over="ignore", invalid="ignore"):
        total = flat.sum()
    if np.isfinite(total):
        return
    ok = np.isfinite(flat)
    if not ok.all():
        index = int(np.argmin(ok))
        row = index // max(width, 1)
        value = float(flat[index])
        raise SchemaError(f"transition batch: column {name!r} has non-finite value {value} at row {row}")


def allocate_columns(n: int, obs_dim: int, n_terms: int) -> dict[str, np.ndarray]:
    """Zero-filled numpy columns for ``n`` rows, ready to fill and pass to :func:`build_batch`.

    Returns:
        name -> array of the field dtype, shaped ``(n,)`` or ``(n, width)``, in :data:`FIELDS` order.
    """
    out: dict[str, np.ndarray] = {}
    for field in FIELDS:
        width = field.resolve_width(obs_dim, n_terms)
        out[field.name] = np.zeros((n,) if width is None else (n, width), dtype=field.dtype)
    return out


def build_batch(header: BatchHeader, columns: Mapping[str, np.ndarray]) -> pa.RecordBatch:
    """Validate numpy columns and assemble a current-version record batch.

    Args:
        header: the batch header (its ``obs_dim`` and ``reward_terms`` fix the widths).
        columns: exactly the names in :data:`FIELD_NAMES`; scalar columns shaped ``(n,)``, vector
            columns ``(n, width)`` (``width`` from :func:`field_width`). Float columns may be any real
            dtype and are cast to the field dtype (float32 / float64); int columns must be integers in
            range; bool columns must be bool.

    Returns:
        A record batch with ``n`` rows, columns in :data:`FIELDS` order, header in the schema
        metadata. Columns already in the field dtype and C-contiguous are not copied: the batch shares
        their memory, so encode it before overwriting those arrays.

    Raises:
        SchemaError: missing or extra column, wrong shape / length / dtype, non-finite float,
            negative ``env_id`` / ``episode_id`` / ``step`` / ``sim_time``.
    """
    if not isinstance(header, BatchHeader):
        raise SchemaError(f"transition batch: header must be a BatchHeader, got {type(header).__name__}")
    missing = [name for name in FIELD_NAMES if name not in columns]
    if missing:
        raise SchemaError(f"transition batch: missing column {missing[0]!r}")
    extra = sorted(str(name) for name in columns if name not in FIELDS_BY_NAME)
    if extra:
        raise SchemaError(f"transition batch: unexpected column {extra[0]!r}")
    n = int(np.shape(columns["env_id"])[0]) if np.ndim(columns["env_id"]) else -1
    if n < 0:
        raise SchemaError("transition batch: column 'env_id' must have shape (n,)")
    schema = arrow_schema(header)
    arrays: list[pa.Array] = []
    for field, arrow_field in zip(FIELDS, schema, strict=True):
        width = field.resolve_width(header.obs_dim, header.n_terms)
        flat = _prepare_column(field, columns[field.name], n, width)
        if field.name in _NON_NEGATIVE and flat.size and flat.min() < 0:
            raise SchemaError(f"transition batch: column {field.name!r} has negative values")
        values = pa.array(flat)
        arrays.append(values if width is None else _fixed_list(values, width, arrow_field.type, n))
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


# --------------------------------------------------------------------------------------------- encode


def _check_layout(schema: pa.Schema, version: int, obs_dim: int, n_terms: int) -> dict[str, int]:
    """Check column names and types against ``version``; returns name -> column index."""
    index: dict[str, int] = {}
    for i, name in enumerate(schema.names):
        if name in index:
            raise SchemaError(f"transition batch: duplicate column {name!r}")
        index[name] = i
    expected = fields_for_version(version)
    for field in expected:
        if field.name not in index:
            raise SchemaError(f"transition batch: missing column {field.name!r} (version {version})")
    known = {f.name for f in expected}
    extra = [name for name in schema.names if name not in known]
    if extra:
        raise SchemaError(f"transition batch: unexpected column {extra[0]!r} (version {version})")
    for field in expected:
        _check_type(field, schema.field(index[field.name]).type, obs_dim, n_terms)
    return index


def _check_type(field: Field, got: pa.DataType, obs_dim: int, n_terms: int) -> None:
    where = f"transition batch: column {field.name!r}"
    scalar = _ARROW_SCALAR[field.dtype]
    width = field.resolve_width(obs_dim, n_terms)
    if width is None:
        if got != scalar:
            raise SchemaError(f"{where} has type {got}, expected {scalar}")
        return
    if not pa.types.is_fixed_size_list(got) or got.value_type != scalar:
        raise SchemaError(f"{where} has type {got}, expected fixed_size_list<{scalar}>[{width}]")
    if got.list_size != width:
        if field.width == OBS_DIM:
            raise SchemaError(f"{where} has width {got.list_size}, header says obs_dim {obs_dim}")
        if field.width == N_TERMS:
            raise SchemaError(f"{where} has width {got.list_size}, header names {n_terms} reward terms")
        raise SchemaError(f"{where} has width {got.list_size}, expected {width}")


def encode(batch: pa.RecordBatch) -> bytes:
    """Serialise a batch from :func:`build_batch` (or :func:`decode`) to Arrow IPC stream bytes.

    Checks the header metadata and the column layout (not the values: :func:`build_batch` did).
    """
    if not isinstance(batch, pa.RecordBatch):
        raise SchemaError(f"transition batch: encode needs a pyarrow.RecordBatch, got {type(batch).__name__}")
    header, version = _header_from_metadata(batch.schema.metadata)
    if version != CURRENT_VERSION:
        raise SchemaError(f"transition batch: can only encode version {CURRENT_VERSION}, batch has {version}")
    _check_layout(batch.schema, version, header.obs_dim, header.n_terms)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, batch.schema) as writer:
        writer.write_batch(batch)
    return sink.getvalue().to_pybytes()


def encode_columns(header: BatchHeader, columns: Mapping[str, np.ndarray]) -> bytes:
    """Shortcut for ``encode(build_batch(header, columns))``."""
    return encode(build_batch(header, columns))


# --------------------------------------------------------------------------------------------- decode

_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"  # continuation marker + zero length
_READ_OPTIONS = pa.ipc.IpcReadOptions(
    ensure_alignment=pa.ipc.Alignment.DataTypeSpecific,  # copy only misaligned buffers (memoryview input)
    use_threads=False,
)


def _as_buffer(data: object) -> pa.Buffer:
    if isinstance(data, pa.Buffer):
        return data
    if isinstance(data, bytes | bytearray | memoryview):
        try:
            return pa.py_buffer(data)
        except Exception as exc:  # e.g. a non-contiguous memoryview
            raise SchemaError(f"transition batch: unusable buffer ({exc})") from None
    raise SchemaError(f"transition batch: expected bytes, got {type(data).__name__}")


def _read_single_batch(buf: pa.Buffer) -> pa.RecordBatch:
    """Parse an Arrow IPC stream that must hold exactly one record batch and nothing after it."""
    # The reader treats a missing end-of-stream marker as the end; require it, so that a payload cut
    # right before the marker (a partial write) is not taken for a whole one.
    if buf.size < len(_EOS) or buf[buf.size - len(_EOS) :].to_pybytes() != _EOS:
        raise SchemaError("transition batch: truncated or not an Arrow IPC stream (no end-of-stream marker)")
    source = pa.BufferReader(buf)
    reader = pa.ipc.open_stream(source, options=_READ_OPTIONS)
    _ = reader.schema.names  # invalid utf-8 in a column name raises here, inside the pyarrow guard
    # Check name and version before reading the body, so a future version fails with a clear message.
    _layout_from_metadata(reader.schema.metadata)
    try:
        batch = reader.read_next_batch()
    except StopIteration:
        raise SchemaError("transition batch: stream holds no record batch") from None
    try:
        reader.read_next_batch()
    except StopIteration:
        pass
    else:
        raise SchemaError("transition batch: stream holds more than one record batch")
    if source.tell() != buf.size:
        raise SchemaError(f"transition batch: {buf.size - source.tell()} bytes after the end of the stream")
    batch.validate(full=True)
    return batch


def _flat_values(column: pa.Array | pa.ChunkedArray) -> pa.Array | pa.ChunkedArray:
    """Flat child values of a fixed-size list column (respecting offset), zero-copy."""
    if isinstance(column, pa.ChunkedArray):
        if not pa.types.is_fixed_size_list(column.type):
            return column
        return pa.chunked_array([_flat_values(chunk) for chunk in column.chunks], column.type.value_type)
    if isinstance(column, pa.FixedSizeListArray):
        size = column.type.list_size
        # slicing the child array avoids pyarrow's compute dispatch behind ``flatten()``
        return column.values.slice(column.offset * size, len(column) * size)
    return column


def _check_values(batch: pa.RecordBatch, index: Mapping[str, int], fields: Sequence[Field]) -> None:
    """No nulls anywhere, floats finite, ids / steps / times non-negative."""
    for field in fields:
        check_column_values(field, batch.column(index[field.name]))


def check_column_values(field: Field, column: pa.Array | pa.ChunkedArray, values: np.ndarray | None = None) -> None:
    """The per-value checks :func:`decode` makes on one column: no nulls, finite floats, and
    ``env_id`` / ``episode_id`` / ``step`` / ``sim_time`` non-negative.

    Args:
        field: the column's field.
        column: the column, of ``field``'s type (as :func:`decode_layout` guarantees). It may be the
            concatenation of many batches' columns (``pa.concat_arrays``, or a chunked array): it
            passes exactly when every piece would, so a reader can check many batches at once and, only
            when that fails, decode them one by one to find the bad one (the row in the message is then
            counted from the start of ``column``).
        values: optional numpy array holding exactly ``column``'s values (``(n,)`` or ``(n, width)``,
            C-contiguous, e.g. a copy in aligned memory): the value checks read it instead of the Arrow
            buffers (nulls are still counted on ``column``).

    Raises:
        SchemaError: naming the column (and the row, for a non-finite value).
    """
    flat_values = _flat_values(column)
    if column.null_count or flat_values.null_count:
        raise SchemaError(f"transition batch: column {field.name!r} has null values")
    if field.dtype == "bool":
        return
    flat = flat_values.to_numpy(zero_copy_only=False) if values is None else values.reshape(-1)
    if field.is_float:
        width = column.type.list_size if field.is_vector else 1
        _check_finite(field.name, flat, width)
    if field.name in _NON_NEGATIVE and flat.size and flat.min() < 0:
        raise SchemaError(f"transition batch: column {field.name!r} has negative values")


_UNALIGNED_OPTIONS = pa.ipc.IpcReadOptions(use_threads=False)  # never copies: buffers stay where they are


def decode_layout(data: bytes | bytearray | memoryview | pa.Buffer) -> tuple[BatchHeader, pa.RecordBatch] | None:
    """:func:`decode` without the per-value checks, for the common case only; ``None`` otherwise.

    Makes every check :func:`decode` makes except :func:`check_column_values` (the framing: exactly
    one record batch, end-of-stream marker, no trailing bytes, full Arrow validation; the header; the
    column names, order and types), and accepts only payloads of the current version whose columns
    are already in :data:`FIELDS` order with non-nullable fields, so the batch is returned as read.
    Anything else, good or bad (an older version to upgrade, another column order, junk), gives
    ``None``: call :func:`decode`, which upgrades it or raises the right :class:`SchemaError`.

    So ``decode_layout(data)`` plus :func:`check_column_values` on every column accepts exactly
    what :func:`decode` accepts, with the same header and values. Buffers are not realigned (they
    may be misaligned views of ``data``): meant for readers that copy the columns out (e.g.
    concatenate them) before looking at the values.
    """
    try:
        buf = _as_buffer(data)
        if buf.size < len(_EOS) or buf[buf.size - len(_EOS) :].to_pybytes() != _EOS:
            return None
        source = pa.BufferReader(buf)
        reader = pa.ipc.open_stream(source, options=_UNALIGNED_OPTIONS)
        schema = reader.schema
        header, version = _header_from_metadata(schema.metadata)
        expected = _base_schema(version, header.obs_dim, header.n_terms)
        if version != CURRENT_VERSION or not schema.equals(expected, check_metadata=False):
            return None
        batch = reader.read_next_batch()
        if source.tell() != buf.size - len(_EOS):  # only the end-of-stream marker may follow
            return None
        batch.validate(full=True)
        return header, batch
    except Exception:  # anything unusual (SchemaError, pyarrow errors on junk): decode says what
        return None


def decode(data: bytes | bytearray | memoryview | pa.Buffer) -> tuple[BatchHeader, pa.RecordBatch]:
    """Parse and validate transition-batch bytes; upgrade older versions to the current one.

    Args:
        data: Arrow IPC stream bytes as written by :func:`encode` (any version in
            :data:`SUPPORTED_VERSIONS`). Not copied: the returned batch references this memory.

    Returns:
        ``(header, batch)``: the header (``version == CURRENT_VERSION``) and a record batch with the
        columns of :data:`FIELDS` in that order, its schema metadata describing the upgraded header.

    Raises:
        SchemaError: and only SchemaError, for anything wrong: not an Arrow IPC stream, truncated,
            wrong schema name, unknown or future version, missing / extra / mistyped column, width not
            matching the header, bad header value, nulls, non-finite floats, not exactly one batch.
    """
    try:
        buf = _as_buffer(data)
        try:
            batch = _read_single_batch(buf)
        except SchemaError:
            raise
        except Exception as exc:  # pyarrow raises many types (ArrowInvalid, OSError, ...) on junk
            detail = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ""
            raise SchemaError(
                f"transition batch: not a valid Arrow IPC stream ({type(exc).__name__}: {detail})"
            ) from None
        header, version = _header_from_metadata(batch.schema.metadata)
        fields = fields_for_version(version)
        index = _check_layout(batch.schema, version, header.obs_dim, header.n_terms)
        _check_values(batch, index, fields)
        return header, _canonical(batch, header, index, version)
    except SchemaError:
        raise
    except Exception as exc:  # pragma: no cover - defensive: decode raises SchemaError only
        raise SchemaError(f"transition batch: cannot decode ({type(exc).__name__}: {exc})") from None


def _canonical(
    batch: pa.RecordBatch, header: BatchHeader, index: Mapping[str, int], version: int
) -> pa.RecordBatch:
    """Current-version batch in :data:`FIELDS` order (zero-copy; v1 gains the v2 columns)."""
    if version == CURRENT_VERSION and tuple(batch.schema.names) == FIELD_NAMES:
        return batch
    schema = arrow_schema(header)
    n = batch.num_rows
    arrays: list[pa.Array] = []
    for field, arrow_field in zip(FIELDS, schema, strict=True):
        if field.name in index:
            arrays.append(batch.column(index[field.name]))
        elif field.name == "policy_action":  # v1 -> v2: the executed action is the best we have
            arrays.append(batch.column(index["action"]))
        elif field.name == "reward_terms":  # v1 -> v2: no terms recorded
            arrays.append(_fixed_list(pa.array(np.zeros(0, np.float32)), 0, arrow_field.type, n))
        else:  # pragma: no cover - every v2 column is either in v1 or handled above
            raise SchemaError(f"transition batch: no upgrade rule for column {field.name!r}")
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


# ------------------------------------------------------------------------------------------- to numpy


def to_numpy(batch: pa.RecordBatch) -> dict[str, np.ndarray]:
    """Columns as numpy arrays: scalar columns ``(n,)``, vector columns ``(n, width)``.

    Numeric columns are zero-copy views of the Arrow buffers and therefore read-only; bool columns
    (bit-packed in Arrow) are copied into ``np.bool_`` arrays.
    """
    out: dict[str, np.ndarray] = {}
    n = batch.num_rows
    for name, column in zip(batch.schema.names, batch.columns, strict=True):
        if isinstance(column, pa.FixedSizeListArray):
            flat = column.flatten().to_numpy(zero_copy_only=False)
            out[name] = flat.reshape(n, column.type.list_size)
        else:
            out[name] = column.to_numpy(zero_copy_only=False)
    return out


def concat(batches: Sequence[pa.RecordBatch]) -> pa.RecordBatch:
    """Concatenate current-version batches with the same ``obs_dim`` and ``reward_terms``.

    The result keeps only the layout metadata (schema name, version, obs_dim, reward_terms): rows may
    come from many collectors and sequence numbers, so it has no single :class:`BatchHeader` and is
    meant for :func:`to_numpy`, not for :func:`encode`. Shapes: sum of the inputs' rows.
    """
    if not batches:
        raise SchemaError("transition batch: concat needs at least one batch")
    layout_keys = (KEY_SCHEMA, KEY_VERSION, KEY_OBS_DIM, KEY_REWARD_TERMS)
    first = batches[0].schema.metadata or {}
    version, obs_dim, n_terms = _layout_from_metadata(first)
    if version != CURRENT_VERSION:
        raise SchemaError(f"transition batch: concat needs version {CURRENT_VERSION} batches, got {version}")
    layout = {key: first[key] for key in layout_keys}
    base = _base_schema(version, obs_dim, n_terms)
    stripped = []
    for i, batch in enumerate(batches):
        metadata = batch.schema.metadata or {}
        _layout_from_metadata(metadata)
        if any(metadata.get(key) != value for key, value in layout.items()):
            raise SchemaError(f"transition batch: concat batch {i} has a different obs_dim or reward_terms")
        _check_layout(batch.schema, version, obs_dim, n_terms)
        stripped.append(pa.RecordBatch.from_arrays(batch.select(list(FIELD_NAMES)).columns, schema=base))
    return pa.concat_batches(stripped).replace_schema_metadata(layout)
