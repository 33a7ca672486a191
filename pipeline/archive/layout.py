"""How a loco run looks inside MCAP: topics, encodings, schema records, file names, quarantine envelope.

Channels of a segment (registered lazily, the first time a segment sees a message on them):

=============================== ================ ======================= ===============================
topic                           message encoding schema (name, encoding) message ``sequence``
=============================== ================ ======================= ===============================
``loco/<run>/tx/<collector>``   ``arrow.ipc``    ``loco.TransitionBatch``  batch ``seq`` (mod 2**32)
                                                 ``arrow.ipc`` (*)
``loco/<run>/ev/<collector>``   ``json``         ``loco.Event``          per-channel counter
                                                 ``jsonschema``
``loco/<run>/quarantine``       ``loco.quarantine`` none (schema id 0)   per-channel counter
=============================== ================ ======================= ===============================

(*) the schema data of ``loco.TransitionBatch`` is a short JSON description of the columns
(:func:`transition_schema_data`): each message is a self-describing Arrow IPC stream whose widths
(``obs_dim``, reward terms) live in its own schema metadata, so no single Arrow schema fits a run.

``log_time`` is the recorder's receive time (ns since the Unix epoch), ``publish_time`` the batch's
``created_unix_ns`` (events and quarantine: the receive time).

Quarantine messages hold raw bytes that failed validation in a small envelope
(:func:`encode_quarantine`): ``u32 little-endian n`` + ``n`` bytes of UTF-8 JSON
``{"reason": str, "size": int, "source_key": str}`` + the raw payload, unchanged.

Every segment also carries a metadata record ``loco.run`` (:data:`RUN_METADATA`) and attachments
(the Go1 MJCF ``go1.xml``; ``checkpoint_manifest.json`` when a policy checkpoint is known).
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from schemas import EVENT_KINDS, EVENT_SCHEMA, EVENT_VERSION, FIELDS, ID_PATTERN, SCHEMA_NAME
from schemas.transition import CURRENT_VERSION

__all__ = [
    "ATTACHMENT_CHECKPOINT",
    "ATTACHMENT_MJCF",
    "EVENT_ENCODING",
    "EVENT_SCHEMA_ENCODING",
    "QUARANTINE_ENCODING",
    "RUN_CREATED_KEY",
    "RUN_METADATA",
    "TX_ENCODING",
    "TX_SCHEMA_ENCODING",
    "QuarantinedMessage",
    "TopicInfo",
    "decode_quarantine",
    "encode_quarantine",
    "event_schema_data",
    "event_topic",
    "is_segment_file",
    "parse_segment_name",
    "parse_topic",
    "quarantine_topic",
    "segment_name",
    "transition_schema_data",
    "tx_topic",
]

TX_ENCODING = "arrow.ipc"
TX_SCHEMA_ENCODING = "arrow.ipc"
EVENT_ENCODING = "json"
EVENT_SCHEMA_ENCODING = "jsonschema"
QUARANTINE_ENCODING = "loco.quarantine"
RUN_METADATA = "loco.run"
ATTACHMENT_MJCF = "go1.xml"
ATTACHMENT_CHECKPOINT = "checkpoint_manifest.json"
RUN_CREATED_KEY = "run_created_unix_ns"
"""Key of the run's ``created_unix_ns`` beside the recorder's config in the ``loco.run`` metadata's
``config`` (written since issue 23; ``loco reindex`` rebuilds a lost manifest's header from it)."""

_SEGMENT_RE = re.compile(r"^(?P<run>.+)-(?P<index>[0-9]{4,})\.mcap$")
_TOPIC_RE = re.compile(r"^loco/(?P<run>[^/]+)/(?:(?P<kind>tx|ev)/(?P<collector>[^/]+)|(?P<q>quarantine))$")
_ENVELOPE_LEN = struct.Struct("<I")


def tx_topic(run_id: str, collector_id: str) -> str:
    """Topic of ``collector_id``'s transition batches."""
    return f"loco/{run_id}/tx/{collector_id}"


def event_topic(run_id: str, collector_id: str) -> str:
    """Topic of ``collector_id``'s events."""
    return f"loco/{run_id}/ev/{collector_id}"


def quarantine_topic(run_id: str) -> str:
    """Topic of the quarantine channel."""
    return f"loco/{run_id}/quarantine"


@dataclass(frozen=True)
class TopicInfo:
    """A parsed loco topic: ``kind`` is ``"tx"``, ``"ev"`` or ``"quarantine"``; ``collector_id`` is
    ``None`` for quarantine."""

    kind: Literal["tx", "ev", "quarantine"]
    run_id: str
    collector_id: str | None


def parse_topic(topic: str) -> TopicInfo | None:
    """Parse a loco topic (or a Zenoh key of the same shape); ``None`` for anything else."""
    match = _TOPIC_RE.match(topic)
    if match is None:
        return None
    if match["q"]:
        return TopicInfo("quarantine", match["run"], None)
    return TopicInfo(match["kind"], match["run"], match["collector"])  # type: ignore[arg-type]


def segment_name(run_id: str, index: int) -> str:
    """File name of segment ``index`` of ``run_id``: ``<run_id>-<NNNN>.mcap``."""
    return f"{run_id}-{index:04d}.mcap"


def parse_segment_name(name: str) -> tuple[str, int] | None:
    """``(run_id, index)`` of a segment file name, ``None`` if it does not look like one."""
    match = _SEGMENT_RE.match(name)
    if match is None or not ID_PATTERN.fullmatch(match["run"]):
        return None
    return match["run"], int(match["index"])


def transition_schema_data() -> bytes:
    """Schema data of ``loco.TransitionBatch``: a JSON description of the Arrow IPC payload."""
    doc = {
        "schema": SCHEMA_NAME,
        "version": CURRENT_VERSION,
        "format": "Arrow IPC stream with one record batch; BatchHeader in the schema metadata (loco.* keys)",
        "fields": [
            {"name": f.name, "dtype": f.dtype, "width": f.width, "unit": f.unit, "since": f.since} for f in FIELDS
        ],
    }
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


def event_schema_data() -> bytes:
    """Schema data of ``loco.Event``: a JSON Schema of the event object (see :mod:`schemas.events`)."""
    doc = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": EVENT_SCHEMA,
        "type": "object",
        "required": ["schema", "version", "run_id", "collector_id", "kind", "time_unix_ns", "data"],
        "additionalProperties": False,
        "properties": {
            "schema": {"const": EVENT_SCHEMA},
            "version": {"const": EVENT_VERSION},
            "run_id": {"type": "string"},
            "collector_id": {"type": "string"},
            "kind": {"enum": sorted(EVENT_KINDS)},
            "time_unix_ns": {"type": "integer", "minimum": 0},
            "data": {"type": "object"},
        },
    }
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


