"""The camera period when session.toml does not state frame_interval_s: from the cameras' timestamps.

The contract's frame_interval_s is "used when a camera has no timestamps.csv", and the angles'
grid is k * frame_interval_s. A session whose cameras all carry timestamps may leave the key out;
the 0.03 s default then set the grid of a 120 fps record to one row in four (sweep 5: 134 rows
for 481 frames, 5.6 % of the frames estimated).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

log = logging.getLogger(__name__)

DISAGREE = 0.2  # a stated interval this far (relative) from the timestamps' period is named in a warning


def timestamps_period(path: Path) -> float | None:
    """Period (s) per frame counter of a timestamps.csv: the slope of t_s over the counter, fitted to the
    stamps within half a period of the median period's line (a dropped frame or a wild stamp does not
    move it, and stamps rounded to a few digits do not bias it: their median step made the grid creep
    by 50 us over 150 frames, sweep 6); None when it cannot tell (the frames stage reports a broken file)."""
    try:
        ts = pd.read_csv(path, skipinitialspace=True)
        ts.columns = [str(c).strip() for c in ts.columns]
        frame, t = ts["frame"].to_numpy(float), ts["t_s"].to_numpy(float)
    except (OSError, ValueError, KeyError):
        return None
    step = np.diff(frame)
    ok = (step > 0) & np.isfinite(step) & np.isfinite(np.diff(t))
    period = np.diff(t)[ok] / step[ok]
    if not period.size or np.median(period) <= 0:
        return None
    rough = float(np.median(period))
    good = np.isfinite(frame) & np.isfinite(t)
    frame, t = frame[good], t[good]
    offset = t - rough * frame
    near = np.abs(offset - np.median(offset)) < 0.5 * rough
    return float(np.polyfit(frame[near], t[near], 1)[0]) if np.unique(frame[near]).size >= 2 else rough


def frame_interval(stated: float | None, default: float, timestamps: list[Path | None], toml_path: Path) -> float:
    """frame_interval_s: as stated; else the shortest camera period the timestamps show; else default."""
    periods = [p for p in (timestamps_period(path) for path in timestamps if path is not None) if p is not None]
    if stated is None:
        if not periods:
            return default
        log.info("%s: [session] frame_interval_s not stated: %.6g s from the cameras' timestamps", toml_path,
                 min(periods))
        return min(periods)
    off = [p for p in periods if abs(p - stated) > DISAGREE * stated]
    if off:
        log.warning("%s: [session] frame_interval_s = %g s, but the timestamps show a period of %.6g s: the angles' "
                    "grid follows frame_interval_s", toml_path, stated, off[0])
    return stated
