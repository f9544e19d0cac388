"""The campaign table: one row per run from its results artifacts, written as CSV and HTML.

A row holds the session's identity (name, sea state, K_l, antiswing on/off), the run's
status and one-line error, and flattened results: ``param.<NAME>`` (fitted value) and
``param.<NAME>.std`` from fit.json's parameters, ``fit_percent.<ANGLE>`` and
``rmse_deg.<ANGLE>`` from its metrics, every other number in fit.json under ``fit.`` and
its dotted key (``fit.swing.theta1.swing_reduction_percent_measured``, ``fit.nfev``, ...), and
``image_error_deg.<ANGLE>`` from error_budget.json. The producers' key names beyond the
contract may change, so a key that is absent is a NaN cell, never an error.
"""

from __future__ import annotations

import base64
import html
import io
import json
import logging
import math
from pathlib import Path

import pandas as pd

from pipeline.errors import InputError
from pipeline.io_utils import write_csv_atomic, write_text_atomic
from pipeline.session import ANGLES, load_session

log = logging.getLogger(__name__)

LEADING = ["name", "status", "error", "sea_state", "k_l", "antiswing", "session", "results", "seconds", "warnings"]
# Columns that differ between two runs of the same session (where it was written, timing,
# e.g. fit.json's wall_s): left out when tables of the same campaign are compared.
RUN_SPECIFIC = ("results", "seconds", "wall_s")


def run_specific(columns) -> list[str]:
    """The columns named, or ending in ``.``-separated parts, as in RUN_SPECIFIC."""
    return [c for c in columns if c.rsplit(".", 1)[-1] in RUN_SPECIFIC]


def run_row(session_path: Path, results: Path, summary: dict) -> dict:
    """The row of a finished run: session identity, summary, flattened fit and error budget."""
    row = _identity(session_path, results)
    row.update(status="ok", error="", warnings=len(summary.get("warnings", [])),
               seconds=round(sum(s.get("seconds", 0.0) for s in summary.get("stages", [])), 3))
    failed = [s["name"] for s in summary.get("stages", []) if s.get("status") == "failed"]
    if failed:  # a non-essential stage failed: the run is usable, say what is missing
        row["error"] = "stage(s) failed: " + ", ".join(failed)
    row.update(fit_columns(_read_json(results / "fit.json")))
    row.update(budget_columns(_read_json(results / "error_budget.json")))
    return row


def failed_row(session_path: Path, results: Path, error: str) -> dict:
    """The row of a run that stopped: as much identity as the session gives, and the error."""
    row = _identity(session_path, results)
    row.update(status="failed", error=error.splitlines()[0] if error else "failed")
    return row


def _identity(session_path: Path, results: Path) -> dict:
    """name, sea state, K_l, antiswing from session.toml; NaN where it cannot be read."""
    row = {"name": Path(session_path).resolve().name, "session": str(session_path), "results": str(results),
           "sea_state": math.nan, "k_l": math.nan, "antiswing": math.nan}
    try:
        session = load_session(session_path)
    except InputError:  # the failure itself is reported by the caller
        return row
    sea = session.simulation.excitation.sea_state
    row.update(name=session.name or row["name"], sea_state=sea if sea is not None else math.nan,
               k_l=session.antiswing.k_l if session.antiswing.enabled else 0.0,
               antiswing=bool(session.antiswing.enabled))
    return row


def _read_json(path: Path) -> dict:
    """A results JSON, or {} when it is absent or unreadable (its cells become NaN)."""
    if not path.exists():
        return {}
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable (%s); its columns are left empty", path, exc)
        return {}


def fit_columns(fit: dict) -> dict:
    """fit.json flattened: parameters, metrics per angle, and every other number by dotted key."""
    cols: dict[str, float] = {}
    for name, p in (fit.get("parameters") or {}).items():
        p = p if isinstance(p, dict) else {"value": p}
        cols[f"param.{name}"] = _number(p.get("value"))
        if p.get("free", True):
            cols[f"param.{name}.std"] = _number(p.get("std"))
    metrics = fit.get("metrics") or {}
    for angle in ANGLES:
        m = metrics.get(angle) or {}
        cols[f"fit_percent.{angle}"] = _number(m.get("fit_percent"))
        cols[f"rmse_deg.{angle}"] = _number(m.get("rmse_deg"))
    for key, value in fit.items():  # prefixed: fit.json's own "status" (the optimizer's) must not clash
        if key not in ("parameters", "metrics"):
            cols.update(_flatten(value, f"fit.{key}"))
    return cols


def budget_columns(budget: dict) -> dict:
    """error_budget.json's total image-acquisition error per angle (deg)."""
    per_angle = budget.get("angles") or {}
    return {f"image_error_deg.{a}": _number((per_angle.get(a) or {}).get("total_deg")) for a in ANGLES}


def _flatten(value, prefix: str) -> dict:
    """Numeric leaves of nested dicts under dotted keys; strings and lists are left out."""
    if isinstance(value, dict):
        out = {}
        for key, sub in value.items():
            out.update(_flatten(sub, f"{prefix}.{key}"))
        return out
    if isinstance(value, bool) or not isinstance(value, (int, float)) and value is not None:
        return {}
    return {prefix: _number(value)}


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def order_columns(table: pd.DataFrame) -> pd.DataFrame:
    """Identity and status first, then the result columns alphabetically (stable across runs)."""
    lead = [c for c in LEADING if c in table]
    return table[lead + sorted(c for c in table.columns if c not in lead)]


def write_table(table: pd.DataFrame, out: Path) -> None:
    """OUT/campaign.csv and a self-contained OUT/campaign.html (figures as base64 PNG)."""
    from pipeline.campaign_figures import campaign_figures

    out = Path(out)
    write_csv_atomic(out / "campaign.csv", table)
    figures = "".join(f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{_png(fig)}">'
                      f"<figcaption>{html.escape(title)}</figcaption></figure>"
                      for title, fig in campaign_figures(table))
    failed = int((table["status"] != "ok").sum()) if len(table) else 0
    body = (f"<h1>Campaign: {len(table)} runs, {failed} failed</h1>{figures}"
            + table.to_html(index=False, na_rep="", float_format=lambda x: f"{x:.4g}", classes="runs"))
    write_text_atomic(out / "campaign.html", _PAGE.format(body=body))
    log.info("campaign table written to %s (campaign.csv, campaign.html)", out)


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>Campaign</title>
<style>body{{font-family:sans-serif;margin:1em}} figure{{display:inline-block;margin:0.5em}}
table.runs{{border-collapse:collapse;font-size:0.8em}} table.runs td,table.runs th{{border:1px solid #ccc;padding:2px 4px}}
</style></head><body>{body}</body></html>
"""
