"""Helpers shared by the record modules (private): id pattern, strict JSON in and out."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

from schemas.errors import SchemaError

#: ``run_id`` / ``collector_id`` / checkpoint variants become Zenoh key-expression chunks and directory
#: names, so they are restricted to characters safe in both (no ``/ * $ ? #``, no whitespace), 1..128.
ID_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.:+@=-]{0,127}")

_MAX_DEPTH = 64


def is_int(value: object) -> bool:
    """True for Python ints that are not bools."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: object) -> bool:
    """True for ints (not bools) and floats."""
    return is_int(value) or isinstance(value, float)


def is_finite_number(value: object) -> bool:
    """True for ints (not bools) and floats that convert to a finite float."""
    if not is_number(value):
        return False
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except OverflowError:  # an int beyond the float range
        return False


def check_id(value: object, name: str, where: str) -> None:
    """SchemaError unless ``value`` is a str matching :data:`ID_PATTERN`."""
    if not isinstance(value, str) or not ID_PATTERN.fullmatch(value):
        raise SchemaError(f"{where}: {name} {value!r} must match {ID_PATTERN.pattern}")


def json_safe(value: object, where: str, depth: int = 0) -> Any:
    """Deep copy of ``value`` as plain JSON types (dict with str keys, list, str, int, float, bool, None).

    Tuples become lists. Non-finite floats, non-str keys, nesting deeper than 64 and any other type
    raise SchemaError naming the path (``where``).
    """
    if depth > _MAX_DEPTH:
        raise SchemaError(f"{where}: nested deeper than {_MAX_DEPTH}")
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise SchemaError(f"{where}: non-finite number {value!r}")
        return float(value)
    if isinstance(value, list | tuple):
        return [json_safe(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise SchemaError(f"{where}: key {k!r} is not a str")
            out[k] = json_safe(v, f"{where}.{k}", depth + 1)
        return out
    raise SchemaError(f"{where}: {type(value).__name__} is not JSON-safe")


def dumps(obj: Any, indent: int | None = None) -> str:
    """Deterministic JSON text: sorted keys, no NaN/Infinity, UTF-8 kept as is."""
    separators = (",", ":") if indent is None else (",", ": ")
    return json.dumps(
        obj, sort_keys=True, separators=separators, allow_nan=False, ensure_ascii=False, indent=indent
    )


class _JsonReject(Exception):
    pass


def _reject_constant(name: str) -> None:
    raise _JsonReject(f"non-finite number {name}")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _JsonReject(f"duplicate key {key!r}")
        out[key] = value
    return out


def loads_strict(text: object, what: str) -> Any:
    """``json.loads`` that rejects NaN/Infinity and duplicate keys; any failure is a SchemaError
    whose message starts with ``what``. Accepts str or UTF-8 bytes / bytearray / memoryview."""
    if isinstance(text, memoryview | bytearray):
        text = bytes(text)
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SchemaError(f"{what}: not utf-8 ({exc.reason} at byte {exc.start})") from None
    if not isinstance(text, str):
        raise SchemaError(f"{what}: expected str or bytes, got {type(text).__name__}")
    try:
        return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_no_duplicates)
    except _JsonReject as exc:
        raise SchemaError(f"{what}: {exc} in JSON") from None
    except (ValueError, RecursionError) as exc:
        raise SchemaError(f"{what}: not valid JSON ({str(exc)[:120]})") from None
