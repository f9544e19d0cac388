"""Figures comparing the runs of a campaign (the paper's Figs. 7 and 9 style: reduction vs K_l).

Each figure uses the table's columns found by name (any column containing "swing_reduction",
such as ``fit.swing.theta1.swing_reduction_percent_measured``), so a quantity that
fit.json does not give simply leaves its figure out; failed runs are not plotted.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; a campaign may run on a headless cluster node

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.session import ANGLES  # noqa: E402

_MAX_SERIES = 4  # more lines than this on one axis are unreadable


def campaign_figures(table: pd.DataFrame) -> list[tuple[str, plt.Figure]]:
    """(title, figure) pairs for the successful runs; figures without data are omitted."""
    ok = table[table["status"] == "ok"] if "status" in table else table
    makers = (
        ("Swing reduction against K_l", lambda: _against_k_l(ok, "swing_reduction", "swing reduction (%)")),
        ("Settling time against K_l", lambda: _against_k_l(ok, "settling_time", "settling time (s)")),
        ("Fit % per run", lambda: _fit_percent(ok)),
        ("Image-acquisition error against fit residual", lambda: _error_vs_residual(ok)),
    )
    figures = []
    for title, make in makers:
        fig = make()
        if fig is not None:
            fig.suptitle(title)
            figures.append((title, fig))
    return figures


def _numeric(table: pd.DataFrame, token: str) -> list[str]:
    """Columns whose name contains ``token`` and that hold a number, theta1's first (ANGLES order)."""
    found = [c for c in table.columns if token in c
             and np.isfinite(pd.to_numeric(table[c], errors="coerce").to_numpy(float)).any()]
    rank = lambda c: (next((i for i, a in enumerate(ANGLES) if a in c), len(ANGLES)), c)  # noqa: E731
    return sorted(found, key=rank)[:_MAX_SERIES]


def _against_k_l(ok: pd.DataFrame, prefix: str, ylabel: str):
    """One series per matching column, one marker per sea state."""
    columns = _numeric(ok, prefix)
    if not columns or "k_l" not in ok:
        return None
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    sea = pd.to_numeric(ok.get("sea_state"), errors="coerce") if "sea_state" in ok else pd.Series(np.nan, ok.index)
    for col in columns:
        for state, rows in ok.groupby(sea.fillna(-1)):
            label = f"{col}, sea {int(state)}" if state >= 0 else col
            order = rows.sort_values("k_l")
            ax.plot(order["k_l"], order[col], "o-", label=label)
    ax.set_xlabel("K_l (s/rad)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _fit_percent(ok: pd.DataFrame):
    """Grouped bars: fit % of each angle, one group per run."""
    columns = [c for c in _numeric(ok, "fit_percent.") if c.startswith("fit_percent.")]
    if not columns:
        return None
    fig, ax = plt.subplots(figsize=(max(4.0, 0.8 * len(ok) + 2), 3.8))
    x = np.arange(len(ok))
    width = 0.8 / len(columns)
    for i, col in enumerate(columns):
        ax.bar(x + i * width, ok[col].to_numpy(float), width, label=col.split(".", 1)[1])
    ax.set_xticks(x + 0.4 - width / 2, ok["name"], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("fit (%)")
    ax.set_ylim(top=100)
    ax.legend(fontsize=7)
    return fig


def _error_vs_residual(ok: pd.DataFrame):
    """Per angle: the error budget's image-acquisition error against the fit RMSE (deg)."""
    fig, ax = plt.subplots(figsize=(4.5, 4.0))
    plotted = False
    for angle in ANGLES:
        err, res = f"image_error_deg.{angle}", f"rmse_deg.{angle}"
        if err in ok and res in ok:
            pair = ok[[res, err]].apply(pd.to_numeric, errors="coerce").dropna()
            if len(pair):
                ax.plot(pair[res], pair[err], "o", label=angle)
                plotted = True
    if not plotted:
        plt.close(fig)
        return None
    top = max(ax.get_xlim()[1], ax.get_ylim()[1])
    ax.plot([0, top], [0, top], "k:", lw=0.8, label="error = residual")
    ax.set_xlabel("fit residual RMSE (deg)")
    ax.set_ylabel("image-acquisition error (deg)")
    ax.legend(fontsize=7)
    return fig
