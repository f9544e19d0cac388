"""Swing metrics shared by the fit, the report and the studies (defined in docs/model.md),
the linearized normal modes and the mechanical energy."""

from __future__ import annotations

import numpy as np
from scipy.linalg import eigh

from pipeline.errors import InputError
from pipeline.model.geometry import rig_points, swing_direction_partials
from pipeline.model.params import ModelParams

DEFAULT_WINDOW_S = 10.0
DEFAULT_BAND_FRACTION = 0.1


def _check(t, angle_deg):
    t, a = np.asarray(t, float), np.asarray(angle_deg, float)
    if t.ndim != 1 or t.shape != a.shape or t.size < 2:
        raise InputError(f"metrics: t and angle must be 1-D of equal length >= 2, got {t.shape} and {a.shape}")
    ok = np.isfinite(a)
    return t[ok], a[ok]


def amplitude_window_s(t, window_s: float = DEFAULT_WINDOW_S) -> float:
    """The amplitudes' window: window_s, or half the record where that is shorter, so that the first
    and the last window never share samples (sweep 7: on a 10 s record both were the whole record,
    and every swing reduction read 0 %)."""
    t = np.asarray(t, float)
    return min(window_s, 0.5 * float(t[-1] - t[0])) if t.size else window_s


def initial_amplitude_deg(t, angle_deg, window_s: float = DEFAULT_WINDOW_S) -> float:
    """max |angle| over the first amplitude_window_s seconds (t (N,), angle (N,) deg); NaN without a finite sample."""
    t, a = _check(t, angle_deg)
    w = amplitude_window_s(t, window_s)
    return float(np.max(np.abs(a[t <= t[0] + w]))) if a.size else float("nan")


def late_amplitude_deg(t, angle_deg, window_s: float = DEFAULT_WINDOW_S) -> float:
    """max |angle| over the last amplitude_window_s seconds; NaN without a finite sample."""
    t, a = _check(t, angle_deg)
    w = amplitude_window_s(t, window_s)
    return float(np.max(np.abs(a[t >= t[-1] - w]))) if a.size else float("nan")


def swing_reduction_percent(t, angle_deg, window_s: float = DEFAULT_WINDOW_S) -> float:
    """100 (1 - late amplitude / initial amplitude), amplitudes = max |angle| over the first
    and the last amplitude_window_s seconds. NaN when the initial amplitude is zero."""
    a0 = initial_amplitude_deg(t, angle_deg, window_s)
    return float("nan") if a0 == 0.0 else 100.0 * (1.0 - late_amplitude_deg(t, angle_deg, window_s) / a0)


def settling_time_s(t, angle_deg, band_deg: float | None = None, fraction: float = DEFAULT_BAND_FRACTION,
                    window_s: float = DEFAULT_WINDOW_S) -> float:
    """Time from t[0] after which |angle| stays within the band for the rest of the record.

    band = band_deg if given, else fraction x the initial amplitude (first window_s). 0 when
    the angle never leaves the band; NaN when it is still outside at the last sample.
    """
    t, a = _check(t, angle_deg)
    if a.size == 0:  # an angle with no finite sample (a simulation that failed): nothing to measure
        return float("nan")
    band = band_deg if band_deg is not None else fraction * initial_amplitude_deg(t, a, window_s)
    outside = np.flatnonzero(np.abs(a) > band)
    if outside.size == 0:
        return 0.0
    if outside[-1] == a.size - 1:
        return float("nan")
    return float(t[outside[-1] + 1] - t[0])


def natural_frequencies(params: ModelParams) -> dict[str, np.ndarray]:
    """Undamped normal-mode angular frequencies (rad/s) linearized about rest, platform still.

    Returns {"in_plane": (2,) for (theta1, theta2), "out_of_plane": (2,) for (psi1, psi2)},
    ascending; (1,) each for a single pendulum. At rest u_theta = x and u_psi = y, so both
    planes have M = [[(m1+m2) L1^2, m2 L1 L2], [m2 L1 L2, m2 L2^2]] and
    K = g diag((m1+m2) L1, m2 L2); they differ only when the device's pulleys add stiffness,
    which this undamped free-swing linearization leaves out.
    """
    m1, L1, g = params.m1, params.L1, params.g
    if not params.is_double:
        w = np.array([np.sqrt(g / L1)])
        return {"in_plane": w, "out_of_plane": w.copy()}
    m2, L2 = params.m2, params.L2
    M = np.array([[(m1 + m2) * L1**2, m2 * L1 * L2], [m2 * L1 * L2, m2 * L2**2]])
    K = g * np.diag([(m1 + m2) * L1, m2 * L2])
    w = np.sqrt(eigh(K, M, eigvals_only=True))
    return {"in_plane": w, "out_of_plane": w.copy()}


def mechanical_energy(params: ModelParams, q, qd, A=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Kinetic + potential energy (N,) J for a fixed suspension point A; q, qd (N, 4)."""
    q, qd = np.atleast_2d(q), np.atleast_2d(qd)
    M, K = rig_points(A, q, params.L1, params.L2 if params.is_double else None)
    u1t, u1p = swing_direction_partials(q[:, 0], q[:, 1])
    v_M = params.L1 * (u1t * qd[:, :1] + u1p * qd[:, 1:2])
    energy = 0.5 * params.m1 * np.sum(v_M**2, axis=1) + params.m1 * params.g * M[:, 2]
    if params.is_double:
        u2t, u2p = swing_direction_partials(q[:, 2], q[:, 3])
        v_K = v_M + params.L2 * (u2t * qd[:, 2:3] + u2p * qd[:, 3:4])
        energy += 0.5 * params.m2 * np.sum(v_K**2, axis=1) + params.m2 * params.g * K[:, 2]
    return energy
