"""Goodness of fit as System Identification users read it: fit %, residual whiteness, swing metrics.

fit_percent = 100 (1 - ||y - y_hat|| / ||y - mean y||) (MATLAB's NRMSE fit, the contract's
definition). Whiteness: the residual's normalised autocorrelation at lags 1..max_lag
against the 99 % band +-2.576/sqrt(N) of white noise. Swing reduction and settling time
come from pipeline.model.metrics, applied identically to measurement and simulation.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.metrics import settling_time_s, swing_reduction_percent

BAND_Z_99 = 2.576


def angle_metrics(y: np.ndarray, y_hat: np.ndarray) -> dict:
    """rmse_deg, fit_percent, max_abs_deg (largest |y - y_hat|) of one angle; y, y_hat (N,) deg, finite."""
    err = y - y_hat
    spread = np.linalg.norm(y - y.mean())
    fit = 100.0 * (1.0 - np.linalg.norm(err) / spread) if spread > 0 else float("nan")
    return {"rmse_deg": float(np.sqrt(np.mean(err**2))), "fit_percent": float(fit),
            "max_abs_deg": float(np.max(np.abs(err)))}


def whiteness(residual: np.ndarray, max_lag: int = 40) -> dict:
    """Autocorrelation of a residual (N,) at lags 1..max_lag, the 99 % band and the fraction inside it."""
    r = residual - residual.mean()
    n = r.size
    max_lag = int(min(max_lag, n - 2))
    denom = float(r @ r)
    acf = np.array([float(r[:-k] @ r[k:]) / denom for k in range(1, max_lag + 1)]) if denom > 0 else np.zeros(max_lag)
    band = BAND_Z_99 / np.sqrt(n)
    return {"lags": list(range(1, max_lag + 1)), "acf": acf.tolist(), "band_99": float(band),
            "fraction_inside": float(np.mean(np.abs(acf) <= band)) if max_lag > 0 else float("nan")}


def swing_metrics(t: np.ndarray, measured: np.ndarray, simulated: np.ndarray) -> dict:
    """Swing reduction (%) and settling time (s) of measurement and simulation; t, both (N,) deg."""
    out = {}
    for label, angle in (("measured", measured), ("simulated", simulated)):
        out[f"swing_reduction_percent_{label}"] = swing_reduction_percent(t, angle)
        out[f"settling_time_s_{label}"] = settling_time_s(t, angle)
    return out
