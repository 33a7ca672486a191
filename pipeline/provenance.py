"""Provenance helpers shared by every room: git revision, sha256 of files and bytes, JSON conversion.

One copy of each, imported by the recorder, the checkpoint store, the PPO checkpoint and the report.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import subprocess
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent


def package_path(package: str, *parts: str) -> Path:
    """A data file or folder shipped inside ``package`` (``[tool.setuptools.package-data]``), as a path.

    Found with :mod:`importlib.resources`, so it is the same from a checkout and from an installed
    wheel. Packages installed as zip archives are not supported (a clear error, not a wrong path).
    """
    import importlib.resources

    ref = importlib.resources.files(package).joinpath(*parts)
    if not isinstance(ref, Path):
        raise RuntimeError(f"package data {package}/{'/'.join(parts)} is not on the file system ({ref!r})")
    return ref


def sha256_bytes(data: bytes | bytearray | memoryview) -> str:
    """Lowercase hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path | str) -> str:
    """Lowercase hex sha256 of a file's bytes, read in 1 MiB pieces."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@functools.lru_cache(maxsize=4)
def git_rev(*, short: bool = False, mark_dirty: bool = False) -> str:
    """Git revision of the checkout holding this package (``"unknown"`` outside git, e.g. from a wheel).

    Args:
        short: the abbreviated hash (``git rev-parse --short``).
        mark_dirty: append ``"+dirty"`` when tracked files are modified.
    """
    cmd = ["git", "rev-parse", *(["--short"] if short else []), "HEAD"]
    try:
        out = subprocess.run(cmd, cwd=_HERE, capture_output=True, text=True, timeout=5, check=False)
        if out.returncode != 0 or not out.stdout.strip():
            return "unknown"
        rev = out.stdout.strip()
        if mark_dirty:
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=_HERE, capture_output=True, text=True, timeout=5, check=False,
            ).stdout.strip()
            rev += "+dirty" if dirty else ""
        return rev
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def to_jsonable(obj: Any) -> Any:
    """Dataclasses, dicts, lists, tuples and paths as plain JSON types (dicts, lists, str, numbers)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj
