"""Refresh ``pipeline/archive/foxglove_schemas/foxglove.*.json`` from the published Foxglove schemas.

The JSON schemas that ``loco export --format foxglove`` embeds for its ``foxglove.*`` channels are derived
from the message descriptors of Foxglove's own published package ``foxglove-schemas-protobuf`` (the
``interop`` / ``test`` extras install it), so the copies in this repository are the published types and
nothing else: ``python -m pipeline.archive.foxglove_refresh`` rewrites them, and
``tests/pipeline/test_interop.py`` derives them again from the installed package and compares.

The JSON form is Foxglove's JSON encoding of those types: a ``Timestamp`` / ``Duration`` is
``{"sec", "nsec"}``, ``bytes`` a base64 string, an enum its integer value, a repeated field an array.
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["FOXGLOVE_TYPES", "is_repeated", "json_schema", "main", "schema_dir"]

FOXGLOVE_TYPES: tuple[str, ...] = ("FrameTransforms", "PoseInFrame", "JointStates", "SceneUpdate")
"""The published types the export writes (``foxglove.<name>``)."""

_SCALARS: dict[str, dict[str, Any]] = {
    "double": {"type": "number"}, "float": {"type": "number"},
    "int32": {"type": "integer"}, "int64": {"type": "integer"}, "sint32": {"type": "integer"},
    "sint64": {"type": "integer"}, "sfixed32": {"type": "integer"}, "sfixed64": {"type": "integer"},
    "uint32": {"type": "integer", "minimum": 0}, "uint64": {"type": "integer", "minimum": 0},
    "fixed32": {"type": "integer", "minimum": 0}, "fixed64": {"type": "integer", "minimum": 0},
    "bool": {"type": "boolean"}, "string": {"type": "string"},
    "bytes": {"type": "string", "contentEncoding": "base64"},
}
_TIME = {
    "google.protobuf.Timestamp": {"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}},
    "google.protobuf.Duration": {"type": "object", "title": "duration", "properties": {
        "sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}},
}


def schema_dir() -> Path:
    """Where the shipped schema copies live (``pipeline/archive/foxglove_schemas``)."""
    return Path(__file__).resolve().parent / "foxglove_schemas"


def _scalar_name(field: Any) -> str:
    from google.protobuf.descriptor import FieldDescriptor

    names = {v: k[len("TYPE_"):].lower() for k, v in vars(FieldDescriptor).items()
             if k.startswith("TYPE_") and isinstance(v, int)}
    return names[field.type]


def is_repeated(field: Any) -> bool:
    """Whether a protobuf field descriptor is repeated (``is_repeated`` in protobuf >= 6, ``label`` before)."""
    flag = getattr(field, "is_repeated", None)
    return bool(flag) if flag is not None else field.label == field.LABEL_REPEATED


def _message(descriptor: Any) -> dict[str, Any]:
    properties: dict[str, Any] = {}
    for field in descriptor.fields:
        if field.message_type is not None:
            name = field.message_type.full_name
            item = dict(_TIME[name]) if name in _TIME else _message(field.message_type)
        elif field.enum_type is not None:
            item = {"title": field.enum_type.full_name,
                    "oneOf": [{"title": v.name, "const": v.number} for v in field.enum_type.values]}
        else:
            item = dict(_SCALARS[_scalar_name(field)])
        properties[field.name] = {"type": "array", "items": item} if is_repeated(field) else item
    return {"title": descriptor.full_name, "type": "object", "properties": properties}


def json_schema(name: str) -> dict[str, Any]:
    """The JSON schema of published type ``foxglove.<name>``, from the installed ``foxglove-schemas-protobuf``.

    Raises ImportError (with the command to install it) when that package is absent."""
    try:
        module = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
        from importlib.metadata import version
    except ImportError as exc:
        raise ImportError("foxglove-schemas-protobuf is not installed: pip install -e '.[interop]'") from exc
    schema = _message(getattr(module, name).DESCRIPTOR)
    schema["$comment"] = f"derived from foxglove-schemas-protobuf {version('foxglove-schemas-protobuf')}"
    return schema


def main(argv: list[str] | None = None) -> int:
    """Rewrite the shipped ``foxglove.*.json`` copies from the installed package; prints what it wrote."""
    del argv
    for name in FOXGLOVE_TYPES:
        path = schema_dir() / f"foxglove.{name}.json"
        path.write_text(json.dumps(json_schema(name), indent=2) + "\n")
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
