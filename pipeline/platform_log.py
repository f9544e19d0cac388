"""The motion platform's log (contract: platform.csv) read and checked.

Columns: t_s, roll_deg, pitch_deg; optional yaw_deg, surge_m, sway_m, heave_m; others
ignored. Any sample rate, irregular samples. An optional column left empty counts as absent
(its channel 0). Rows with a garbled or non-finite value are dropped with a warning naming
the row; a log that is unusable raises a DataError. A gap in the log (a step of more than
GAP_FACTOR median intervals) is reported and filled (:func:`filled_gaps`), and the fill is tried on
the measured log beside it (``LogGap.fill_error``, which the reconstruction and the fit judge); the
alignment leaves the video's samples inside it out (``PlatformLog.measured``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from pipeline.errors import DataError
from pipeline.log_once import warn_once

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("t_s", "roll_deg", "pitch_deg")
OPTIONAL_COLUMNS = ("yaw_deg", "surge_m", "sway_m", "heave_m")
SMOOTH_BELOW = 0.25  # a log sampled this many times faster than the camera is smoothed first ...
SMOOTH_SIGMA = 0.5  # ... with a Gaussian of this many frame intervals (PlatformLog.as_camera_sees_it)
CHANNELS = ("roll", "pitch", "yaw", "surge", "sway", "heave")
GAP_FACTOR = 5.0  # a step of more than this many median sample intervals is a gap in the log ...
GAP_FIT_S = 0.5  # ... filled by a cubic fitted to the log this long (at least the gap's length) on each side


class LogGap(NamedTuple):
    """A gap in the log (platform clock) and how far a fill of the same kind strays on the measured log
    beside it: rms error (6,) of each channel in rad / m, inf where no stretch beside it could be tried."""

    start: float
    end: float
    fill_error: tuple[float, ...]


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
    gaps: tuple[LogGap, ...] = ()  # the gaps filled (filled_gaps)

    @property
    def translation(self) -> np.ndarray:
        """(N, 3) surge, sway, heave."""
        return np.stack([self.surge, self.sway, self.heave], axis=1)

    def measured(self, t_platform) -> np.ndarray:
        """Bool (N,): platform-clock times inside the log and outside its filled gaps."""
        t = np.asarray(t_platform, dtype=float)
        inside = (t >= self.t_s[0]) & (t <= self.t_s[-1])
        for gap in self.gaps:
            inside &= (t <= gap.start) | (t >= gap.end)
        return inside

    def covers(self, t_start: float, t_end: float) -> bool:
        """Whether the log spans the platform-clock interval [t_start, t_end]."""
        return bool(self.t_s[0] <= t_start and self.t_s[-1] >= t_end)

    def pose_at(self, t_platform) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Linearly interpolated pose at platform-clock times (N,).

        Returns roll, pitch, yaw (N,) in rad and translation (N, 3) in m. Outside the log
        the end values are held; callers check coverage first (:func:`check_coverage`).
        """
        t = np.asarray(t_platform, dtype=float)
        at = lambda x: np.interp(t, self.t_s, x)  # noqa: E731
        translation = np.stack([at(self.surge), at(self.sway), at(self.heave)], axis=-1)
        return at(self.roll), at(self.pitch), at(self.yaw), translation

    def smoothed(self, sigma_s: float, dt_s: float | None = None) -> "PlatformLog":
        """This log Gaussian-smoothed (sigma_s, zero phase) on a uniform grid of step dt_s.

        The smoothing runs on a grid at the median sample interval; dt_s (default: that
        interval) may be coarser, for a decimated copy. Why smooth: linear interpolation
        between noisy samples has a noise variance lowest mid-interval and highest at the
        samples; a camera whose frame rate divides the log's rate always samples it at the
        same phase, which biases a time fit toward mid-interval. Smoothing over a few
        samples makes the noise stationary.
        """
        fine = self.median_interval_s()
        t = self.t_s[0] + fine * np.arange(int(np.floor((self.t_s[-1] - self.t_s[0]) / fine)) + 1)
        out = t if dt_s is None else np.arange(t[0], t[-1], dt_s)
        smooth = lambda x: np.interp(out, t, gaussian_filter1d(np.interp(t, self.t_s, x), sigma_s / fine,  # noqa: E731
                                                               mode="nearest"))
        # a filled gap's samples reach 3 sigma into the smoothed log on either side: so far the gap extends
        reach = 3.0 * sigma_s
        gaps = tuple(gap._replace(start=gap.start - reach, end=gap.end + reach) for gap in self.gaps)
        return PlatformLog(out, *(smooth(getattr(self, c)) for c in CHANNELS), path=self.path, gaps=gaps)

    def as_camera_sees_it(self, frame_interval_s: float) -> "PlatformLog":
        """This log smoothed (sigma SMOOTH_SIGMA frame intervals) when sampled more than 1 / SMOOTH_BELOW
        times faster than the camera, else itself: what alignment and reconstruction both use.

        The log's noise otherwise reaches every frame: on a 200 Hz log with 0.01 deg of noise, A
        (2.2 m above the centre of rotation) moves by 0.4 mm from sample to sample, and the
        angles of the hook, whose pixels are measured to a tenth of that, follow it (a 50 fps
        session with its true calibrations and alignment: theta1 / psi1 RMSE 0.014 / 0.015 deg
        from the raw log, 0.007 / 0.009 smoothed over half a frame interval). A ship's motion
        (periods of seconds) is not touched by a Gaussian of a few tens of ms.
        """
        if self.median_interval_s() >= SMOOTH_BELOW * frame_interval_s:
            return self
        return self.smoothed(SMOOTH_SIGMA * frame_interval_s)

    def cropped(self, t_start: float, t_end: float) -> "PlatformLog":
        """The samples with t_start <= t_s <= t_end (platform clock)."""
        keep = (self.t_s >= t_start) & (self.t_s <= t_end)
        return PlatformLog(self.t_s[keep], *(getattr(self, c)[keep] for c in CHANNELS), path=self.path,
                           gaps=tuple(g for g in self.gaps if g.end >= t_start and g.start <= t_end))

    def median_interval_s(self) -> float:
        return float(np.median(np.diff(self.t_s)))

    def noise_as_camera_sees_it(self, frame_interval_s: float) -> tuple[np.ndarray, float]:
        """White-noise std (6,) of each channel (rad, m) left in :meth:`as_camera_sees_it`, and the
        time (s) over which that noise stays correlated.

        Measured from the raw samples by :func:`sample_noise_std`; the smoothing of a fast log
        keeps sqrt(sum w^2) of it, 1 / sqrt(2 sqrt(pi) s) for a Gaussian of s samples, correlated
        over its equivalent width 2 sqrt(pi) sigma; an unsmoothed log's noise over one interval.
        """
        noise = np.array([sample_noise_std(self.t_s, getattr(self, c)) for c in CHANNELS])
        step = self.median_interval_s()
        if step >= SMOOTH_BELOW * frame_interval_s:
            return noise, step
        samples = SMOOTH_SIGMA * frame_interval_s / step
        return noise / np.sqrt(2.0 * np.sqrt(np.pi) * samples), 2.0 * np.sqrt(np.pi) * SMOOTH_SIGMA * frame_interval_s

    def label(self) -> str:
        """How errors name this log: its file, or '<platform log>' for an in-memory one."""
        return str(self.path) if self.path is not None else "<platform log>"


