"""The daemon's errors as Python exceptions.

Every error the daemon answers is a problem document (RFC 9457, proto/DAEMON.md "Error
codes"): ``{"type", "title", "status", "detail", "code", "instance"}``. The client raises it as
a :class:`ShearcellError` subclass chosen by ``code``, carrying the code, the HTTP status and
the detail (for a bad argument the detail begins with the key path, e.g.
``scene.grains.bogus: unknown key``). Transport failures (no daemon, a dropped connection, a
reply that is not the protocol's) are :class:`ConnectionFailed` and :class:`ProtocolError`,
with ``status`` None.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional


class ShearcellError(Exception):
    """An error answered by shearcelld (or met on the way to it).

    Attributes:
        code: the stable error code (``INVALID_ARGUMENT``, ``UNAUTHENTICATED``, ``NOT_FOUND``,
            ...), or ``None`` for transport errors.
        status: the HTTP status (400, 401, 404, ...); ``None`` for transport errors.
        message: the problem's ``detail``: what went wrong, beginning with the key path for a
            bad argument.
        problem: the whole problem document (a dict), empty when there was none.
        retry_after: seconds from ``Retry-After`` (503 ``UNAVAILABLE``), else ``None``.
    """

    code: Optional[str] = None

    def __init__(self, message: str, *, code: Optional[str] = None,
                 status: Optional[int] = None, problem: Optional[Mapping[str, Any]] = None,
                 retry_after: Optional[float] = None):
        super().__init__(message)
        if code is not None:
            self.code = code
        self.status = status
        self.message = message
        self.problem = dict(problem or {})
        self.retry_after = retry_after

    @property
    def detail(self) -> str:
        """The problem's detail (the same as ``message``)."""
        return self.message

    def __str__(self) -> str:
        if self.status is not None:
            return f"{self.code} ({self.status}): {self.message}"
        return self.message


class InvalidArgument(ShearcellError):
    """400 INVALID_ARGUMENT: a malformed request, scene, patch, label or selector."""
    code = "INVALID_ARGUMENT"


class Unauthenticated(ShearcellError):
    """401 UNAUTHENTICATED: the token is missing or wrong."""
    code = "UNAUTHENTICATED"


class PermissionDenied(ShearcellError):
    """403 PERMISSION_DENIED: the token's scope does not cover the request."""
    code = "PERMISSION_DENIED"


class NotFound(ShearcellError):
    """404 NOT_FOUND: no such run, or no such data yet."""
    code = "NOT_FOUND"


class Conflict(ShearcellError):
    """409 CONFLICT: the run's state does not allow the request."""
    code = "CONFLICT"


class PreconditionFailed(ShearcellError):
    """412 PRECONDITION_FAILED: If-Match named another generation."""
    code = "PRECONDITION_FAILED"


class PayloadTooLarge(ShearcellError):
    """413 PAYLOAD_TOO_LARGE: body, message or scene over the daemon's limits."""
    code = "PAYLOAD_TOO_LARGE"


class UnsupportedVersion(ShearcellError):
    """400 UNSUPPORTED_VERSION: another protocol major version or format version."""
    code = "UNSUPPORTED_VERSION"


class Unavailable(ShearcellError):
    """503 UNAVAILABLE: starting, stopping, the queue is full, or the disk is full."""
    code = "UNAVAILABLE"


class Internal(ShearcellError):
    """500 INTERNAL: a bug or an I/O error of the daemon."""
    code = "INTERNAL"


class ConnectionFailed(ShearcellError):
    """The daemon could not be reached, or the connection broke (no HTTP status)."""


class ProtocolError(ShearcellError):
    """The daemon's reply is not what the protocol says (no problem document)."""


ERRORS_BY_CODE = {cls.code: cls for cls in (
    InvalidArgument, Unauthenticated, PermissionDenied, NotFound, Conflict, PreconditionFailed,
    PayloadTooLarge, UnsupportedVersion, Unavailable, Internal)}

_CODE_BY_STATUS = {400: "INVALID_ARGUMENT", 401: "UNAUTHENTICATED", 403: "PERMISSION_DENIED",
                   404: "NOT_FOUND", 409: "CONFLICT", 412: "PRECONDITION_FAILED",
                   413: "PAYLOAD_TOO_LARGE", 503: "UNAVAILABLE", 500: "INTERNAL"}


def error_from_problem(problem: Any, status: Optional[int] = None,
                       retry_after: Optional[float] = None) -> ShearcellError:
    """The exception for a problem document (REST body or ZeroMQ ``error/v1`` body).

    ``status`` is the HTTP status when the document lacks one; a body that is not a problem
    document still gives an exception, by status."""
    if not isinstance(problem, Mapping):
        problem = {}
    status = problem.get("status", status)
    code = problem.get("code") or _CODE_BY_STATUS.get(status or 0)
    detail = problem.get("detail") or problem.get("title") or f"HTTP {status}"
    cls = ERRORS_BY_CODE.get(code, ShearcellError)
    return cls(str(detail), code=code, status=status, problem=problem, retry_after=retry_after)
