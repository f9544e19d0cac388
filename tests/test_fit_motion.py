"""The fit's excitation: a noisy platform log denoised before it drives the model."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.fit_motion import block_means, excitation_motion, noise_std, snr_smooth
from pipeline.platform_log import PlatformLog

ROLL_DEG, ROLL_HZ, PITCH_DEG, PITCH_HZ = 9.0, 1 / 14.8, 2.0, 1 / 6.0  # the paper's sea state 5


def _sea_log(noise_deg: float, rate_hz: float = 200.0, seed: int = 0) -> PlatformLog:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 40.0, 1.0 / rate_hz)
    noise = lambda: np.radians(rng.normal(0.0, noise_deg, t.size)) if noise_deg else 0.0  # noqa: E731
    roll = np.radians(ROLL_DEG) * np.sin(2 * np.pi * ROLL_HZ * t) + noise()
    pitch = np.radians(PITCH_DEG) * np.sin(2 * np.pi * PITCH_HZ * t) + noise()
    zero = np.zeros(t.size)
    return PlatformLog(t, roll, pitch, zero + noise(), zero, zero, zero)


def test_noise_std_is_read_from_second_differences():
    log = _sea_log(0.01)
    assert np.degrees(noise_std(log.roll)) == pytest.approx(0.01, rel=0.1)  # the sea itself does not count
    assert noise_std(_sea_log(0.0).roll) < 1e-6


def test_smoother_matches_the_noise_and_keeps_the_motion():
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 30.0, 0.1)
    clean = np.sin(2 * np.pi * t / 14.8)
    smooth, s = snr_smooth(clean + rng.normal(0, 0.01, t.size), 0.01, 0.1)
    assert s > 0 and np.std(smooth - clean) < 0.3 * 0.01
    assert snr_smooth(clean, 0.0, 0.1) == (pytest.approx(clean), 0.0)  # noise-free: untouched
    line, _ = snr_smooth(rng.normal(0, 0.01, t.size), 0.01, 0.1)  # noise only: (nearly) a line
    assert np.std(line - np.polyval(np.polyfit(t, line, 1), t)) < 0.35 * 0.01


def test_block_means_count_samples():
    blocks, counts = block_means(_sea_log(0.0), 0.1)
    assert np.all(counts == 20) and np.allclose(np.diff(blocks.t_s), 0.1)
    slow, ones = block_means(_sea_log(0.0, rate_hz=5.0), 0.1)
    assert slow.t_s.size == ones.size == 200 and np.all(ones == 1)


@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_block_values_are_the_curve_not_its_box_average(jitter):
    """A block's line read at its centre is the box average of the curve, 1.6 % under a 1 Hz sinusoid
    in 0.1 s blocks; at the resonance the fit answers a 0.2 % loss with psi2's damping 9 % low (fast
    platform, true angles). Less the curvature times the samples' spread, the value is the curve's."""
    t = np.sort(np.arange(0.0, 30.0, 0.005) + np.random.default_rng(4).uniform(-jitter, jitter, 6000) * 0.005)
    noise_free = PlatformLog(t, *(np.radians(1.5) * np.sin(2 * np.pi * t) for _ in range(2)),
                             *(np.zeros(t.size) for _ in range(4)))
    blocks, _ = block_means(noise_free, 0.1)
    inside = slice(1, -1)  # the ends' curvature is their neighbour's
    error = blocks.roll[inside] - np.radians(1.5) * np.sin(2 * np.pi * blocks.t_s[inside])
    assert np.max(np.abs(error)) < 1.5e-3 * np.radians(1.5)  # the box alone: 1.6e-2


def test_excitation_acceleration_is_clean():
    """A's input to the model: the logged angles' acceleration. The former fixed 3 Hz spline
    left 27 % noise on this roll acceleration (0.01 deg at 200 Hz); now a few percent."""
    motion, summary = excitation_motion(_sea_log(0.01), offset_s=3.0, drift_ppm=40.0, t_start=0.0, t_end=30.0)
    t = np.linspace(1.0, 29.0, 2000)
    tp = 3.0 + (1 + 40e-6) * t
    acc = motion.pose_derivatives(t)[:, 2, :2]
    true = -np.radians([ROLL_DEG, PITCH_DEG]) * (2 * np.pi * np.array([ROLL_HZ, PITCH_HZ])) ** 2 \
        * np.sin(2 * np.pi * np.array([ROLL_HZ, PITCH_HZ]) * tp[:, None])
    err = np.std(acc - true, axis=0) / np.std(true, axis=0)
    assert np.all(err < 0.06), err
    assert 0.3 < summary["roll"]["cutoff_hz"] < 2.0 and summary["surge"]["cutoff_hz"] is None
    assert np.median(np.diff(motion.breaks)) == pytest.approx(0.1) and np.diff(motion.breaks).min() > 0.04  # knots every 0.1 s


def _fast_log(rate_hz: float = 200.0, jitter: float = 0.0, seed: int = 0):
    """Roll 1.5 deg at 1.0 s and pitch 1.2 deg at 1.3 s (the pendulums' own periods), 0.01 deg noise:
    (the log, the true roll and pitch acceleration as a function of time)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 30.0, 1.0 / rate_hz) + rng.uniform(-jitter, jitter) / rate_hz
    amp, w = np.radians([1.5, 1.2]), 2 * np.pi / np.array([1.0, 1.3])
    pose = lambda x: amp * np.sin(w * np.asarray(x)[:, None])  # noqa: E731
    noisy = pose(t) + np.radians(rng.normal(0.0, 0.01, (t.size, 2)))
    zero = np.zeros(t.size)
    return PlatformLog(t, noisy[:, 0], noisy[:, 1], zero, zero, zero, zero), lambda x: -w**2 * pose(x)


