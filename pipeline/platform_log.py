"""The motion platform's log (contract: platform.csv) read and checked.

Columns: t_s, roll_deg, pitch_deg; optional yaw_deg, surge_m, sway_m, heave_m; others
ignored. Any sample rate, irregular samples. Rows with a garbled or non-finite value are
dropped with a warning naming the row; a log that is unusable raises a DataError.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import DataError

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("t_s", "roll_deg", "pitch_deg")
OPTIONAL_COLUMNS = ("yaw_deg", "surge_m", "sway_m", "heave_m")


@dataclass(frozen=True)
class PlatformLog:
    """Platform pose on the platform's own clock; all arrays (N,), strictly increasing t_s.

    Angles in radians (converted from the file's degrees), translations in metres.
    """

    t_s: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    surge: np.ndarray
    sway: np.ndarray
    heave: np.ndarray
    path: Path | None = None

    @property
    def translation(self) -> np.ndarray:
        """(N, 3) surge, sway, heave."""
        return np.stack([self.surge, self.sway, self.heave], axis=1)

    def covers(self, t_start: float, t_end: float) -> bool:
        return bool(self.t_s[0] <= t_start and self.t_s[-1] >= t_end)


def read_platform_log(path: str | Path) -> PlatformLog:
    """Read a platform log CSV; errors name the file and the column or row."""
    path = Path(path)
    try:
        frame = pd.read_csv(path, on_bad_lines="warn", skipinitialspace=True)
    except FileNotFoundError:
        raise DataError(f"{path}: platform log not found") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise DataError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    for col in REQUIRED_COLUMNS:
        if col not in frame.columns:
            raise DataError(f"{path}: missing column '{col}' (have: {', '.join(frame.columns)})")
    cols = [c for c in (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS) if c in frame.columns]
    values = frame[cols].apply(pd.to_numeric, errors="coerce")
    bad = ~np.isfinite(values.to_numpy(dtype=float)).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        log.warning("%s: %d garbled or non-finite rows dropped (first at data row %d)", path, rows.size, rows[0] + 1)
        values = values[~bad]
    values = values.sort_values("t_s").drop_duplicates("t_s")
    if len(values) < 4:
        raise DataError(f"{path}: fewer than 4 usable rows")
    if not frame["t_s"].is_monotonic_increasing:
        log.warning("%s: t_s not increasing; rows sorted by time", path)
    get = lambda c: values[c].to_numpy(float) if c in values else np.zeros(len(values))  # noqa: E731
    return PlatformLog(
        t_s=values["t_s"].to_numpy(float), roll=np.radians(get("roll_deg")), pitch=np.radians(get("pitch_deg")),
        yaw=np.unwrap(np.radians(get("yaw_deg"))), surge=get("surge_m"), sway=get("sway_m"),
        heave=get("heave_m"), path=path,
    )


def platform_time(t_camera, offset_s: float, drift_ppm: float):
    """Camera clock -> platform clock: t_platform = offset_s + (1 + drift_ppm 1e-6) t_camera."""
    return offset_s + (1.0 + drift_ppm * 1e-6) * np.asarray(t_camera, dtype=float)
