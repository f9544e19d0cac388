"""The platform log as the fit's excitation: block means, then noise-matched smoothing.

The model's input is A's acceleration, i.e. the second derivative of the logged pose, so
the log's sample noise must be smoothed out before it drives the simulation: left in, it
is a random forcing in the pendulums' own band (0.5-1.5 Hz) that the fit answers with
wrong damping. On the sea5 sample (0.01 deg noise at 200 Hz) a fixed 3 Hz cutoff left
0.32 deg/s^2 rms of noise on a 1.2 deg/s^2 roll acceleration (27 %) and the fit of the
*true* angles returned psi1's damping 53 % and theta2's 90 % high.

Here each channel is (1) averaged over blocks of BLOCK_S (white noise stays white, its
std drops by sqrt(samples per block); a 0.1 s box passes 1.4 Hz at 97 %), then (2)
smoothed by Whittaker's penalised second-difference smoother whose half-amplitude
frequency is twice the top of the band where the channel's periodogram stands 10x above
its noise (a Wiener-like choice; the discrepancy principle, residual rms = noise std,
proved unstable: +-8 % in the noise estimate moved the cutoff 1.2-2.3 Hz). The noise std comes from the raw samples' second differences (robust
MAD), which white noise dominates for any log sampled well above its motion band. The
smoothed block means then become the knots (every BLOCK_S) of log_motion's near-
interpolating spline, so the integrator meets 10 knots per second instead of 50-200.
See docs/fit.md.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from scipy.linalg import solveh_banded
from scipy.signal import welch

from pipeline.model import PlatformMotion, log_motion
from pipeline.platform_log import CHANNELS, PlatformLog

log = logging.getLogger(__name__)

BLOCK_S = 0.1  # block length of the means, and the knot spacing of the excitation spline
MARGIN_S = 2.0  # log kept around the window: the smoother's end effects stay outside it
INTERP_LAM = 1e-9  # log_motion's smoothing of the already smooth block means: (near) interpolation
SNR_MIN = 10.0  # periodogram power over the noise's that counts as motion
HALF_OVER_TOP = 4.0  # the smoother's half-amplitude frequency over the motion band's top
WELCH_SEGMENT = 128  # samples per Welch segment (12.8 s of 0.1 s blocks: 0.08 Hz resolution)
MAX_S = 1e11  # the strongest smoothing (dimensionless): a line, still well conditioned


def excitation_motion(platform_log: PlatformLog, offset_s: float, drift_ppm: float, t_start: float,
                      t_end: float) -> tuple[PlatformMotion, dict]:
    """log_motion of the log cropped to the camera-clock window (± MARGIN_S), denoised.

    Returns the motion and a summary (per channel: noise std of the raw samples and the
    half-amplitude frequency, Hz, of the smoother chosen) for fit.json.
    """
    scale = 1.0 + drift_ppm * 1e-6
    cropped = platform_log.cropped(offset_s + scale * t_start - MARGIN_S, offset_s + scale * t_end + MARGIN_S)
    blocks, counts = block_means(cropped, BLOCK_S)
    dt = float(np.median(np.diff(blocks.t_s)))
    smoothed, summary = {}, {}
    for name in CHANNELS:
        raw, y = getattr(cropped, name), getattr(blocks, name)
        sigma = noise_std(raw)
        smoothed[name], s = snr_smooth(y, sigma / np.sqrt(counts), dt)
        summary[name] = {"noise_std": sigma, "cutoff_hz": _cutoff_hz(s, dt)}
    log.debug("fit excitation: %d block means of %.2f s; %s", blocks.t_s.size, dt, summary)
    clean = PlatformLog(blocks.t_s, *(smoothed[c] for c in CHANNELS), path=platform_log.path)
    return log_motion(clean, offset_s, drift_ppm, lam=INTERP_LAM), summary


def block_means(platform_log: PlatformLog, block_s: float) -> tuple[PlatformLog, np.ndarray]:
    """Means of the samples in consecutive blocks of block_s (at the blocks' mean times).

    Returns the log of the means and the number of samples in each block (K,). A log
    sampled slower than two samples per block is returned as it is (counts of 1).
    """
    t = platform_log.t_s
    if platform_log.median_interval_s() > 0.5 * block_s:
        return platform_log, np.ones(t.size)
    index = np.floor((t - t[0]) / block_s + 1e-6).astype(int)  # a sample on a block edge opens the block
    counts = np.bincount(index)
    used = counts > 0
    mean = lambda x: (np.bincount(index, weights=x) / np.maximum(counts, 1))[used]  # noqa: E731
    return (PlatformLog(mean(t), *(mean(getattr(platform_log, c)) for c in CHANNELS), path=platform_log.path),
            counts[used].astype(float))


def renoised(platform_log: PlatformLog, rng: np.random.Generator) -> PlatformLog:
    """The log with fresh white noise of each channel's own noise std (noise_std) added:
    one parametric-bootstrap draw of what the logger's noise does to the excitation."""
    noisy = {c: getattr(platform_log, c) + rng.normal(0.0, noise_std(getattr(platform_log, c)), platform_log.t_s.size)
             for c in CHANNELS}
    return dataclasses.replace(platform_log, **noisy)


def noise_std(x: np.ndarray) -> float:
    """White-noise std of samples x (N,) from their second differences (robust; var = 6 sigma^2)."""
    d2 = np.diff(np.asarray(x, float), 2)
    if d2.size == 0:
        return 0.0
    mad = 1.4826 * np.median(np.abs(d2 - np.median(d2)))
    if mad == 0.0:  # a quantised or exact channel: the plain std of the differences
        mad = float(np.std(d2))
    return float(mad / np.sqrt(6.0))


def snr_smooth(y: np.ndarray, sigma, dt: float) -> tuple[np.ndarray, float]:
    """y (K,) on a grid of step dt smoothed above the band where it stands out of its noise.

    Whittaker's smoother: f minimises |y - f|^2 + s |D2 f|^2 (D2: second differences),
    i.e. (I + s D2^T D2) f = y, a banded solve whose free ends extrapolate linearly; its
    transfer is about 1 / (1 + (f / f_half)^4). The signal band's top f_top is the highest
    frequency of the Welch periodogram of y's second differences whose power exceeds SNR_MIN
    times that of white noise of std sigma (scalar or (K,)); f_half = HALF_OVER_TOP f_top (sea periods of 6 s then lose
    < 1 % of their acceleration). Returns (f, s): s = 0 (unsmoothed) when the channel is
    noise-free or f_half is beyond Nyquist, MAX_S (a line) when nothing stands out.
    """
    y = np.asarray(y, float)
    noise2 = float(np.mean(np.square(sigma)))
    if y.size < 4 or noise2 == 0.0 or np.ptp(y) == 0.0:
        return y.copy(), 0.0
    # the second differences' periodogram: a large slow swing leaks no window sidelobes over the noise
    freq, power = welch(np.diff(y, 2), fs=1.0 / dt, nperseg=min(y.size - 2, WELCH_SEGMENT))
    white = 2.0 * noise2 * dt * (2.0 - 2.0 * np.cos(2 * np.pi * freq * dt)) ** 2  # one-sided, through D2
    loud = np.flatnonzero(power[1:] > SNR_MIN * white[1:]) + 1
    if loud.size == 0:
        s = MAX_S
    else:
        c = np.cos(2 * np.pi * HALF_OVER_TOP * freq[loud[-1]] * dt)
        if c <= -1.0 + 1e-12 or HALF_OVER_TOP * freq[loud[-1]] >= 0.5 / dt:
            return y.copy(), 0.0
        s = min(1.0 / (2.0 - 2.0 * c) ** 2, MAX_S)
    ab = s * _second_difference_gram(y.size)
    ab[-1] += 1.0
    return solveh_banded(ab, y, check_finite=False), s


def _second_difference_gram(k: int) -> np.ndarray:
    """D2^T D2 for k >= 4 samples in solveh_banded's upper form, (3, k): bands 1, -4, 6 inside."""
    main = np.full(k, 6.0)
    main[[0, -1]], main[[1, -2]] = 1.0, 5.0
    off1 = np.full(k - 1, -4.0)
    off1[[0, -1]] = -2.0
    return np.stack([np.r_[np.zeros(2), np.ones(k - 2)], np.r_[0.0, off1], main])


def _cutoff_hz(s: float, dt: float) -> float | None:
    """Half-amplitude (-6 dB) frequency (Hz) of the smoother of strength s on a grid of step dt (None: no smoothing)."""
    if s == 0.0:
        return None
    # transfer 1 / (1 + s L^2) = 1/2 at L = s^-1/2, L = 2 - 2 cos(w dt); beyond Nyquist: none
    c = 1.0 - 0.5 / np.sqrt(s)
    return float(np.arccos(c) / (2 * np.pi * dt)) if c > -1.0 else None