@pytest.mark.parametrize("keep, block, gain", [(0.995, (0.03, 0.05), (0.997, 1.003)), (0.0, (0.1, 0.1), (0.99, 1.0))])
def test_blocks_shorten_where_the_platform_moves_at_the_pendulums_periods(monkeypatch, keep, block, gain):
    """0.1 s boxes took 2-3 % off a 1 s roll's acceleration (sweep 7: damping z down to -11, K_l z +5.9);
    with their curvature correction they keep it within 1 %, and blocks short enough to keep 99.5 % at
    the band's top (before the correction) within 0.3 %. A sea keeps 0.1 s blocks."""
    monkeypatch.setattr("pipeline.fit_motion.KEEP_AT_TOP", keep)
    plog, acceleration = _fast_log()
    motion, summary = excitation_motion(plog, offset_s=0.0, drift_ppm=0.0, t_start=3.0, t_end=27.0)
    assert block[0] <= summary["block_s"] <= block[1]
    t = np.linspace(4.0, 26.0, 3000)
    acc, true = motion.pose_derivatives(t)[:, 2, :2], acceleration(t)
    ratio = np.sum(acc * true, axis=0) / np.sum(true * true, axis=0)  # the amplitude kept, per channel
    assert np.all((gain[0] <= ratio) & (ratio <= gain[1])), ratio
    _, sea = excitation_motion(_sea_log(0.01), offset_s=0.0, drift_ppm=0.0, t_start=3.0, t_end=27.0)
    assert sea["block_s"] == pytest.approx(0.1)


def test_a_jittered_log_is_blocked_on_a_uniform_grid_and_smoothed():
    """A 50 Hz log with sample times jittered by +-0.2 intervals: blocks hold 4-6 samples. Read at their
    mean times the values scattered by the timing 10x above the noise and were never smoothed; read at
    the block centres they are a uniform grid, and the smoother applies."""
    rng = np.random.default_rng(3)
    t = np.sort(np.arange(0.0, 30.0, 0.02) + rng.uniform(-0.004, 0.004, 1500))
    sea = PlatformLog(t, np.radians(4.0) * np.sin(2 * np.pi * t / 5.0) + np.radians(rng.normal(0, 0.01, t.size)),
                      *(np.zeros(t.size) for _ in range(5)))
    blocks, counts = block_means(sea, 0.1)
    assert set(np.unique(counts)) >= {4.0, 6.0} and np.allclose(np.diff(blocks.t_s), 0.1)
    _, summary = excitation_motion(sea, offset_s=0.0, drift_ppm=0.0, t_start=3.0, t_end=27.0)
    assert summary["roll"]["cutoff_hz"] is not None and summary["roll"]["cutoff_hz"] < 2.0