def sample_noise_std(t: np.ndarray, x: np.ndarray) -> float:
    """Robust white-noise std of samples x (n,) at times t (n,): each run of five samples' 4th
    divided difference, scaled by its own noise gain sqrt(sum c_i^2), is N(0, sigma^2) for white
    noise at any spacing, while a ship's motion (periods of seconds) adds its 4th derivative / 24,
    next to nothing at a logger's rate (a 10 Hz log of a 6 s, 2 deg pitch: 2e-4 deg). 0 for fewer
    than 9 samples."""
    if len(t) < 9:
        return 0.0
    T = np.lib.stride_tricks.sliding_window_view(np.asarray(t, float), 5)  # (n - 4, 5)
    X = np.lib.stride_tricks.sliding_window_view(np.asarray(x, float), 5)
    gaps = T[:, :, None] - T[:, None, :] + np.eye(5)  # the diagonal's 1 leaves the product over j != i
    c = 1.0 / np.prod(gaps, axis=2)
    z = (c * X).sum(axis=1) / np.sqrt((c**2).sum(axis=1))
    return float(1.4826 * np.median(np.abs(z - np.median(z))))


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
    empty = [c for c in OPTIONAL_COLUMNS if c in values and values[c].isna().all()]
    if empty:  # an optional channel the logger did not record: as if the column were absent (zero)
        log.info("%s: optional column(s) %s empty: taken as 0", path, ", ".join(empty))
        values = values.drop(columns=empty)
    bad = ~np.isfinite(values.to_numpy(dtype=float)).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        warn_once(log, ("log rows", str(path), rows.size, int(rows[0])),  # every stage reads the log: said once
                  "%s: %d garbled or non-finite rows dropped (first at data row %d)", path, rows.size, rows[0] + 1)
        values = values[~bad]
    # checked on the numeric column: the raw one may hold garbled strings
    if not values["t_s"].is_monotonic_increasing:
        warn_once(log, ("log order", str(path)), "%s: t_s not increasing; rows sorted by time", path)
    values = values.drop_duplicates().sort_values("t_s", kind="stable")  # a row the logger sent twice: once
    values["t_s"] = _dequantized(values["t_s"].to_numpy(float), path)
    values = values.drop_duplicates("t_s")
    if len(values) < 4:
        raise DataError(f"{path}: fewer than 4 usable rows")
    get = lambda c: values[c].to_numpy(float) if c in values else np.zeros(len(values))  # noqa: E731
    return filled_gaps(PlatformLog(
        t_s=values["t_s"].to_numpy(float), roll=np.radians(get("roll_deg")), pitch=np.radians(get("pitch_deg")),
        yaw=np.unwrap(np.radians(get("yaw_deg"))), surge=get("surge_m"), sway=get("sway_m"),
        heave=get("heave_m"), path=path,
    ))


