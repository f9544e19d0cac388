"""Warnings that a stage would otherwise repeat: the fit simulates one span hundreds of times,
the error budget's twins reconstruct the session's own record again and again."""

from __future__ import annotations

import logging

_SEEN: set = set()


def warn_once(logger: logging.Logger, key: tuple, message: str, *args, level: int = logging.WARNING) -> None:
    """logger.log(level, message, *args) the first time ``key`` is seen in this process."""
    if key not in _SEEN:
        _SEEN.add(key)
        logger.log(level, message, *args)
