"""Exceptions for user mistakes.  Each message says what is wrong and how to fix it;
the CLI prints it as one line (exit code 2) and the service maps it to a 4xx JSON."""

from __future__ import annotations


class AdagridError(ValueError):
    """A user mistake (bad input, bad option).  Never an internal fault."""


class SceneError(AdagridError):
    """Bad scene input, located in its file.

    ``str(err)`` is ``"FILE:LINE: ENTITY: what was wrong"``; the parts are kept
    as attributes for the service's JSON."""

    def __init__(self, message: str, *, path: str = "<scene>", line: int | None = None, entity: str | None = None):
        self.path = str(path)
        self.line = line
        self.entity = entity
        self.reason = message
        where = self.path if line is None else f"{self.path}:{line}"
        what = f"{entity}: {message}" if entity else message
        super().__init__(f"{where}: {what}")


class LimitError(AdagridError):
    """Input over a configured limit (primitives, file size, pixels, ...).

    ``limit`` names the setting, so the message can say which one to raise."""

    def __init__(self, message: str, *, limit: str):
        self.limit = limit
        super().__init__(message)


class ParamError(AdagridError):
    """A build parameter that is unknown, of the wrong type or out of range
    (core.accel.params).  ``param`` names it; None when the accel kind itself
    is unknown, so the service can name the field."""

    def __init__(self, message: str, *, param: str | None):
        self.param = param
        super().__init__(message)


class Cancelled(Exception):
    """Long work (an accel build) stopped because its caller said so.

    Neither a user mistake nor a fault, so deliberately not an AdagridError:
    the caller stops, stores nothing and fails nothing (a render cancelled
    mid-build stays ``cancelled``; a worker's job returns, not retried)."""


def stop_if(cancelled, during: str) -> None:
    """Raise Cancelled when ``cancelled`` (a callable taking nothing, or None)
    returns true.  Long work calls it between its phases, so a cancel is seen
    within the longest phase; ``during`` names the phase for the message."""
    if cancelled is not None and cancelled():
        raise Cancelled(f"cancelled during {during}")