def _dequantized(t: np.ndarray, path: Path) -> np.ndarray:
    """Time stamps (n,) sorted: those of a regular logger whose clock is coarser than its rate put back
    on its sample grid; else unchanged (and equal stamps then keep their first row, with a warning).

    A 200 Hz logger stamping to 10 ms writes pairs of equal stamps and moves the others by up to 5 ms;
    keeping one of each pair left A(t) up to 5 ms off, which put the hook's angles 0.025 / 0.043 deg
    off (sweep 5, against 0.016 / 0.021 from exact stamps). When the stamps lie within their own
    resolution of a straight line through the sample index, that line is the sample grid.
    """
    equal = int(np.sum(np.diff(t) == 0))
    if equal == 0:
        return t
    resolution = float(np.min(np.diff(np.unique(t)))) if np.unique(t).size > 1 else 0.0
    index = np.arange(t.size)
    grid = np.polyval(np.polyfit(index, t, 1), index)
    if resolution > 0 and np.max(np.abs(grid - t)) <= resolution:
        warn_once(log, ("log stamps", str(path), equal),
                  "%s: %d rows share a time stamp with the one before: the logger's clock (%.3g s steps) is "
                  "coarser than its rate; the stamps are put on the regular sample grid they round "
                  "(%.6g s)", path, equal, resolution, grid[1] - grid[0])
        return grid
    warn_once(log, ("log stamps", str(path), equal),
              "%s: %d rows share a time stamp with the one before and the stamps are not a regular grid: the "
              "first row of each stamp is kept", path, equal)
    return t


