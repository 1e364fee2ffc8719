"""structlog set-up for the HIL process: one JSON object per line on stderr.

Levels: ``debug`` adds every dropped datagram (never use it for a fuzzing run), ``info`` the
life cycle (ready, fault windows, watchdog, operator bits, periodic stats), ``warning`` what
a bench engineer must look at. Nothing on the real-time path logs at info or above unless
something changed. The HMAC key is never logged (only the key file's path).
"""

from __future__ import annotations

import logging
import sys
from typing import Any, TextIO

import structlog

__all__ = ["configure_logging"]


def configure_logging(level: str = "info", stream: TextIO | None = None) -> Any:
    """Configure structlog for JSON lines on `stream` (stderr) and return the root logger."""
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
    return structlog.get_logger("revnm_hil").bind(app="revnm-hil")
