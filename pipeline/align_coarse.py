"""The coarse clock offset of the alignment (pipeline/align.py): a masked normalised
cross-correlation of the predicted against the tracked pixels of the platform-fixed markers
over the offset search window, sub-sample by a parabola through its peak. See docs/alignment.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.signal import correlate

from pipeline.errors import DataError, StageError
from pipeline.platform_log import PlatformLog, check_coverage

if TYPE_CHECKING:  # annotation only: align imports this module
    from pipeline.align import _Track

MIN_MOTION_PX = 2.0  # predicted marker motion (rms px) below which the log is too weak to align on
AMBIGUOUS_RATIO = 0.9  # second correlation peak / main peak above which the offset is ambiguous
MIN_PEAK = 0.5  # main-peak correlation below which the video does not match the log at all
MIN_COVER = 0.9  # fraction of the video the log must cover (platform_log.check_coverage)
MIN_SEARCH_COVER = 0.5  # fraction of the video a lag's log must cover to be a candidate of the coarse search
GRID_DT = 0.01  # s, the coarse search grid; the parabola and the refinement go below it


@dataclass(frozen=True)
class Coarse:
    offset_s: float
    peak: float  # pooled correlation at the peak
    sidelobe_ratio: float  # highest correlation outside the main lobe / peak
    motion_px: float  # predicted marker motion at the peak, rms px


def _masked_stats(P: np.ndarray, mP: np.ndarray, T: np.ndarray, mT: np.ndarray):
    """Pearson terms of P[L + j] against T[j] over the samples both masks keep, for each lag L.

    P, mP: (m,) predicted signal on the platform grid and its 0/1 mask; T, mT: (n,) tracked
    signal on the camera grid and its mask, n <= m. Returns count, cov, var_P, var_T, each
    (m - n + 1,). Means are removed first so the FFT sums keep their precision.
    """
    P = np.where(mP > 0, P - _masked_mean(P, mP), 0.0)
    T = np.where(mT > 0, T - _masked_mean(T, mT), 0.0)
    corr = lambda a, b: correlate(a, b, mode="valid", method="fft")  # noqa: E731
    count = np.maximum(np.rint(corr(mP, mT)), 1.0)
    sP, sT = corr(P, mT) / count, corr(mP, T) / count
    cov = corr(P, T) / count - sP * sT
    return count, cov, corr(P * P, mT) / count - sP**2, corr(mP, T * T) / count - sT**2


def _masked_mean(x: np.ndarray, mask: np.ndarray) -> float:
    """Mean of x where mask > 0; 0 where nothing is kept (a log wholly outside the search: the
    coverage check then says so, without numpy's empty-mean warning first)."""
    keep = mask > 0
    return float(x[keep].mean()) if keep.any() else 0.0


def coarse_offset(tracks: list[_Track], platform_log: PlatformLog, centre_s: float, search_s: float,
                   drift_ppm: float) -> Coarse:
    """Offset maximising the pooled correlation of predicted vs tracked pixels within centre ± search."""
    scale = 1.0 + drift_ppm * 1e-6
    s0 = scale * min(tr.t[0] for tr in tracks)
    n = int(np.ceil((scale * max(tr.t[-1] for tr in tracks) - s0) / GRID_DT)) + 1
    n_lags = int(np.ceil(2 * search_s / GRID_DT)) + 1
    tp = centre_s - search_s + s0 + GRID_DT * np.arange(n + n_lags - 1)  # platform grid
    in_log = ((tp >= platform_log.t_s[0]) & (tp <= platform_log.t_s[-1])).astype(float)
    measured = platform_log.measured(tp).astype(float)  # the log's gaps are filled, not measured: left out
    count, covering, cov, var_p, var_t = (np.zeros(n_lags) for _ in range(5))
    n_total = 0.0  # samples on the camera grid, both pixel axes
    for tr in tracks:
        j = np.clip(np.rint((scale * tr.t - s0) / GRID_DT).astype(int), 0, n - 1)
        mT = np.zeros(n)
        mT[j] = 1.0
        n_total += 2 * mT.sum()
        covering += 2 * np.rint(correlate(in_log, mT, mode="valid", method="fft"))
        pred = tr.predict(platform_log, tp)
        for c in range(2):
            T = np.zeros(n)
            T[j] = tr.uv[:, c]
            k, cv, vp, vt = _masked_stats(pred[:, c], measured, T, mT)
            count += k
            cov, var_p, var_t = cov + k * cv, var_p + k * vp, var_t + k * vt
    # the peak is sought wherever the log covers half the video; whether it covers enough there is
    # checked at the peak (check_coverage, the caller): restricting the search to lags covering 90 %
    # put a log starting 1 s into a 5 s video at the edge of those lags, 533 ms off, and aligned it
    valid = covering >= MIN_SEARCH_COVER * n_total
    best_s = centre_s - search_s + GRID_DT * int(np.argmax(covering))

    def fail(message: str):
        """The coverage DataError when no lag covers MIN_COVER of the video (then the log's extent
        is the problem, said with the best-covering offset's interval), else StageError(message)."""
        if covering.max() < MIN_COVER * n_total:
            video = (s0 / scale, (s0 + (n - 1) * GRID_DT) / scale)
            log_s = platform_log.t_s[-1] - platform_log.t_s[0]
            try:
                check_coverage(platform_log, *video, best_s, drift_ppm, MIN_COVER)
            except DataError as exc:
                if log_s >= MIN_COVER * (video[1] - video[0]):
                    raise
                # a log shorter than the video covers it at no offset: say that first, then where it fits best
                raise DataError(f"{platform_log.label()}: the platform log spans {log_s:.2f} s, the video "
                                f"{video[1] - video[0]:.2f} s, so no clock offset lets it cover "
                                f"{100 * MIN_COVER:.0f} % of the video; at the offset that covers most: "
                                f"{str(exc).removeprefix(platform_log.label() + ': ')}") from None
        return StageError(f"{platform_log.label()}: {message}")

    if not valid.any():
        raise fail(f"the log covers the video at no offset within {centre_s:g} ± {search_s:g} s ([alignment] "
                   "offset_s, search_s)")
    r = np.where(valid, cov / np.sqrt(np.maximum(var_p * var_t, 1e-300)), -np.inf)
    peak = int(np.argmax(r))
    motion = float(np.sqrt(var_p[peak] / count[peak]))  # per pixel axis, pooled over tracks
    if motion < MIN_MOTION_PX:
        raise fail(f"the logged platform motion moves the pivot/deck markers only {motion:.2f} px rms in the images "
                   f"(< {MIN_MOTION_PX:g} px): too weak to align on; set [alignment] method = \"manual\"")
    ratio = _sidelobe_ratio(r, peak)
    if r[peak] < MIN_PEAK or ratio > AMBIGUOUS_RATIO:
        raise fail(f"no clear clock offset (correlation peak {r[peak]:.2f}, second peak {ratio:.0%} of it) within "
                   f"{centre_s:g} ± {search_s:g} s; the excitation is too weak or too periodic to align on: set "
                   "[alignment] method = \"manual\"")
    offset = centre_s - search_s + GRID_DT * (peak + _parabola(r, peak))
    return Coarse(float(offset), float(r[peak]), float(ratio), motion)


def _parabola(r: np.ndarray, i: int) -> float:
    """Sub-sample shift (-0.5..0.5) of the maximum of a parabola through r[i-1], r[i], r[i+1]."""
    if i == 0 or i == r.size - 1 or not np.all(np.isfinite(r[i - 1:i + 2])):
        return 0.0
    a, b, c = r[i - 1], r[i], r[i + 1]
    den = a - 2 * b + c
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0


def _sidelobe_ratio(r: np.ndarray, peak: int) -> float:
    """Highest correlation outside the main lobe over the peak's (0 when there is none).

    The lobe runs from the peak down past half of it to the next local minimum on each
    side, so that small ripples near the top do not count as a second peak.
    """
    half = 0.5 * r[peak]
    lo, hi = peak, peak
    while lo > 0 and (r[lo - 1] > half or r[lo - 1] <= r[lo]):
        lo -= 1
    while hi < r.size - 1 and (r[hi + 1] > half or r[hi + 1] <= r[hi]):
        hi += 1
    outside = np.concatenate([r[:lo], r[hi + 1:]])
    outside = outside[np.isfinite(outside)]
    return float(max(0.0, outside.max()) / r[peak]) if outside.size else 0.0
