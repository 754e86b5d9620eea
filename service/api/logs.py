"""Tokens out of the access log: ``GET /?token=...`` must not write the token to it.

uvicorn's access logger gets the request line (path and query string) as an argument; a filter
on that logger replaces every ``token=`` value of it with ``[redacted]`` before a handler
formats it. Installed by the app factory and again at startup (after uvicorn configured its
loggers); installing twice adds one filter.
"""

from __future__ import annotations

import logging
import re

ACCESS_LOGGER = "uvicorn.access"
_TOKEN = re.compile(r"((?:^|[?&;])(?:access_)?token=)[^&;\s\"]*", re.I)


def redact(text: str) -> str:
    """``text`` with the value of every ``token=`` query parameter replaced."""
    return _TOKEN.sub(r"\1[redacted]", text)


class RedactTokens(logging.Filter):
    """Rewrites a record's message and string arguments through :func:`redact`."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str) and "token=" in record.msg.lower():
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(
                redact(a) if isinstance(a, str) and "token=" in a.lower() else a
                for a in record.args
            )
        return True


def redact_access_log() -> None:
    """Put :class:`RedactTokens` on uvicorn's access logger (once)."""
    logger = logging.getLogger(ACCESS_LOGGER)
    if not any(isinstance(f, RedactTokens) for f in logger.filters):
        logger.addFilter(RedactTokens())
