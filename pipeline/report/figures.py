"""The report's matplotlib figures (Agg), each returned as a PNG data URI to embed in the HTML.

The overlay figures follow the paper's Fig. 11/12: one panel per angle, time (s) against
angle (°), the experiment as a solid line (here with its ±1σ band) and the simulation dashed.
"""

from __future__ import annotations

import base64
import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402

MEASURED, SIMULATED, BAND = "#1f77b4", "#d62728", "#9ecae1"
STYLE = {"font.family": "serif", "font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "axes.linewidth": 0.8,
         "legend.frameon": False, "figure.dpi": 150}  # 150 dpi: sharp in a printed (A4) report


def to_data_uri(fig, tight: bool = True) -> str:
    """Render a figure as a base64 PNG data URI and close it; tight=False keeps the figure's own size."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight" if tight else None)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def overlay_figure(t: np.ndarray, y: np.ndarray, std: np.ndarray, t_sim: np.ndarray | None,
                   y_sim: np.ndarray | None, title: str) -> str:
    """One Fig. 11/12 panel: measured (N,) with ±std band (N,) and simulated (M,) against time.

    The measured line is drawn wide and light under a thin dashed simulation, so both stay visible
    where they agree to a line's width; every panel has the same size (no tight crop), so a grid of
    them lines up."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.2, 3.0), layout="constrained")
        ax.fill_between(t, y - std, y + std, color=BAND, lw=0, label="measured ±1σ")
        ax.plot(t, y, color=MEASURED, lw=2.2, alpha=0.55, label="measured")
        if t_sim is not None:
            ax.plot(t_sim, y_sim, color=SIMULATED, lw=0.9, ls="--", label="simulated")
        ax.set(xlabel="Time (s)", ylabel="Angle (°)", title=title)
        fig.legend(loc="outside lower center", ncol=3, fontsize=8)
        return to_data_uri(fig, tight=False)


def platform_figure(t: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> str:
    """Platform roll and pitch (N,) in degrees against camera time (N,)."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(7.5, 2.4))
        ax.plot(t, roll, lw=1.0, label="roll")
        ax.plot(t, pitch, lw=1.0, label="pitch")
        ax.set(xlabel="Camera time (s)", ylabel="Angle (°)", title="Platform motion (aligned log)")
        ax.legend(loc="best")
        return to_data_uri(fig)


def residual_figure(t: np.ndarray, r: dict[str, np.ndarray], max_lag_s: float = 5.0) -> str:
    """Residuals (measured − simulated) per angle {name: (N,)} and their autocorrelation."""
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(len(r), 2, figsize=(8.5, 1.9 * len(r)), squeeze=False,
                                 gridspec_kw={"width_ratios": [2.2, 1]})
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        for (name, y), (ax_t, ax_c) in zip(r.items(), axes):
            ax_t.plot(t, y, lw=0.8, color=MEASURED)
            ax_t.axhline(0, color="k", lw=0.6)
            ax_t.set(ylabel=f"{name} (°)")
            lags, acf = autocorrelation(y, max(1, int(max_lag_s / dt)))
            ax_c.bar(lags * dt, acf, width=dt, color="#777")
            bound = 1.96 / np.sqrt(max(1, np.isfinite(y).sum()))
            ax_c.axhspan(-bound, bound, color=BAND, alpha=0.5, lw=0)
            ax_c.set(ylim=(-1, 1), ylabel="autocorr.")
        axes[-1, 0].set_xlabel("Time (s)")
        axes[-1, 1].set_xlabel("Lag (s)")
        axes[0, 0].set_title("Residual, measured − simulated")
        axes[0, 1].set_title("Autocorrelation (95 % white-noise band)")
        fig.tight_layout()
        return to_data_uri(fig)


def autocorrelation(y: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample autocorrelation of y (N,), NaN samples treated as missing: lags (L,), acf (L,)."""
    y = np.asarray(y, float)
    ok = np.isfinite(y)
    z = np.where(ok, y - (y[ok].mean() if ok.any() else 0.0), 0.0)
    var = float((z ** 2).sum())
    lags = np.arange(0, min(max_lag, y.size - 1) + 1)
    if var == 0.0:
        return lags, np.zeros(lags.size)
    return lags, np.array([(z[: y.size - k] * z[k:]).sum() / var for k in lags])


def budget_figure(budget: dict, labels: list[str] | None = None) -> str:
    """Error budget per angle: imaging-chain total next to the fit residual RMS (deg), bars by source
    (those that are zero on every angle left out); labels: the angles' names on the axis."""
    angles = list(budget["angles"])
    labels = labels or angles
    sources = [s for s in dict.fromkeys(s for a in angles for s in budget["angles"][a]["sources"])
               if any(budget["angles"][a]["sources"].get(s) for a in angles)]
    resid = budget.get("fit_residual_rms_deg") or {}
    with plt.rc_context(STYLE):
        fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(9.0, 2.8))
        x = np.arange(len(angles))
        w = 0.8 / max(1, len(sources))
        for i, s in enumerate(sources):
            ax_s.bar(x + (i - (len(sources) - 1) / 2) * w, [budget["angles"][a]["sources"].get(s) or 0 for a in angles],
                     width=w, label=s.replace("_", " "))
        ax_s.set(xticks=x, xticklabels=labels, ylabel="RMS error (°)", title="Imaging-chain error by source")
        ax_s.legend(fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.12))
        ax_t.bar(x - 0.2, [budget["angles"][a]["total_deg"] for a in angles], 0.4, label="imaging chain (total)")
        ax_t.bar(x + 0.2, [resid.get(a) or np.nan for a in angles], 0.4, color=SIMULATED, label="fit residual RMS")
        ax_t.set(xticks=x, xticklabels=labels, ylabel="RMS (°)", title="Imaging chain against the fit residual")
        ax_t.legend(fontsize=8, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.12))
        fig.tight_layout()
        return to_data_uri(fig)
