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
from pipeline.report.cells import LABEL, figure, fmt, not_available, pm, table
from pipeline.fit_params import parameter_table
from pipeline.model import params_from_session
from pipeline.model.metrics import DEFAULT_BAND_FRACTION, DEFAULT_WINDOW_S, settling_time_s, swing_reduction_percent
from pipeline.session import Session

TITLES = {"theta1": "(a) In-plane swing, primary pendulum θ1", "theta2": "(b) In-plane swing, secondary pendulum θ2",
          "psi1": "(c) Out-of-plane swing, primary pendulum ψ1", "psi2": "(d) Out-of-plane swing, secondary pendulum ψ2"}
PANEL_ORDER = ("theta1", "theta2", "psi1", "psi2")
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
    rows = []
    for name, cal in res.calibrations.items():
        K = np.asarray(cal.K)
        rows.append([name, f"{cal.image_size[0]}×{cal.image_size[1]}", K[0, 0], K[1, 1], K[0, 2], K[1, 2],
                     ", ".join(fmt(d) for d in cal.dist), _vec(cal.centre_W), cal.rms_px])
    body = table(["camera", "image", "fx (px)", "fy (px)", "cx (px)", "cy (px)", "k1 k2 p1 p2 k3",
                  "centre in world", "reprojection RMS (px)"], rows)
    quality = {name: cal.extra.get("quality") for name, cal in res.calibrations.items()}
    quality = {name: q for name, q in quality.items() if isinstance(q, dict)}
    items = [k for k in dict.fromkeys(k for q in quality.values() for k in q) if k != "rms_px"]  # rms: above
    extras = [[QUALITY_LABELS.get(k, k), *(_quality_value(q[k]) if k in q else "–" for q in quality.values())]
              for k in items]
    body += table(["quality item", *quality], extras) if extras else (
        '<p class="note">No detailed quality report in the calibration files; the reprojection RMS is shown.</p>')
    return "calibration", "Calibration quality", body


QUALITY_LABELS = {  # calibration/quality.py's keys, as a reader of the report knows them
    "source": "intrinsics from", "per_image_px": "reprojection RMS per board image (px)",
    "images_used": "board images used", "rejected": "board images rejected (why)",
    "std": "parameter std (fx fy cx cy in px; distortion unitless)", "cov": "parameter covariance",
    "coverage": "image covered by board corners (share of an 8 × 6 grid of cells)",
    "extrinsics_rms_px": "world-board reprojection RMS (px)", "warnings": "warnings",
}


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
    if a.get("method") == "none":
        return "alignment", "Clock alignment", '<p>No platform log: the platform is taken as still (no clock to align).</p>'
    rows = [["method", str(a.get("method"))], ["offset (s)", _pm(a.get("offset_s"), a.get("offset_std_s"))],
            ["drift (ppm)", _pm(a.get("drift_ppm"), a.get("drift_std_ppm"))], ["quality (0–1)", a.get("quality")]]
    if a.get("clock_difference_mid_s") is not None and a.get("t_mid_s") is not None:
        # the better-determined number, and the one to quote when the camera clock counts from far away
        rows.insert(2, [f"t_platform − t_camera at the record's middle (camera t = {a['t_mid_s']:.3f} s)",
                        _pm(a["clock_difference_mid_s"], a.get("offset_std_mid_s"))])
    body = table(["alignment", "value"], rows) + (
        '<p class="note">t_platform = offset + (1 + drift·1e-6) · t_camera. Quality = the share of the tracked '
        "pivot / deck markers' motion the log explains times the correlation peak's distinctness (1 = perfect "
        "and unique; a sea's motion, whose correlation has sidelobes, gives 0.3–0.7); the stds are the numbers "
        "to judge the clock by (docs/alignment.md).</p>")
    al = res.aligned
    if al is not None and {"roll_deg", "pitch_deg"} <= set(al.columns):
        t = al["t_s"].to_numpy(float)
        body += figure(figures.platform_figure(t, al["roll_deg"].to_numpy(float), al["pitch_deg"].to_numpy(float)),
                       "Platform roll and pitch on the camera clock after alignment.")
    return "alignment", "Clock alignment", body


def _pm(value, std) -> str:
    return "–" if value is None else " ± ".join(pm(value, std))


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
        figs.append(figure(figures.overlay_figure(t, y, std, ts, ys, TITLES[a]), _overlay_caption(res, a, std)))
    body = '<div class="grid">' + "".join(figs) + "</div>"
    if sim is None:
        body = not_available("The simulated curves", res.missing.get("simulation.csv", "")) + body
    return "overlay", title, body


