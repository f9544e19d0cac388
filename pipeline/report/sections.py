"""The report's sections, each ``(session, results) -> (id, title, html)``; a missing artifact
makes its section say "not available" and why (docs/outputs.md lists the sections)."""

from __future__ import annotations

import html
import numbers

import numpy as np
import pandas as pd

from pipeline.errors import DataError
from pipeline.frames import inter_frame_codec
from pipeline.report import figures
from pipeline.report.artifacts import Results, residuals
from pipeline.model.metrics import DEFAULT_BAND_FRACTION, DEFAULT_WINDOW_S, settling_time_s, swing_reduction_percent
from pipeline.session import Session

TITLES = {"theta1": "(a) In-plane swing, primary pendulum θ1", "theta2": "(b) In-plane swing, secondary pendulum θ2",
          "psi1": "(c) Out-of-plane swing, primary pendulum ψ1", "psi2": "(d) Out-of-plane swing, secondary pendulum ψ2"}
PANEL_ORDER = ("theta1", "theta2", "psi1", "psi2")


def fmt(x, digits: int = 3) -> str:
    """A number for a table cell: NaN/None as an en dash, others to ``digits`` significant figures."""
    if x is None or (isinstance(x, numbers.Real) and not np.isfinite(x)):
        return "–"
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return html.escape(str(x))
    if isinstance(x, numbers.Integral) or (float(x).is_integer() and abs(x) < 1e6):
        return f"{int(x)}"  # counts (frames, detections) in full, never as 1e+03
    return f"{x:.{digits}g}"


def table(headers: list[str], rows: list[list], cls: str = "") -> str:
    """An HTML table; cells are formatted with :func:`fmt` unless already str (then escaped)."""
    cell = lambda v: html.escape(v) if isinstance(v, str) else fmt(v)  # noqa: E731
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def not_available(what: str, why: str) -> str:
    return f'<p class="na"><strong>{html.escape(what)} not available:</strong> {html.escape(why)}</p>'


def figure(uri: str, caption: str) -> str:
    return f'<figure><img src="{uri}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>'


def session_section(session: Session, res: Results):
    rig = session.rig
    rows = [["m1, hook mass", f"{rig.hook_mass_kg:g} kg"], ["L1, main cable", f"{rig.main_cable_m:g} m"],
            ["A, suspension point (ship frame)", _vec(rig.suspension_point_m)]]
    if rig.is_double:
        rows[1:1] = [["m2, payload mass", f"{rig.payload_mass_kg:g} kg"]]
        rows.append(["L2, link cable", f"{rig.link_cable_m:g} m"])
    if rig.pulleys is not None:
        rows += [[f"pulley {n}", _vec(getattr(rig.pulleys, n))] for n in "CJQ"]
    rows.append(["damping θ1, ψ1, θ2, ψ2", ", ".join(f"{c:g}" for c in rig.damping.as_array()) + " N m s/rad"])
    a = session.antiswing
    rows.append(["anti-swing device", f"K_l = {a.k_l:g} s/rad, pretension {a.pretension_n:g} N, law '{a.law}'"
                 if a.enabled else "off (free swing)"])
    cams = [[c.name, c.source.name, fmt(c.exposure_s), "yes" if c.timestamps else "no (nominal interval)"]
            for c in session.cameras]
    marks = [[m.name, m.role, m.appearance, fmt(m.radius_m)] for m in session.markers]
    body = (f'<p>Session <strong>{html.escape(session.name)}</strong> in <code>{html.escape(str(session.path))}</code>; '
            f'{"double" if rig.is_double else "single"} pendulum; nominal frame interval {session.frame_interval_s:g} s. '
            f'{html.escape(session.notes)}</p>'
            + '<div class="two">' + table(["rig", "value"], rows) + "<div>"
            + table(["camera", "source", "exposure (s)", "timestamps"], cams)
            + table(["marker", "role", "appearance", "radius (m)"], marks) + "</div></div>")
    return "session", "Session and rig", body


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in np.asarray(v, float)) + "] m"


