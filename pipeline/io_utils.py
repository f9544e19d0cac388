"""Atomic writes: a reader never sees a half-written result, a crash leaves the old one."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are shared like any file
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json_atomic(path: str | os.PathLike, data) -> None:
    """Write ``data`` as indented JSON; numpy arrays and scalars become lists and numbers.

    NaN is written as null so that every reader of the contract can parse the file.
    """
    text = json.dumps(_nan_to_none(data), indent=2, default=_json_default, allow_nan=False)
    write_text_atomic(path, text + "\n")


def _nan_to_none(obj):
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _nan_to_none(obj.tolist())
    if isinstance(obj, (float, np.floating)) and not np.isfinite(obj):
        return None
    return obj


FLOAT_DIGITS = 10  # significant digits of a CSV number: 1e-10 relative, below any measurement here
EXACT_ABOVE = 1e5  # ... except in a column reaching this magnitude: written to full (round-trip) precision


def write_csv_atomic(path: str | os.PathLike, frame) -> None:
    """Write a pandas DataFrame as CSV (no index), atomically.

    Numbers get FLOAT_DIGITS significant digits, except the columns whose magnitude reaches
    EXACT_ABOVE, which are written exactly (shortest round-trip form): a camera clock may count
    Unix time (t_s ~ 1.8e9 s), which ten digits round to whole seconds, and every stage reading
    tracks.csv then saw its frames a second apart, or at one time.
    """
    exact = {c: frame[c].map(_round_trip) for c in frame.columns
             if frame[c].dtype.kind == "f" and np.nanmax(np.abs(frame[c].to_numpy()), initial=0.0) >= EXACT_ABOVE}
    with atomic_path(path) as tmp:
        frame.assign(**exact).to_csv(tmp, index=False, float_format=f"%.{FLOAT_DIGITS}g")


def _round_trip(value: float) -> str:
    """The shortest text that reads back as exactly this float; empty for NaN (as to_csv writes it)."""
    return "" if np.isnan(value) else repr(float(value))