def _overlay_caption(res: Results, angle: str, std: np.ndarray) -> str:
    """A panel's caption: the measurement's median 1σ and, with a fit, its RMSE and fit %."""
    text = f"{LABEL[angle]}: measured (median 1σ {fmt(float(np.nanmedian(std)), 2)}°)"
    m = ((res.fit or {}).get("metrics") or {}).get(angle)
    if m:
        text += f" against the fitted simulation: RMSE {fmt(m.get('rmse_deg'), 2)}°, fit {fmt(m.get('fit_percent'))} %"
    return text + "."


def fit_section(session: Session, res: Results):
    if res.fit is None:
        return "fit", "Fitted parameters and metrics", not_available("The fit", res.missing.get("fit.json", ""))
    device, nominal = session.antiswing.enabled, _session_values(session)
    params = [[name, *_value_and_std(p), fmt(nominal.get(name), 4), _bounds(p.get("bounds")),
               "free" if p.get("free") else "fixed"]
              for name, p in res.fit.get("parameters", {}).items()
              if device or not name.startswith("antiswing.")]  # the device's law is not in a free swing
    metrics = [[LABEL.get(a, a), m.get("rmse_deg"), m.get("fit_percent"), m.get("max_abs_deg")]
               for a, m in res.fit.get("metrics", {}).items() if m]  # null: an angle not measured
    body = table(["parameter (session.toml key, its units)", "value", "std (1σ)", "session.toml", "bounds", "status"],
                 params)
    body += table(["angle", "RMSE (°)", "fit (%)", "max |error| (°)"], metrics)
    offsets = [[LABEL.get(a, a), *pm(o.get("value"), o.get("std")), fmt(o.get("prior_std"), 2)]
               for a, o in (res.fit.get("measurement_offsets") or {}).items()]
    if offsets:
        body += table(["angle", "measurement offset (°)", "std (1σ)", "prior std (calibration)"], offsets)
    lags = [[LABEL.get(a, a), *(1e3 * v if v is not None else None for v in (g.get("value_s"), g.get("std_s"), g.get("prior_std_s")))]
            for a, g in (res.fit.get("measurement_lags") or {}).items()]
    lag_cells = [[a, *pm(value, std), fmt(prior, 2)] for a, value, std, prior in lags]
    if lags:
        body += table(["angle", "measurement lag (ms)", "std (1σ)", "prior std (inter-frame video)"], lag_cells)
        if all(g[2] is not None and g[3] and g[2] >= 0.9 * g[3] for g in lags):
            body += ('<p class="note">The lags\' std is no smaller than their prior\'s: the record does not '
                     'determine them, and their prior widens the damping\'s std instead.</p>')
    body += ('<p class="note">fit % = 100 · (1 − ‖y − ŷ‖ / ‖y − mean y‖), ŷ the simulation plus the measurement '
             f'offset (the calibration\'s constant error per angle){" and lag" if lags else ""}. '
             f'Std: {res.fit.get("std_method", "–")}.'
             f'{_minima_note(res.fit)}</p>')
    return "fit", "Fitted parameters and metrics", body + _codec_caution(session)


def _minima_note(fit: dict) -> str:
    """A sentence on the other local minima the fit's restarts found, '' when there were none."""
    minima = (fit.get("std_detail") or {}).get("minima") or {}
    costs = minima.get("costs") or []
    if len(costs) < 2:
        return ""
    others = ", ".join(f"{abs(c - costs[0]):.3g} {'lower' if c < costs[0] else 'higher'}" for c in costs[1:])
    threshold = minima.get("significant_cost")
    rule = ("" if threshold is None else
            f"; a restart's minimum replaces the reported one only when lower by more than {threshold:.3g} (a "
            "likelihood ratio of e²), so the one reached from the session's values is kept")
    return (f" The restarts found {len(costs) - 1} other local minimum(s), with costs {others} than the reported "
            f"one{rule}. The std includes their spread (docs/fit.md).")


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


def _session_values(session: Session) -> dict[str, float]:
    """{fit.json parameter name: the value session.toml gives it}; a start state it does not state is left out."""
    sim = session.simulation
    table = parameter_table(params_from_session(session), np.asarray(sim.initial_deg, float),
                            np.asarray(sim.initial_rate_deg_s, float))
    return {p.name: p.value for p in table
            if not p.name.startswith("simulation.") or p.name.split(".")[1] in sim.stated}


def _value_and_std(p: dict) -> tuple[str, str]:
    """A parameter's value and std cells: the value to the std's decimal place when free."""
    if not p.get("free") or p.get("std") is None:
        return fmt(p.get("value"), 4), "–"
    return pm(p["value"], p["std"])


def _bounds(b) -> str:
    """[lower, upper] with an open end (null in fit.json) as ∞."""
    if not b:
        return "–"
    low, high = ("−∞" if b[0] is None else fmt(b[0])), ("∞" if b[1] is None else fmt(b[1]))
    return f"[{low}, {high}]" if b[1] is not None else f"[{low}, ∞)"


