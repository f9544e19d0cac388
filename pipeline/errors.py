"""Errors the pipeline reports to its users as one line, with a documented exit code.

Every problem with a user's input is raised as an :class:`InputError` subclass whose
message names the file, the key or the frame; the CLI prints ``error: <message>`` and
exits with the class's ``exit_code`` (see docs/cli.md). Anything else is a bug.
"""


class InputError(Exception):
    """Bad input: a one-line message naming the file, key or frame."""

    exit_code = 2


class SessionError(InputError):
    """session.toml is missing, unreadable, or has a missing/impossible key."""

    exit_code = 3


class DataError(InputError):
    """A data file (frames, platform log, calibration) cannot be used."""

    exit_code = 4


class StageError(InputError):
    """A stage cannot produce a result from valid inputs (e.g. too little excitation to align)."""

    exit_code = 5
