"""structlog set-up shared by the programs: one JSON object per line on stderr.

Levels: ``debug`` adds per-datagram detail (drops, periodic counters; never for a fuzzing
run), ``info`` the life cycle (listening / ready, supervisor transitions, link and fault
windows), ``warning`` what an engineer must look at, ``error`` what stopped something.
Nothing on a real-time path logs at info or above unless something changed. Keys are never
logged, only their files' paths.

structlog (which imports asyncio) is imported when :func:`configure_logging` is called, not
when this module is: importing the core stays free of I/O machinery.

A log line that cannot be written is lost, never raised: whoever reads stderr may go away (the
tool that started the process killed, the pipe to a log reader closed) and every write fails with
EPIPE. Raised, that error came out of whatever logged: a tick that logged a transition went
unanswered, and a stop that logged "stopped" never finished, so a daemon outlived its killed
tool. :func:`lost_lines` counts the lines lost so.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from typing import Any, Final, TextIO

__all__ = ["LOG_LEVELS", "configure_logging", "lost_lines"]

LOG_LEVELS: Final = ("debug", "info", "warning", "error")


class _LossyStream:
    """A text stream's ``write`` and ``flush``, with an OSError (EPIPE, EIO, ENOSPC) or a
    closed stream (ValueError) counted instead of raised (see the module docstring)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.lost = 0

    def write(self, text: str) -> int:
        try:
            return self.stream.write(text)
        except (OSError, ValueError):
            self.lost += 1
            return 0

    def flush(self) -> None:
        # (the line is counted by its write, or was buffered and is gone with it)
        with contextlib.suppress(OSError, ValueError):
            self.stream.flush()


_output: _LossyStream | None = None


def lost_lines() -> int:
    """Log lines lost since :func:`configure_logging` because the stream refused them."""
    return 0 if _output is None else _output.lost


def configure_logging(level: str = "info", stream: TextIO | None = None, *, app: str) -> Any:
    """Configure structlog for JSON lines on `stream` (default stderr); return a logger
    bound to ``app=<app>`` (e.g. ``revnm-daemon``). `level` is one of :data:`LOG_LEVELS`.

    Each line carries ``event``, ``level``, ``timestamp`` (ISO 8601, UTC) and the event's keys.
    Loggers created before this call (module-level ``structlog.get_logger()``) follow it.
    """
    import structlog  # noqa: PLC0415 (see the module docstring)

    if level not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}; got {level!r}")
    global _output  # noqa: PLW0603 (one log stream per process, as structlog's configuration)
    _output = _LossyStream(stream or sys.stderr)
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            structlog.processors.JSONRenderer(),
        ],
        # Filtering at the wrapper: a call below the level is a no-op method (cheap per tick).
        wrapper_class=structlog.make_filtering_bound_logger(
            logging.getLevelNamesMapping()[level.upper()]
        ),
        logger_factory=structlog.WriteLoggerFactory(file=_output),  # type: ignore[arg-type]
        cache_logger_on_first_use=True,
    )
    return structlog.get_logger(app).bind(app=app)
