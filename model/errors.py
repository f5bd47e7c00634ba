"""The one exception type for errors a user can fix.

Every layer raises :class:`RigError` for bad input (a file, a field, a value);
the CLI turns it into one red line and a non-zero exit code, never a traceback.
It lives in ``model`` because that is the bottom of the import order.
"""
from __future__ import annotations

__all__ = ["RigError"]


class RigError(Exception):
    """A problem with the user's input: names the file, the field and what is wrong."""

    def __init__(self, reason: str, *, path: object = None, field: str | None = None):
        self.reason = reason
        self.path = None if path is None else str(path)
        self.field = field
        where = ": ".join(p for p in (self.path, self.field) if p)
        super().__init__(f"{where}: {reason}" if where else reason)
