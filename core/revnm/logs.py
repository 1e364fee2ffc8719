"""structlog set-up shared by the programs: one JSON object per line on stderr.

Levels: ``debug`` adds per-datagram detail (drops, periodic counters; never for a fuzzing
run), ``info`` the life cycle (listening / ready, supervisor transitions, link and fault
windows), ``warning`` what an engineer must look at, ``error`` what stopped something.
Nothing on a real-time path logs at info or above unless something changed. Keys are never
logged, only their files' paths.

structlog (which imports asyncio) is imported when :func:`configure_logging` is called, not
when this module is: importing the core stays free of I/O machinery.
"""

from __future__ import annotations

import logging
import sys
from typing import Any, Final, TextIO

__all__ = ["LOG_LEVELS", "configure_logging"]

LOG_LEVELS: Final = ("debug", "info", "warning", "error")


def configure_logging(level: str = "info", stream: TextIO | None = None, *, app: str) -> Any:
    """Configure structlog for JSON lines on `stream` (default stderr); return a logger
    bound to ``app=<app>`` (e.g. ``revnm-daemon``). `level` is one of :data:`LOG_LEVELS`.

    Each line carries ``event``, ``level``, ``timestamp`` (ISO 8601, UTC) and the event's keys.
    Loggers created before this call (module-level ``structlog.get_logger()``) follow it.
    """
    import structlog  # noqa: PLC0415 (see the module docstring)

    if level not in LOG_LEVELS:
        raise ValueError(f"log level must be one of {', '.join(LOG_LEVELS)}; got {level!r}")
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
        logger_factory=structlog.WriteLoggerFactory(file=stream or sys.stderr),
        cache_logger_on_first_use=True,
    )
    return structlog.get_logger(app).bind(app=app)
