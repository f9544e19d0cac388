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
    assert np.median(np.diff(motion.breaks)) == pytest.approx(0.1) and np.diff(motion.breaks).min() > 0.05  # knots every 0.1 s
