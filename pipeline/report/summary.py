"""The report's first section: the numbers a validation report quotes, each with where it comes from.

Every line is read from the artifacts (fit.json, error_budget.json, alignment.json, angles.csv);
one that is missing is left out, so the summary never states more than the sections below show.
"""

from __future__ import annotations

import html

import numpy as np

from pipeline.align import FAR_CLOCK_STD_RATIO
from pipeline.report.artifacts import Results
from pipeline.report.cells import LABEL, fmt, pm
from pipeline.session import Session


def summary_section(session: Session, res: Results):
    """(id, title, html): a list of the run's headline results."""
    items = [_record(res), _fit(res), _device(session, res), _budget(res), _clock(res)]
    items = [i for i in items if i]
    body = "<ul class=\"summary\">" + "".join(f"<li>{i}</li>" for i in items) + "</ul>" if items else (
        '<p class="na">No results to summarise yet.</p>')
    return "summary", "Summary", body


def _record(res: Results) -> str:
    if res.angles is None or not len(res.angles):
        return ""
    t = res.angles["t_s"].to_numpy(float)
    measured = (res.angles["status"].astype(str) == "measured").mean() if "status" in res.angles else np.nan
    return (f"<strong>Record:</strong> {fmt(t[-1] - t[0])} s, {len(t)} frame times, {fmt(100 * measured)} % measured "
            f"by at least one camera; angles measured: {', '.join(LABEL[a] for a in res.measured_angles())}.")


def _fit(res: Results) -> str:
    metrics = {a: m for a, m in ((res.fit or {}).get("metrics") or {}).items() if m}
    if not metrics:
        return ""
    cells = ", ".join(f"{LABEL.get(a, a)} {fmt(m.get('fit_percent'))} % (RMSE {fmt(m.get('rmse_deg'), 2)}°)"
                      for a, m in metrics.items())
    return f"<strong>Model fit</strong> (fit %, section 7): {cells}."


def _device(session: Session, res: Results) -> str:
    """K_l as fitted against the session's value, and the swing reduction measured vs simulated."""
    if not session.antiswing.enabled or res.fit is None:
        return ""
    k_l = (res.fit.get("parameters") or {}).get("antiswing.k_l") or {}
    text = "<strong>Anti-swing device:</strong> "
    if k_l.get("free"):
        value, std = pm(k_l.get("value"), k_l.get("std"))
        text += f"K_l fitted {value} ± {std} s/rad (session.toml {session.antiswing.k_l:g}); "
    swing = res.fit.get("swing") or {}
    cells = ", ".join(f"{LABEL.get(a, a)} {fmt(s.get('swing_reduction_percent_measured'))} / "
                      f"{fmt(s.get('swing_reduction_percent_simulated'))} %" for a, s in swing.items() if s)
    return text + (f"swing reduction measured / simulated {cells}." if cells else "")


def _budget(res: Results) -> str:
    b = res.error_budget
    resid = (b or {}).get("fit_residual_rms_deg") or {}
    if not b or not resid:
        return ""
    cells = ", ".join(f"{LABEL.get(a, a)} {fmt(v['total_deg'], 2)}° / {fmt(resid.get(a), 2)}°"
                      for a, v in b["angles"].items() if resid.get(a))
    return (f"<strong>Image-acquisition error</strong> against the fit residual (RMS, section 10): {cells}. Where the "
            "first is the larger, the whole sim-vs-experiment gap is within what the camera chain explains.")


def _clock(res: Results) -> str:
    a = res.alignment or {}
    if a.get("method") in (None, "none"):
        return ""
    drift, drift_std = pm(a.get("drift_ppm"), a.get("drift_std_ppm"))
    mid, mid_std = a.get("clock_difference_mid_s"), a.get("offset_std_mid_s")
    if mid is not None and mid_std and (a.get("offset_std_s") or 0.0) > FAR_CLOCK_STD_RATIO * mid_std:
        # offset_s refers to camera time 0, far from a clock counting from an epoch: quote where the record is
        value, std = pm(mid, mid_std)
        offset = f"t_platform − t_camera {value} ± {std} s at the record's middle"
    else:
        value, std = pm(a.get("offset_s"), a.get("offset_std_s"))
        offset = f"offset {value} ± {std} s"
    return (f"<strong>Clock</strong> ({html.escape(str(a.get('method')))}): {offset}, drift "
            f"{drift} ± {drift_std} ppm.")
