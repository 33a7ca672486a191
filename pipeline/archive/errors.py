"""Errors of the archive layer. Messages are one line, made for a terminal."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import UserError

__all__ = ["ArchiveError", "ArchiveWriteError"]


class ArchiveError(UserError):
    """An archive (run directory or MCAP segment) cannot be read as asked: missing, not MCAP, truncated
    or corrupt in strict mode, inconsistent columns. Subclasses :class:`pipeline.errors.UserError`, so
    the ``loco`` commands print it as one line (exit 2)."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


class ArchiveWriteError(ArchiveError):
    """Writing a segment failed (``OSError``: disk full, I/O error, ...). The writer closed what it could
    and refuses further writes; every chunk flushed before the failure is intact on disk.

    Attributes:
        path: the segment being written.
        errno: the ``errno`` of the underlying ``OSError`` (``None`` if it had none).
    """

    def __init__(self, path: Path, cause: BaseException) -> None:
        self.path = Path(path)
        self.errno: int | None = getattr(cause, "errno", None)
        super().__init__(f"writing {self.path} failed: {cause}")