def residual_section(session: Session, res: Results):
    r = residuals(res)
    if r is None:
        why = res.missing.get("simulation.csv") or res.missing.get("angles.csv", "")
        return "residuals", "Residuals", not_available("Residuals", why)
    series = {a: r[f"{a}_deg"].to_numpy(float) for a in res.measured_angles()}
    rows = [[LABEL.get(a, a), float(np.sqrt(np.nanmean(y ** 2))), float(np.nanmean(y)),
             float(figures.autocorrelation(y, 1)[1][-1])] for a, y in series.items()]
    body = table(["angle", "RMS (°)", "mean (°)", "lag-1 autocorrelation"], rows)
    body += figure(figures.residual_figure(r["t_s"].to_numpy(float), {LABEL.get(a, a): y for a, y in series.items()}),
                   "Residuals at the measured frames and their autocorrelation. The measured angles are "
                   "smoothed (Kalman smoother), so even pure measurement error is correlated over many frames: "
                   "a lag-1 autocorrelation near 1 does not by itself mean model error. Read the residual's "
                   "size against the error budget below, and its shape (a periodic or drifting residual) for "
                   "what the model misses.")
    return "residuals", "Residuals", body


def swing_section(session: Session, res: Results):
    title = "Swing reduction and settling time"
    if res.angles is None:
        return "swing", title, not_available("Swing metrics", res.missing.get("angles.csv", ""))
    rows = []
    for a in res.measured_angles():
        m = _swing(res.angles, a)
        s = _swing(res.simulation, a) if res.simulation is not None else (None, None)
        rows.append([LABEL.get(a, a), m[0], s[0], *(_settling(x, res.angles) for x in (m[1], s[1]))])
    body = table(["angle", "reduction measured (%)", "reduction simulated (%)", "settling measured (s)",
                  "settling simulated (s)"], rows)
    body += ('<p class="note">As in the fit (docs/model.md): amplitude = max |angle| over the first and the last '
             f'{DEFAULT_WINDOW_S:g} s (half the record when shorter than {2 * DEFAULT_WINDOW_S:g} s); settling = time after which |angle| stays within '
             f'{100 * DEFAULT_BAND_FRACTION:g} % of the initial amplitude; – = not settled within the record; '
             f'* = inside the band for less than the record\'s last {DEFAULT_WINDOW_S:g} s, so a longer record may '
             'move it.</p>')
    return "swing", title, body


def _settling(t_s: float, angles: pd.DataFrame):
    """A settling time's cell: marked '*' when the angle stayed settled for less than the last window."""
    t = angles["t_s"].to_numpy(float)
    if t_s is None or not np.isfinite(t_s) or t_s <= t[-1] - t[0] - DEFAULT_WINDOW_S:
        return t_s
    return fmt(t_s) + "*"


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
    rows = [[LABEL.get(a, a), *[v["sources"].get(s) for s in sources], v["total_deg"], resid.get(a),
             _ratio(v["total_deg"], resid.get(a)), _share(share.get(a), v["total_deg"], resid.get(a))]
            for a, v in b["angles"].items()]
    body = table(["angle", *[s.replace("_", " ") + " (°)" for s in sources], "total (°)", "fit residual RMS (°)",
                  "total / residual", "measurement share (%)"], rows)
    body += (f'<p class="note">Method: {html.escape(str(b.get("method", "")))}; twin of {fmt(b.get("twin_duration_s"))} s, '
             f'{fmt(b.get("n_frames"))} frame images over all cameras. A source that was not in the session (no '
             'timestamps: no jitter, no dropped frames) shows 0. Measurement share = total² / residual², at most '
             '100 %: the part of the sim-vs-experiment mean-square gap the imaging chain alone explains; the rest '
             'is model. A total above the residual (share "100+") means the whole gap is within the imaging '
             "chain's error: the fit's measurement offsets and parameters take up part of that error (a "
             "calibration's constant error per angle), which the budget counts whole.</p>")
    body += figure(figures.budget_figure(b, [LABEL.get(a, a) for a in b["angles"]]),
                   "Imaging-chain error per source and against the fit residual.")
    return "budget", title, body


def _ratio(total, residual):
    return None if total is None or not residual else total / residual


def _share(share, total, residual):
    """The measurement share cell (%): '100+' where the imaging chain's error exceeds the residual."""
    if share is None:
        return None
    return "100+" if total is not None and residual and total > residual else 100 * share


SECTIONS = (session_section, calibration_section, tracking_section, alignment_section, overlay_section,
            fit_section, residual_section, swing_section, budget_section)