def calibration_section(session: Session, res: Results):
    if not res.calibrations:
        return "calibration", "Calibration quality", not_available("Calibration", "; ".join(
            v for k, v in res.missing.items() if k.startswith("calibration")) or "no calibration files")
    rows, extras = [], []
    for name, cal in res.calibrations.items():
        K = np.asarray(cal.K)
        rows.append([name, f"{cal.image_size[0]}×{cal.image_size[1]}", K[0, 0], K[1, 1], K[0, 2], K[1, 2],
                     ", ".join(f"{d:.3g}" for d in cal.dist), _vec(cal.centre_W), cal.rms_px])
        quality = cal.extra.get("quality")
        if isinstance(quality, dict):
            extras += [[name, str(k), _quality_value(v)] for k, v in quality.items()]
    body = table(["camera", "image", "fx (px)", "fy (px)", "cx (px)", "cy (px)", "k1 k2 p1 p2 k3",
                  "centre in world", "reprojection RMS (px)"], rows)
    body += table(["camera", "quality item", "value"], extras) if extras else (
        '<p class="note">No detailed quality report in the calibration files; the reprojection RMS is shown.</p>')
    return "calibration", "Calibration quality", body


def _quality_value(v) -> str:
    """A quality-report item as one readable cell: dicts of numbers summarised, lists joined."""
    if isinstance(v, dict):
        nums = {k: x for k, x in v.items() if isinstance(x, numbers.Real)}
        if len(nums) > 10:  # per-image errors: a summary, not a wall of numbers
            worst = max(nums, key=nums.get)
            return f"{len(nums)} values, median {fmt(float(np.median(list(nums.values()))))}, max {fmt(nums[worst])} ({worst})"
        return ", ".join(f"{k} {fmt(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)) and v and all(isinstance(r, (list, tuple)) for r in v):
        # a matrix (the intrinsics' 9 x 9 covariance): its shape, not 81 numbers; the std row above has its diagonal
        return f"{len(v)} × {len(v[0])} matrix (in the calibration JSON)"
    if isinstance(v, (list, tuple)):
        return "; ".join(map(str, v)) if v else "none"
    return fmt(v) if isinstance(v, numbers.Real) else str(v)


def tracking_section(session: Session, res: Results):
    if res.tracks is None:
        return "tracking", "Tracking statistics", not_available("Tracking", res.missing.get("tracks.csv", ""))
    rows = []
    for (cam, marker), g in res.tracks.groupby(["camera", "marker"], sort=True):
        counts = g["status"].astype(str).value_counts()
        n_gaps, longest = _gaps(g.sort_values("frame")["status"].astype(str).to_numpy() != "ok")
        rows.append([str(cam), str(marker), len(g), int(counts.get("ok", 0)), int(counts.get("rejected", 0)),
                     int(counts.get("missing", 0)), n_gaps, longest])
    drops = [[str(cam), int(g["frame"].max() - g["frame"].min() + 1 - g["frame"].nunique())]
             for cam, g in res.tracks.groupby("camera")]
    body = table(["camera", "marker", "frames", "ok", "rejected", "missing", "gaps", "longest gap (frames)"], rows)
    body += table(["camera", "dropped frames (counter gaps)"], drops)
    if res.angles is not None and "status" in res.angles:
        st = res.angles["status"].astype(str).value_counts()
        body += (f'<p>angles.csv: {len(res.angles)} rows, {int(st.get("measured", 0))} measured, '
                 f'{int(st.get("bridged", 0))} bridged by the filter (no camera saw the markers).</p>')
    return "tracking", "Tracking statistics", body


def _gaps(bad: np.ndarray) -> tuple[int, int]:
    """Number of runs of True in bad (N,) and the longest run's length."""
    edges = np.diff(np.concatenate([[0], bad.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int(starts.size), int((ends - starts).max()) if starts.size else 0


def alignment_section(session: Session, res: Results):
    if res.alignment is None:
        return "alignment", "Clock alignment", not_available("Alignment", res.missing.get("alignment.json", ""))
    a = res.alignment
    rows = [["method", str(a.get("method"))], ["offset (s)", _pm(a.get("offset_s"), a.get("offset_std_s"))],
            ["drift (ppm)", _pm(a.get("drift_ppm"), a.get("drift_std_ppm"))], ["quality (0–1)", a.get("quality")]]
    body = table(["alignment", "value"], rows) + '<p class="note">t_platform = offset + (1 + drift·1e-6) · t_camera.</p>'
    al = res.aligned
    if a.get("method") == "none":
        body += '<p class="note">No platform log: the platform is taken as still.</p>'
    elif al is not None and {"roll_deg", "pitch_deg"} <= set(al.columns):
        t = al["t_s"].to_numpy(float)
        body += figure(figures.platform_figure(t, al["roll_deg"].to_numpy(float), al["pitch_deg"].to_numpy(float)),
                       "Platform roll and pitch on the camera clock after alignment.")
    return "alignment", "Clock alignment", body


def _pm(value, std) -> str:
    return "–" if value is None else f"{value:.4g} ± {fmt(std)}"


def overlay_section(session: Session, res: Results):
    title = "Measured vs simulated swing (Fig. 11/12 style)"
    if res.angles is None:
        return "overlay", title, not_available("The overlay", res.missing.get("angles.csv", ""))
    t = res.angles["t_s"].to_numpy(float)
    sim = res.simulation
    figs = []
    for a in (p for p in PANEL_ORDER if p in res.measured_angles()):
        y = res.angles[f"{a}_deg"].to_numpy(float)
        std = res.angles.get(f"{a}_std_deg", pd.Series(np.zeros_like(y))).to_numpy(float)
        ts, ys = (sim["t_s"].to_numpy(float), sim[f"{a}_deg"].to_numpy(float)) if sim is not None else (None, None)
        figs.append(figure(figures.overlay_figure(t, y, std, ts, ys, TITLES[a]), TITLES[a]))
    body = '<div class="grid">' + "".join(figs) + "</div>"
    if sim is None:
        body = not_available("The simulated curves", res.missing.get("simulation.csv", "")) + body
    return "overlay", title, body


def fit_section(session: Session, res: Results):
    if res.fit is None:
        return "fit", "Fitted parameters and metrics", not_available("The fit", res.missing.get("fit.json", ""))
    params = [[name, p.get("value"), p.get("std") if p.get("free") else None, _bounds(p.get("bounds")),
               "free" if p.get("free") else "fixed"]
              for name, p in res.fit.get("parameters", {}).items()]
    metrics = [[a, m.get("rmse_deg"), m.get("fit_percent"), m.get("max_abs_deg")]
               for a, m in res.fit.get("metrics", {}).items() if m]  # null: an angle not measured
    body = table(["parameter (session.toml key)", "value", "std (1σ)", "bounds", ""], params)
    body += table(["angle", "RMSE (°)", "fit (%)", "max |error| (°)"], metrics)
    offsets = [[a, o.get("value"), o.get("std"), o.get("prior_std")]
               for a, o in (res.fit.get("measurement_offsets") or {}).items()]
    if offsets:
        body += table(["angle", "measurement offset (°)", "std (1σ)", "prior std (calibration)"], offsets)
    lags = [[a, *(1e3 * v if v is not None else None for v in (g.get("value_s"), g.get("std_s"), g.get("prior_std_s")))]
            for a, g in (res.fit.get("measurement_lags") or {}).items()]
    if lags:
        body += table(["angle", "measurement lag (ms)", "std (1σ)", "prior std (inter-frame video)"], lags)
    body += ('<p class="note">fit % = 100 · (1 − ‖y − ŷ‖ / ‖y − mean y‖), ŷ the simulation plus the measurement '
             f'offset (the calibration\'s constant error per angle){" and lag" if lags else ""}. '
             f'Std: {res.fit.get("std_method", "–")}.'
             f'{_minima_note(res.fit)}</p>')
    return "fit", "Fitted parameters and metrics", body + _codec_caution(session)


def _minima_note(fit: dict) -> str:
    """A sentence on the other local minima the fit's restarts found, '' when there were none."""
    costs = ((fit.get("std_detail") or {}).get("minima") or {}).get("costs") or []
    if len(costs) < 2:
        return ""
    others = ", ".join(f"{c - costs[0]:+.3g}" for c in costs[1:])
    return (f" The restarts found {len(costs) - 1} other local minimum(s) (cost {others} against the reported "
            "one); the std includes their spread (docs/fit.md).")


def _codec_caution(session: Session) -> str:
    """A caution paragraph when some camera's video predicts frames from earlier ones, else ''."""
    try:
        codecs = {c.name: inter_frame_codec(c) for c in session.cameras}
    except DataError:
        return ""
    named = [f"{name} ({html.escape(codec)})" for name, codec in codecs.items() if codec]
    if not named:
        return ""
    return ('<p class="caution">Caution: ' + ", ".join(named) + " recorded with inter-frame video compression. "
            "Its predicted frames make tracked centres lag the motion by up to a few ms, differently per marker, "
            "and the fit reads a relative lag of hook and payload as damping. The pipeline takes out the lag it "
            "measures against the intra frames, and the fit models what is left as a lag per angle (the table "
            "above), whose uncertainty widens the damping's std. Identify damping from PNG frames or FFV1 / MJPG "
            "video where you can (docs/fit.md).</p>")


def _bounds(b) -> str:
    return "–" if not b else f"[{fmt(b[0])}, {fmt(b[1])}]"


def residual_section(session: Session, res: Results):
    r = residuals(res)
    if r is None:
        why = res.missing.get("simulation.csv") or res.missing.get("angles.csv", "")
        return "residuals", "Residuals", not_available("Residuals", why)
    series = {a: r[f"{a}_deg"].to_numpy(float) for a in res.measured_angles()}
    rows = [[a, float(np.sqrt(np.nanmean(y ** 2))), float(np.nanmean(y)),
             float(figures.autocorrelation(y, 1)[1][-1])] for a, y in series.items()]
    body = table(["angle", "RMS (°)", "mean (°)", "lag-1 autocorrelation"], rows)
    body += figure(figures.residual_figure(r["t_s"].to_numpy(float), series),
                   "Residuals at the measured frames and their autocorrelation; a structured residual "
                   "(autocorrelation outside the band) is model error, white residual is measurement noise.")
    return "residuals", "Residuals", body


def swing_section(session: Session, res: Results):
    title = "Swing reduction and settling time"
    if res.angles is None:
        return "swing", title, not_available("Swing metrics", res.missing.get("angles.csv", ""))
    rows = []
    for a in res.measured_angles():
        m = _swing(res.angles, a)
        s = _swing(res.simulation, a) if res.simulation is not None else (None, None)
        rows.append([a, m[0], s[0], m[1], s[1]])
    body = table(["angle", "reduction measured (%)", "reduction simulated (%)", "settling measured (s)",
                  "settling simulated (s)"], rows)
    body += ('<p class="note">As in the fit (docs/model.md): amplitude = max |angle| over the first and the last '
             f'{DEFAULT_WINDOW_S:g} s (half the record when shorter than {2 * DEFAULT_WINDOW_S:g} s); settling = time after which |angle| stays within '
             f'{100 * DEFAULT_BAND_FRACTION:g} % of the initial amplitude; – = not settled within the record.</p>')
    return "swing", title, body


def _swing(frame: pd.DataFrame, angle: str) -> tuple[float, float]:
    """(swing reduction %, settling time s) of one angle column, by the model's shared metrics."""
    t, y = frame["t_s"].to_numpy(float), frame[f"{angle}_deg"].to_numpy(float)
    return swing_reduction_percent(t, y), settling_time_s(t, y)


def budget_section(session: Session, res: Results):
    title = "Image-acquisition error budget"
    b = res.error_budget
    if b is None:
        return "budget", title, not_available("The error budget", res.missing.get("error_budget.json", ""))
    sources = list(dict.fromkeys(s for a in b["angles"].values() for s in a["sources"]))  # the JSON's order
    share = b.get("measurement_share") or {}
    resid = b.get("fit_residual_rms_deg") or {}
    rows = [[a, *[v["sources"].get(s) for s in sources], v["total_deg"], resid.get(a),
             None if share.get(a) is None else 100 * share[a]] for a, v in b["angles"].items()]
    body = table(["angle", *[s.replace("_", " ") + " (°)" for s in sources], "total (°)", "fit residual RMS (°)",
                  "measurement share (%)"], rows)
    body += (f'<p class="note">Method: {html.escape(str(b.get("method", "")))}; twin of {fmt(b.get("twin_duration_s"))} s, '
             f'{fmt(b.get("n_frames"))} frames. Measurement share = total² / residual², clipped to [0, 100] %: '
             'the part of the sim-vs-experiment mean-square gap the imaging chain alone explains; the rest is model.</p>')
    body += figure(figures.budget_figure(b), "Imaging-chain error per source and against the fit residual.")
    return "budget", title, body


SECTIONS = (session_section, calibration_section, tracking_section, alignment_section, overlay_section,
            fit_section, residual_section, swing_section, budget_section)
