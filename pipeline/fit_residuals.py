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
BANDWIDTH_FACTOR = 4  # Newey-West bandwidth / first lag of insignificant residual autocorrelation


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


def coloured_covariance(jac: np.ndarray, fun: np.ndarray, series: np.ndarray, dof: int) -> tuple[np.ndarray, dict]:
    """Parameter covariance (p, p) that allows for coloured residuals (Newey-West, Bartlett kernel).

    jac (M, p) and fun (M,) are the robust-scaled Jacobian and residuals at the solution,
    rows in time order; series (M,) tells which angle each row belongs to. The plain
    (J^T J)^-1 s^2 assumes independent residuals; when model or reconstruction error
    dominates they are strongly autocorrelated (the effective number of independent
    samples is far below M) and that std is several times too small. Here the score
    covariance sums the lagged cross-products of each angle's scores J_i r_i up to its
    bandwidth: BANDWIDTH_FACTOR times the lag at which that angle's residual autocorrelation first falls
    inside the white-noise 99 % band, at most a fifth of its samples. Returns the
    covariance (never below the plain one, element-wise on the diagonal) and a summary:
    bandwidth (samples) per series and the std ratio to the plain estimate per parameter.
    """
    bread = np.linalg.pinv(jac.T @ jac)
    plain = bread * (float(fun @ fun) / max(dof, 1))
    scores = jac * fun[:, None]
    meat = np.zeros_like(bread)
    bandwidths = {}
    for label in np.unique(series):
        rows = series == label
        g, r = scores[rows], fun[rows]
        lag = _bandwidth(r)
        bandwidths[int(label)] = lag
        meat += g.T @ g
        for k in range(1, lag + 1):
            cross = g[k:].T @ g[:-k]
            meat += (1.0 - k / (lag + 1.0)) * (cross + cross.T)
    m = jac.shape[0]
    cov = bread @ meat @ bread * (m / max(dof, 1))
    diag = np.maximum(np.diag(cov), np.diag(plain))
    scale = np.sqrt(diag / np.maximum(np.diag(cov), 1e-300))
    cov = cov * np.outer(scale, scale)
    ratio = np.sqrt(diag / np.maximum(np.diag(plain), 1e-300))
    return cov, {"bandwidth_samples": bandwidths, "std_ratio_to_white": ratio.tolist()}


def _bandwidth(r: np.ndarray) -> int:
    """BANDWIDTH_FACTOR times the first lag where the autocorrelation of r (n,) is inside the 99 % white band, <= n / 5."""
    r = r - r.mean()
    n, denom = r.size, float(r @ r)
    cap = max(n // 5, 0)
    if denom == 0.0 or cap == 0:
        return 0
    band = BAND_Z_99 / np.sqrt(n)
    for k in range(1, cap + 1):
        if float(r[:-k] @ r[k:]) / denom <= band:
            return min(BANDWIDTH_FACTOR * (k - 1), cap)
    return cap


def minima_spread(offsets: np.ndarray, cost_excess: np.ndarray, c2: float) -> tuple[np.ndarray, np.ndarray]:
    """The covariance (n, n) that other local minima add about the reported one, and their weights (k,).

    offsets (k, n): each minimum's parameters minus the reported one's, the first row that
    minimum itself (zeros); cost_excess (k,): each least-squares cost (0.5 sum r^2) minus the
    reported one's (negative for a lower minimum the fit did not report). The minima are a mixture weighted by exp(-dcost / c2):
    with coloured residuals a cost difference overstates the log-likelihood one by the
    squared ratio of the coloured to the white std, c2. Their weighted second moment about
    the reported minimum is the spread (each minimum's own curvature taken as the reported one's).
    """
    weights = np.exp(-np.asarray(cost_excess, float) / c2)
    return (offsets.T * weights) @ offsets / weights.sum(), weights
