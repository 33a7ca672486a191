"""The single error type raised by every decoder and validator in :mod:`schemas`."""

from __future__ import annotations

__all__ = ["SchemaError"]


class SchemaError(ValueError):
    """A record (bytes, JSON text or in-memory value) does not match its schema.

    The message is one line that says which record and what was wrong, e.g.
    ``"transition batch: column 'obs' has width 40, header says obs_dim 42"``.
    Subclassing :class:`ValueError` lets callers that only know the builtin catch it too.
    """

    def __init__(self, message: str) -> None:
        # Keep messages to one line whatever the caller passes (embedded repr() of bad input, ...).
        super().__init__(" ".join(str(message).split()))
