"""loco record formats: versioned encode/decode with validation (see ``schemas/README.md``).

* :mod:`schemas.transition`: transition batches (Arrow IPC stream bytes), ``loco.TransitionBatch`` v2.
* :mod:`schemas.events`: episode and lifecycle events (JSON), ``loco.Event`` v1.
* :mod:`schemas.manifest`: run and checkpoint manifests (JSON), ``loco.RunManifest`` v1,
  ``loco.CheckpointManifest`` v1.

Every decoder raises :class:`SchemaError` (a ``ValueError``) and nothing else on bad input.
"""

from schemas._common import ID_PATTERN
from schemas.errors import SchemaError
from schemas.events import (
    EPISODE_END_REASONS,
    EVENT_KINDS,
    EVENT_SCHEMA,
    EVENT_VERSION,
    START_KEYS,
    Event,
    RunLayout,
    StartInfo,
    decode_event,
    encode_event,
)
from schemas.manifest import (
    CHECKPOINT_MANIFEST_SCHEMA,
    CHECKPOINT_MANIFEST_VERSION,
    RUN_MANIFEST_SCHEMA,
    RUN_MANIFEST_VERSION,
    CheckpointManifest,
    CollectorAccount,
    RunManifest,
)
from schemas.transition import (
    CURRENT_VERSION,
    FIELD_NAMES,
    FIELDS,
    FIELDS_BY_NAME,
    SCHEMA_NAME,
    SUPPORTED_VERSIONS,
    BatchHeader,
    Field,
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

__all__ = [
    "CHECKPOINT_MANIFEST_SCHEMA",
    "CHECKPOINT_MANIFEST_VERSION",
    "CURRENT_VERSION",
    "EPISODE_END_REASONS",
    "EVENT_KINDS",
    "EVENT_SCHEMA",
    "EVENT_VERSION",
    "FIELDS",
    "FIELDS_BY_NAME",
    "FIELD_NAMES",
    "ID_PATTERN",
    "RUN_MANIFEST_SCHEMA",
    "RUN_MANIFEST_VERSION",
    "SCHEMA_NAME",
    "START_KEYS",
    "SUPPORTED_VERSIONS",
    "BatchHeader",
    "CheckpointManifest",
    "CollectorAccount",
    "Event",
    "Field",
    "RunLayout",
    "RunManifest",
    "SchemaError",
    "StartInfo",
    "allocate_columns",
    "arrow_schema",
    "build_batch",
    "concat",
    "decode",
    "decode_event",
    "encode",
    "encode_columns",
    "encode_event",
    "field_width",
    "fields_for_version",
    "header_of",
    "to_numpy",
]
