"""Warnings that a stage would otherwise repeat or misattribute: the fit simulates one span hundreds of
times, the error budget's twins reconstruct the session's own record again and again."""

from __future__ import annotations

import logging
from contextlib import contextmanager

_SEEN: set = set()


def warn_once(logger: logging.Logger, key: tuple, message: str, *args, level: int = logging.WARNING) -> None:
    """logger.log(level, message, *args) the first time ``key`` is seen in this process."""
    if key not in _SEEN:
        _SEEN.add(key)
        logger.log(level, message, *args)


class _Demoted(logging.Filter):
    """Records of a re-run: warnings become INFO, every message is named by ``prefix``."""

    def __init__(self, prefix: str):
        super().__init__()
        self.prefix = prefix

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno == logging.WARNING:
            record.levelno, record.levelname = logging.INFO, "INFO"
        record.msg = f"{self.prefix}{record.msg}"
        return True


@contextmanager
def demoted(prefix: str, logger_names: tuple[str, ...]):
    """Inside: the named loggers' warnings are logged at INFO, prefixed. For stages that re-run others on
    inputs of their own making (the error budget's twins): what such a run warns of is not the session's,
    or was said already when the session's own stage ran, and read as the session's it misleads."""
    loggers = [logging.getLogger(name) for name in logger_names]
    rename = _Demoted(prefix)
    for logger in loggers:
        logger.addFilter(rename)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(rename)