def filled_gaps(platform_log: PlatformLog) -> PlatformLog:
    """The log with samples at its median interval inside every gap, and the gaps recorded.

    A logger that stalls leaves a step of many sample intervals; linear interpolation across
    it bends a ship's motion into a chord (on a sea state 5 log with 0.5 s missing, A(t) was
    then off by millimetres and the alignment 14 ms: z 1.9). Each channel is filled by a cubic
    least-squares fit to the samples within a reach on both sides, which follows a swell's
    curvature and averages the logger's noise. The reach is chosen per channel by trying the fill on
    the measured log beside the gap (:func:`_trial_error`): GAP_FIT_S suits a swell, a fraction of
    it motion at a pendulum's period, which a cubic over a second does not follow (sweep 7: 0.9-1.3 s
    periods, a 0.61 s gap filled 0.93 deg off). The gap keeps its trial error for its users to judge
    (reconstruction: PlatformPose). The alignment uses only measured samples; a warning names the
    file, the gaps and the largest trial error.
    """
    t = platform_log.t_s
    step = platform_log.median_interval_s()
    starts = np.flatnonzero(np.diff(t) > GAP_FACTOR * step)
    if starts.size == 0:
        return platform_log
    channels = np.stack([getattr(platform_log, c) for c in CHANNELS], axis=1)  # (N, 6)
    noise = np.array([sample_noise_std(t, x) for x in channels.T])
    times, values, gaps = [t], [channels], []
    for i in starts:
        t0, t1 = t[i], t[i + 1]
        # whole steps that stop half a step short of t1: a gap of exactly n steps put its last fill on t1
        # itself (2e-14 s apart), and the smoothing spline of the report and recording failed on the pair
        inside = t0 + step * np.arange(1, int(np.round((t1 - t0) / step)))
        reaches = [r for r in (max(GAP_FIT_S * 0.5**k, t1 - t0) for k in range(4)) if _sides_hold(t, t0, t1, r)]
        reaches = sorted(set(reaches)) or [max(GAP_FIT_S, t1 - t0)]
        trials = np.array([_trial_error(t, channels, t0, t1, r, noise) for r in reaches])  # (R, 6)
        best = np.argmin(trials, axis=0)
        values.append(np.stack([_cubic_fill(t, channels[:, c], t0, t1, reaches[k], inside)
                                for c, k in enumerate(best)], axis=1))
        times.append(inside)
        gaps.append(LogGap(float(t0), float(t1), tuple(float(trials[k, c]) for c, k in enumerate(best))))
    longest = max(gaps, key=lambda g: g.end - g.start)
    worst = max(max(g.fill_error[:3]) for g in gaps)
    tried = (f"tried on the measured log beside them, it strays {np.degrees(worst):.3g} deg rms at most"
             if np.isfinite(worst) else "too near the log's ends to be tried on the measured log beside them")
    warn_once(log, ("log gaps", platform_log.label(), tuple(gaps)),  # every stage reads the log: said once
              "%s: %d gap(s) in the log, %.3f s in all (longest %.3f s from t_s %.3f): filled by a cubic through "
              "the log on either side (%s); the alignment leaves them out", platform_log.label(), len(gaps),
              sum(g.end - g.start for g in gaps), longest.end - longest.start, longest.start, tried)
    order = np.argsort(np.concatenate(times), kind="stable")
    filled = np.concatenate(values)[order]
    return PlatformLog(np.concatenate(times)[order], *filled.T, path=platform_log.path, gaps=tuple(gaps))


def _sides_hold(t: np.ndarray, t0: float, t1: float, reach: float, min_samples: int = 4) -> bool:
    """Whether the windows of length reach before t0 and after t1 hold min_samples samples each."""
    return bool(((t >= t0 - reach) & (t <= t0)).sum() >= min_samples
                and ((t >= t1) & (t <= t1 + reach)).sum() >= min_samples)


