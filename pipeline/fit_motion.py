"""The platform log as the fit's excitation: block means, then noise-matched smoothing.

The model's input is A's acceleration, i.e. the second derivative of the logged pose, so
the log's sample noise must be smoothed out before it drives the simulation: left in, it
is a random forcing in the pendulums' own band (0.5-1.5 Hz) that the fit answers with
wrong damping. On the sea5 sample (0.01 deg noise at 200 Hz) a fixed 3 Hz cutoff left
0.32 deg/s^2 rms of noise on a 1.2 deg/s^2 roll acceleration (27 %) and the fit of the
*true* angles returned psi1's damping 53 % and theta2's 90 % high.

Here each channel is (1) averaged over blocks of BLOCK_S (white noise stays white, its
std drops by sqrt(samples per block); a 0.1 s box passes 1.4 Hz at 97 %, so blocks are
shortened where the motion reaches that high: block_length), then (2)
smoothed by Whittaker's penalised second-difference smoother whose half-amplitude
frequency is twice the top of the band where the channel's periodogram stands 10x above
its noise (a Wiener-like choice; the discrepancy principle, residual rms = noise std,
proved unstable: +-8 % in the noise estimate moved the cutoff 1.2-2.3 Hz). The noise std comes from the raw samples' second differences (robust
MAD), which white noise dominates for any log sampled well above its motion band. The
smoothed block means then become the knots (every block) of log_motion's interpolating
natural cubic, so the integrator meets 10 knots per second (a ship's motion) instead of 50-200.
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
INTERP_LAM = 0.0  # log_motion's smoothing of the already smooth block means: none (interpolation)
SNR_MIN = 10.0  # periodogram power over the noise's that counts as motion
HALF_OVER_TOP = 4.0  # the smoother's half-amplitude frequency over the motion band's top
KEEP_AT_TOP = 0.995  # a plain box keeps this share of the amplitude at the motion band's top (block_length)
WELCH_SEGMENT = 128  # samples per Welch segment (12.8 s of 0.1 s blocks: 0.08 Hz resolution)
MAX_S = 1e11  # the strongest smoothing (dimensionless): a line, still well conditioned


def excitation_motion(platform_log: PlatformLog, offset_s: float, drift_ppm: float, t_start: float,
                      t_end: float) -> tuple[PlatformMotion, dict]:
    """log_motion of the log cropped to the camera-clock window (± MARGIN_S), denoised.

    The blocks are BLOCK_S long, shorter where a channel's motion band reaches so high that the
    box would lose more than 0.5 % there (:func:`block_length`). Returns the motion and a summary
    (per channel: noise std of the raw samples and the half-amplitude frequency, Hz, of the
    smoother chosen; the block length, s) for fit.json.
    """
    scale = 1.0 + drift_ppm * 1e-6
    cropped = platform_log.cropped(offset_s + scale * t_start - MARGIN_S, offset_s + scale * t_end + MARGIN_S)
    sigmas = {name: noise_std(getattr(cropped, name)) for name in CHANNELS}
    block_s = block_length(cropped, sigmas)
    blocks, counts = block_means(cropped, block_s)
    dt = float(np.median(np.diff(blocks.t_s)))
    smoothed, summary = {}, {"block_s": block_s}
    for name in CHANNELS:
        smoothed[name], s = snr_smooth(getattr(blocks, name), sigmas[name] / np.sqrt(counts), dt)
        summary[name] = {"noise_std": sigmas[name], "cutoff_hz": _cutoff_hz(s, dt)}
    log.debug("fit excitation: %d block means of %.3f s; %s", blocks.t_s.size, dt, summary)
    clean = PlatformLog(blocks.t_s, *(smoothed[c] for c in CHANNELS), path=platform_log.path)
    return log_motion(clean, offset_s, drift_ppm, lam=INTERP_LAM), summary


def block_length(platform_log: PlatformLog, sigmas: dict[str, float]) -> float:
    """The block length (s): BLOCK_S, or shorter so that a plain box would keep KEEP_AT_TOP of the
    amplitude at the highest motion-band top among the channels (:func:`band_top` on plain BLOCK_S box
    means, whose noise is white), rounded down to whole sample intervals. The curvature correction
    (block_means) then takes the box's loss down to about 1e-4, and the knots stay dense enough for
    the spline's acceleration (0.06 s knots lost 0.1 % of a 1 Hz roll's acceleration, 0.03 s none).

    A ship's motion (periods of 6-15 s) keeps BLOCK_S; a platform driven near the pendulums' own
    periods (0.9-1.3 s, the paper's resonance case) lost 2 % of its amplitude in 0.1 s boxes, and the
    fit paid in damping (z down to -11) and K_l (z +5.9) (sweep 7, docs/fit.md).
    """
    blocks, counts = block_means(platform_log, BLOCK_S, unbiased=False)
    dt = float(np.median(np.diff(blocks.t_s)))
    tops = [band_top(getattr(blocks, name), sigmas[name] / np.sqrt(counts), dt) for name in CHANNELS]
    top = max((f for f in tops if f is not None), default=0.0)
    # box transfer sinc(pi f B) ~ 1 - (pi f B)^2 / 6 >= KEEP_AT_TOP
    longest = np.sqrt(6.0 * (1.0 - KEEP_AT_TOP)) / (np.pi * top) if top > 0 else np.inf
    if longest >= BLOCK_S:
        return BLOCK_S
    step = platform_log.median_interval_s()  # whole sample intervals: every block holds as many samples
    return float(max(step, step * np.floor(longest / step + 1e-9)))


def block_means(platform_log: PlatformLog, block_s: float, unbiased: bool = True) -> tuple[PlatformLog, np.ndarray]:
    """Each block's (block_s long) samples reduced to its value at the block's centre: a least-squares
    line through them read there (the centre of a regular block's samples), less (unbiased) the
    curvature's share of it: a box average stands (B^2 / 24) f'' above the curve f (1.6 % under a
    1 Hz sinusoid in 0.1 s blocks, and at the pendulums' resonance the fit answers a 0.2 % loss in
    the drive with psi2's damping 9 % low). The curvature comes from the block values' divided
    differences, so the correction is a three-point sharpening; after it a box keeps
    1 - 0.075 (pi f B)^4 of an amplitude at f.

    Returns the log of those values and the number of samples in each block (K,). A log sampled
    slower than two samples per block is returned as it is (counts of 1). Why centres and not
    the mean times: on a jittered log a block holds 4 to 6 samples and its mean time moves by up
    to a sample interval; the smoother and the periodogram take the values as a uniform grid, and
    on a 50 Hz log (2-12 s sea, 0.01 deg noise) that timing scatter stood 10x above the noise up to
    the blocks' Nyquist, so the smoother was never applied. At the centre of a symmetric block the
    line's value is the mean of the samples: the box's transfer, unchanged.
    """
    t = platform_log.t_s
    if platform_log.median_interval_s() > 0.5 * block_s:
        return platform_log, np.ones(t.size)
    number = np.floor((t - t[0]) / block_s + 1e-6).astype(int)  # a sample on a block edge opens the block
    numbers, block = np.unique(number, return_inverse=True)  # block: each sample's block among those used
    n = np.bincount(block).astype(float)
    mean = lambda x: np.bincount(block, weights=x) / n  # noqa: E731
    dt = t - mean(t)[block]
    spread = mean(dt**2)
    alone = spread == 0.0  # one sample: it keeps its own time
    # the middle of a regular block's samples (not of its interval): there the line is their plain mean
    times = np.where(alone, mean(t), t[0] + block_s * (numbers + 0.5) - 0.5 * platform_log.median_interval_s())
    slope = lambda x: mean(dt * x) / np.where(alone, 1.0, spread)  # noqa: E731
    value = lambda x: mean(x) + slope(x) * (times - mean(t))  # noqa: E731
    # the line through a curve's samples, read at the centre, stands curvature * weight above the curve
    delta = mean(t) - times
    weight = np.where(alone, 0.0, 0.5 * (spread - delta**2 - delta * mean(dt**3) / np.where(alone, 1.0, spread)))
    corrected = (lambda x: x - weight * _curvature(times, x)) if unbiased else (lambda x: x)  # noqa: E731
    return PlatformLog(times, *(corrected(value(getattr(platform_log, c))) for c in CHANNELS),
                       path=platform_log.path), n


def _curvature(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivative (K,) of y (K,) at t (K,) by divided differences; the ends take their neighbour's."""
    if t.size < 3:
        return np.zeros(t.size)
    slope = np.diff(y) / np.diff(t)
    inner = 2.0 * np.diff(slope) / (t[2:] - t[:-2])
    return np.r_[inner[0], inner, inner[-1]]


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


def band_top(y: np.ndarray, sigma, dt: float) -> float | None:
    """The top (Hz) of the band where y (K,), on a grid of step dt, stands out of white noise of std
    sigma (scalar or (K,)): the highest frequency of the Welch periodogram of y's second differences
    (a large slow swing leaks no window sidelobes over the noise) whose power exceeds SNR_MIN times
    the noise's. None when y is noise-free, constant or too short; 0 when nothing stands out."""
    y = np.asarray(y, float)
    noise2 = float(np.mean(np.square(sigma)))
    if y.size < 4 or noise2 == 0.0 or np.ptp(y) == 0.0:
        return None
    freq, power = welch(np.diff(y, 2), fs=1.0 / dt, nperseg=min(y.size - 2, WELCH_SEGMENT))
    white = 2.0 * noise2 * dt * (2.0 - 2.0 * np.cos(2 * np.pi * freq * dt)) ** 2  # one-sided, through D2
    loud = np.flatnonzero(power[1:] > SNR_MIN * white[1:]) + 1
    return float(freq[loud[-1]]) if loud.size else 0.0


def snr_smooth(y: np.ndarray, sigma, dt: float) -> tuple[np.ndarray, float]:
    """y (K,) on a grid of step dt smoothed above the band where it stands out of its noise.

    Whittaker's smoother: f minimises |y - f|^2 + s |D2 f|^2 (D2: second differences),
    i.e. (I + s D2^T D2) f = y, a banded solve whose free ends extrapolate linearly; its
    transfer is about 1 / (1 + (f / f_half)^4), f_half = HALF_OVER_TOP f_top with f_top the
    band's top (:func:`band_top`; sea periods of 6 s then lose < 1 % of their acceleration).
    Returns (f, s): s = 0 (unsmoothed) when the channel is noise-free or f_half is beyond
    Nyquist, MAX_S (a line) when nothing stands out.
    """
    y = np.asarray(y, float)
    top = band_top(y, sigma, dt)
    if top is None:
        return y.copy(), 0.0
    if top == 0.0:
        s = MAX_S
    else:
        c = np.cos(2 * np.pi * HALF_OVER_TOP * top * dt)
        if c <= -1.0 + 1e-12 or HALF_OVER_TOP * top >= 0.5 / dt:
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
