"""Platform motion on the camera clock: still, sinusoidal (paper Table 1) or a recorded log.

A PlatformMotion carries the compact encoding the numba kernel evaluates (nbkin.pose)
and numpy methods for the other stages: pose(t), point(p_S, t), point_kinematics.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.interpolate import CubicSpline, make_smoothing_spline

from pipeline.errors import DataError
from pipeline.model import nbkin
from pipeline.model.geometry import ship_to_world
from pipeline.platform_log import PlatformLog
from pipeline.session import Excitation

log = logging.getLogger(__name__)

_CHANNELS = ("roll", "pitch", "yaw", "surge", "sway", "heave")


@dataclass(frozen=True)
class PlatformMotion:
    """Encoded platform motion (see nbkin.py): clock (3,), msin (4,), breaks (k,), coefs (6, 4, k-1)."""

    clock: np.ndarray
    msin: np.ndarray
    breaks: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))
    coefs: np.ndarray = field(default_factory=lambda: np.zeros((6, 4, 1)))

    @property
    def kind(self) -> int:
        return int(self.clock[0])

    def encoded(self) -> tuple:
        """(clock, msin, breaks, coefs) for the kernel."""
        return self.clock, self.msin, self.breaks, self.coefs

    def pose_derivatives(self, t) -> np.ndarray:
        """(N, 3, 6): value, d/dt, d2/dt2 of roll, pitch, yaw (rad), surge, sway, heave (m) at t (N,)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty((t.size, 3, 6))
        for k, tk in enumerate(t):
            nbkin.pose(tk, self.clock, self.msin, self.breaks, self.coefs, out[k])
        return out

    def pose(self, t):
        """(roll, pitch, yaw) each (N,) rad and translation (N, 3) m at camera times t (N,)."""
        p = self.pose_derivatives(t)[:, 0, :]
        return p[:, 0], p[:, 1], p[:, 2], p[:, 3:6]

    def point(self, p_S, t) -> np.ndarray:
        """World position (N, 3) of the ship-frame point p_S (3,) at camera times t (N,)."""
        roll, pitch, yaw, trans = self.pose(t)
        return ship_to_world(p_S, roll, pitch, yaw, trans)

    def point_kinematics(self, p_S, t):
        """World position, velocity and acceleration, each (N, 3), of p_S (3,) at t (N,)."""
        ps = self.pose_derivatives(t)
        p = np.asarray(p_S, dtype=float)
        out = np.empty((3, ps.shape[0], 3))
        for k in range(ps.shape[0]):
            pw, r = nbkin.ship_point((p[0], p[1], p[2]), ps[k])
            out[0, k], out[1, k], out[2, k] = pw, nbkin.ship_point_vel(r, ps[k]), nbkin.ship_point_acc(r, ps[k])
        return out[0], out[1], out[2]

    def retimed(self, offset_s: float, drift_ppm: float) -> "PlatformMotion":
        """The same motion under another camera-to-platform clock mapping, t_platform = offset_s + (1 + drift) t
        (cheap: a log shares its spline; a sinusoid is shifted in time)."""
        return replace(self, clock=np.array([self.clock[0], offset_s, 1.0 + drift_ppm * 1e-6]))

    def covers(self, t_start: float, t_end: float) -> bool:
        """True unless this is a log whose span misses part of [t_start, t_end] (camera clock)."""
        if self.kind != nbkin.KIND_LOG:
            return True
        c0, c1 = self.camera_span()
        return bool(c0 <= t_start and t_end <= c1)

    def camera_span(self) -> tuple[float, float]:
        """The camera-clock interval the log spans ((-inf, inf) for a sinusoid or a still platform)."""
        if self.kind != nbkin.KIND_LOG:
            return -np.inf, np.inf
        offset, rate = self.clock[1], self.clock[2]
        return float((self.breaks[0] - offset) / rate), float((self.breaks[-1] - offset) / rate)


def still_motion() -> PlatformMotion:
    """A level, motionless platform."""
    return PlatformMotion(clock=np.array([nbkin.KIND_STILL, 0.0, 1.0]), msin=np.zeros(4))


def sinusoidal_motion(excitation: Excitation) -> PlatformMotion:
    """roll = A_r sin(2 pi t / T_r), pitch = A_p sin(2 pi t / T_p) (degrees and seconds in)."""
    e = excitation
    msin = np.array([np.radians(e.roll_amplitude_deg), 2 * np.pi / e.roll_period_s,
                     np.radians(e.pitch_amplitude_deg), 2 * np.pi / e.pitch_period_s])
    return PlatformMotion(clock=np.array([nbkin.KIND_SINE, 0.0, 1.0]), msin=msin)


def log_motion(platform_log: PlatformLog, offset_s: float = 0.0, drift_ppm: float = 0.0,
               lam: float | None = None) -> PlatformMotion:
    """A recorded log, sampled at t_platform = offset_s + (1 + drift_ppm 1e-6) t_camera.

    Each channel is a cubic smoothing spline (scipy make_smoothing_spline; lam None =
    generalized cross-validation), so A's acceleration is the derivative of a smooth
    curve rather than differentiated sample noise; lam = 0: the natural interpolating
    cubic (the smoothing spline's limit), for samples already denoised (fit_motion).
    Outside the log the end pose is held.
    """
    t = np.asarray(platform_log.t_s, float)
    if t.size < 5:
        raise DataError(f"{platform_log.path}: a platform log needs at least 5 rows to be interpolated")
    coefs = np.ascontiguousarray(np.stack([_channel_pieces(t, np.asarray(getattr(platform_log, name), float), lam)
                                           for name in _CHANNELS]))
    log.debug("platform log %s: %d samples, %.1f-%.1f s", platform_log.path, t.size, t[0], t[-1])
    return PlatformMotion(clock=np.array([nbkin.KIND_LOG, offset_s, 1.0 + drift_ppm * 1e-6]), msin=np.zeros(4),
                          breaks=np.ascontiguousarray(t), coefs=coefs)


def _channel_pieces(t: np.ndarray, y: np.ndarray, lam: float | None) -> np.ndarray:
    """(4, k-1) local cubic coefficients (highest power first) of the smoothing spline of y(t).

    make_smoothing_spline puts its knots at the samples, so on each interval the spline
    is one cubic: its Taylor coefficients at the left end are exact.
    """
    if np.ptp(y) == 0.0:  # a constant channel (e.g. no yaw column): the fit would be degenerate
        return np.vstack([np.zeros((3, t.size - 1)), np.full((1, t.size - 1), y[0])])
    if lam == 0.0:  # CubicSpline's own pieces: 3x faster than make_smoothing_spline's, for the fit's bootstrap
        return CubicSpline(t, y, bc_type="natural").c
    spl = make_smoothing_spline(t, y, lam=lam)
    left, mid = t[:-1], 0.5 * (t[:-1] + t[1:])
    return np.vstack([spl(mid, 3) / 6.0, spl(left, 2) / 2.0, spl(left, 1), spl(left)])