def _cubic_fill(t: np.ndarray, x: np.ndarray, t0: float, t1: float, reach: float, at: np.ndarray) -> np.ndarray:
    """Samples x (N,) at times ``at`` (M,) inside the gap (t0, t1): a cubic least-squares fit to the
    samples within reach before t0 and after t1 -> (M,)."""
    near = ((t >= t0 - reach) & (t <= t0)) | ((t >= t1) & (t <= t1 + reach))
    scaled = lambda s: (s - t0) / (t1 - t0)  # noqa: E731 - a well-conditioned fit
    return np.polyval(np.polyfit(scaled(t[near]), x[near], 3), scaled(at))


def _trial_error(t: np.ndarray, channels: np.ndarray, t0: float, t1: float, reach: float,
                 noise: np.ndarray) -> np.ndarray:
    """Rms error (C,) of a fill of gap (t0, t1) with this reach, tried on measured stretches of the gap's
    length just beyond the fit windows on either side (the worse of the two) with the samples' own
    noise (C,) taken out; inf where neither stretch has enough log around it."""
    length = t1 - t0
    errors = []
    for a in (t0 - reach - length, t1 + reach):  # the trial's fit windows end at the real gap, not in it
        held = (t > a) & (t < a + length)
        if held.sum() < 3 or not _sides_hold(t[~held], a, a + length, reach):
            continue
        miss = [_cubic_fill(t[~held], x[~held], a, a + length, reach, t[held]) - x[held] for x in channels.T]
        errors.append(np.sqrt(np.maximum(np.mean(np.square(miss), axis=1) - noise**2, 0.0)))
    return np.max(errors, axis=0) if errors else np.full(channels.shape[1], np.inf)


def platform_time(t_camera, offset_s: float, drift_ppm: float):
    """Camera clock -> platform clock: t_platform = offset_s + (1 + drift_ppm 1e-6) t_camera."""
    return offset_s + (1.0 + drift_ppm * 1e-6) * np.asarray(t_camera, dtype=float)


def check_coverage(platform_log: PlatformLog, t_start: float, t_end: float, offset_s: float,
                   drift_ppm: float, min_fraction: float = 0.9) -> tuple[float, float]:
    """The camera-clock part of [t_start, t_end] that the log covers once mapped.

    Returns (c0, c1) on the camera clock. A log covering less than ``min_fraction`` of the
    span raises a DataError naming the file and the uncovered interval; a partial cover
    above it logs a warning, and callers then use only (c0, c1) (docs/alignment.md).
    """
    scale = 1.0 + drift_ppm * 1e-6
    c0 = max(t_start, (platform_log.t_s[0] - offset_s) / scale)
    c1 = min(t_end, (platform_log.t_s[-1] - offset_s) / scale)
    span = t_end - t_start
    fraction = max(0.0, c1 - c0) / span if span > 0 else float(c0 <= t_start and c1 >= t_end)
    if fraction >= 1.0 - 1e-12:
        return t_start, t_end
    gaps = [f"[{a:.3f}, {b:.3f}] s" for a, b in ((t_start, min(c0, t_end)), (max(c1, t_start), t_end)) if b > a]
    what = (f"{platform_log.label()}: platform log (t_s {platform_log.t_s[0]:.3f} to {platform_log.t_s[-1]:.3f} s) "
            f"does not cover camera time {' and '.join(gaps)} (offset {offset_s:.3f} s, drift {drift_ppm:.1f} ppm)")
    if fraction < min_fraction:
        raise DataError(f"{what}; covered {100 * fraction:.0f} % < {100 * min_fraction:.0f} %")
    log.warning("%s; using only the covered %.3f to %.3f s", what, c0, c1)
    return c0, c1