@dataclass(frozen=True)
class QuarantinedMessage:
    """A payload that failed validation, as stored on the quarantine channel.

    Attributes:
        source_key: where it came from (Zenoh key, e.g. ``loco/<run>/tx/<collector>``).
        reason: one-line reason it was rejected (usually a :class:`schemas.SchemaError` message).
        payload: the raw bytes, unchanged.
        log_time_ns: receive time (filled in by the reader; 0 when built by hand).
    """

    source_key: str
    reason: str
    payload: bytes
    log_time_ns: int = 0

    @property
    def collector_id(self) -> str | None:
        """The collector named by ``source_key``, if it is a loco topic."""
        info = parse_topic(self.source_key)
        return info.collector_id if info else None


def encode_quarantine(source_key: str, reason: str, payload: bytes) -> bytes:
    """Envelope bytes of a quarantined payload (see the module docstring)."""
    head = json.dumps(
        {"source_key": str(source_key), "reason": " ".join(str(reason).split()), "size": len(payload)},
        sort_keys=True,
        separators=(",", ":"),
    ).encode()
    return _ENVELOPE_LEN.pack(len(head)) + head + bytes(payload)


def decode_quarantine(data: bytes | memoryview, log_time_ns: int = 0) -> QuarantinedMessage:
    """Inverse of :func:`encode_quarantine`; ``ValueError`` on a malformed envelope."""
    view = memoryview(data)
    if len(view) < _ENVELOPE_LEN.size:
        raise ValueError("quarantine envelope: too short")
    (n,) = _ENVELOPE_LEN.unpack_from(view, 0)
    end = _ENVELOPE_LEN.size + n
    if end > len(view):
        raise ValueError("quarantine envelope: header runs past the message")
    head = json.loads(bytes(view[_ENVELOPE_LEN.size : end]).decode("utf-8"))
    if not isinstance(head, dict) or not isinstance(head.get("source_key"), str):
        raise ValueError("quarantine envelope: bad header")
    payload = bytes(view[end:])
    if head.get("size") != len(payload):
        raise ValueError("quarantine envelope: payload size does not match its header")
    return QuarantinedMessage(head["source_key"], str(head.get("reason", "")), payload, log_time_ns)


def is_segment_file(path: Path) -> bool:
    """True if ``path`` is named like a segment (``<run_id>-<NNNN>.mcap``)."""
    return parse_segment_name(path.name) is not None
