"""Marker-centre methods compared on a synthetic session's truth (true image-ellipse centres).

    /work/venv/bin/python benchmarks/bench_centres.py SESSION [SESSION ...] [--frames N]

SESSION is a folder made by pipeline.synth (it has truth/truth.csv, truth/<camera>.json and
the scenario beside it or in truth/truth.json). The session is tracked with its TRUE
calibrations (pipeline.track.track_session); then, on the same decoded frames, every
``ok`` marker's centre is recomputed by each method from the tracked position:

* ``centroid``: weighted centroid of the blob, weights min(score / 0.6, 1) (the old tracker);
* ``binary``: plain centroid of the blob's pixels with score > 0.5;
* ``edge_score``: circle fitted to the edge of the (shading-normalised) score;
* ``edge_linear``: circle fitted to the edge of the chroma along the marker's colour
  (linear in the pixel's coverage);
* ``edge_luma``: circle fitted to the edge of the grey level, outermost strong edge;
* ``edge_luma_guided``: the same, each ray's edge within 1.25 px of the score's edge
  (the tracker's method for colour markers; bright markers keep ``centroid``);

and compared with the projection of pipeline.ukf_model.sphere_image_centre. Prints per
camera and marker: median and 95th percentile of the error (px), mean error in u and v
(bias, px) and the lag-1 autocorrelation of the error in v.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration import load_calibration  # noqa: E402
from pipeline.frames import open_frames  # noqa: E402
from pipeline.model.geometry import rig_points  # noqa: E402
from pipeline.session import load_session  # noqa: E402
from pipeline.synth.generate import scenario_motion  # noqa: E402
from pipeline.synth.scenario import load_scenario  # noqa: E402
from pipeline.track import track_session  # noqa: E402
from pipeline.track_centre import edge_signal_bright, silhouette_centre  # noqa: E402
from pipeline.track_identify import marker_priors  # noqa: E402
from pipeline.ukf_model import sphere_image_centre  # noqa: E402
from pipeline.track_detect import THRESHOLD, bright_score, color_reference, color_score, crop, find_blobs  # noqa: E402

log = logging.getLogger("bench_centres")
METHODS = ("centroid", "binary", "edge_score", "edge_linear", "edge_luma", "edge_luma_guided")


def true_centres(folder: Path, session, cals) -> pd.DataFrame:
    """DataFrame(camera, marker, t_s, u_true, v_true) from truth/truth.csv and the true calibrations."""
    truth = pd.read_csv(folder / "truth" / "truth.csv")
    scenario = folder.parent / "scenario.toml"
    motion_session = load_scenario(scenario).session if scenario.exists() else session
    motion = scenario_motion(motion_session)
    t = truth.t_s.to_numpy()
    q = np.radians(truth[["theta1_deg", "psi1_deg", "theta2_deg", "psi2_deg"]].to_numpy())
    rig = session.rig
    A = motion.point(rig.suspension_point_m, t)
    M, K = rig_points(A, q, rig.main_cable_m, rig.link_cable_m)
    where = {"hook": M, "payload": K, "pivot": A}
    rows = []
    for name, cal in cals.items():
        for m in session.markers:
            P = where[m.role] if m.role != "platform" else motion.point(m.position_m, t)
            uv = cal.project(sphere_image_centre(cal.R, np.asarray(cal.tvec, float), P, np.full(len(P), m.radius_m)))
            rows.append(pd.DataFrame({"camera": name, "marker": m.name, "t_s": t.round(6), "u_true": uv[:, 0],
                                      "v_true": uv[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def edge_signal_color(roi: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Chroma along the marker's unit chroma direction (3,), (h, w) float32, of a BGR ROI (h, w, 3)."""
    x = roi.astype(np.float32)
    return (x - x.mean(axis=2, keepdims=True)) @ direction


def _scores(marker, roi):
    """(normalised score, coverage-linear signal) of a ROI for this marker."""
    if marker.appearance == "bright":
        return bright_score(roi), edge_signal_bright(roi)
    direction, rel = color_reference(marker.bgr)
    return color_score(roi, direction, rel), edge_signal_color(roi, direction)


def method_centres(image, marker, u, v, radius) -> dict[str, np.ndarray]:
    """Each method's centre (2,) px (NaN when it fails) around the tracked (u, v)."""
    half = int(2 * radius + 8)
    roi, (x0, y0) = crop(image, (int(u) - half, int(v) - half, int(u) + half + 1, int(v) + half + 1))
    score, signal = _scores(marker, roi)
    out = {m: np.full(2, np.nan) for m in METHODS}
    blobs = find_blobs(score, (0, 0), 3.0)
    if not blobs:
        return out
    blob = min(blobs, key=lambda b: np.hypot(b.u + x0 - u, b.v + y0 - v))
    out["centroid"] = np.array([blob.u + x0, blob.v + y0])
    ys, xs = np.nonzero(score > THRESHOLD)
    near = np.hypot(xs - blob.u, ys - blob.v) < 1.5 * blob.radius + 2
    out["binary"] = np.array([xs[near].mean() + x0, ys[near].mean() + y0])
    for name, sig in (("edge_score", score), ("edge_linear", signal)):
        fit = silhouette_centre(sig, (blob.u, blob.v), blob.radius)
        if fit is not None:
            out[name] = fit + (x0, y0)
    grey = edge_signal_bright(roi)
    for name, guide in (("edge_luma", None), ("edge_luma_guided", score)):
        fit = silhouette_centre(grey, (blob.u, blob.v), blob.radius, guide)
        if fit is not None:
            out[name] = fit + (x0, y0)
    return out


def compare(folder: Path, max_frames: int | None) -> pd.DataFrame:
    """Per camera x marker x method: n, median, p95, bias_u, bias_v, ac1_v."""
    session = load_session(folder)
    cals = {c.name: load_calibration(folder / "truth" / f"{c.name}.json") for c in session.cameras}
    tracks = track_session(session, cals)
    truth = true_centres(folder, session, cals)
    markers = {m.name: m for m in session.markers}
    recs = []
    for cam in session.cameras:
        priors = marker_priors(session, cals[cam.name])
        ok = tracks[(tracks.camera == cam.name) & (tracks.status == "ok")].set_index(["frame", "marker"])
        for n, frame in enumerate(open_frames(cam, session.frame_interval_s)):
            if max_frames is not None and n >= max_frames:
                break
            if frame.image is None:
                continue
            for name, m in markers.items():
                if (frame.counter, name) not in ok.index:
                    continue
                row = ok.loc[(frame.counter, name)]
                r = priors[name].radius_px
                for method, uv in method_centres(frame.image, m, row.u_px, row.v_px, r).items():
                    recs.append((cam.name, name, round(frame.t_s, 6), method, *uv))
                recs.append((cam.name, name, round(frame.t_s, 6), "tracker", row.u_px, row.v_px))
    res = pd.DataFrame(recs, columns=["camera", "marker", "t_s", "method", "u", "v"]).merge(
        truth, on=["camera", "marker", "t_s"])
    res["du"], res["dv"] = res.u - res.u_true, res.v - res.v_true
    res["err"] = np.hypot(res.du, res.dv)
    out = []
    for (cam, marker, method), g in res.groupby(["camera", "marker", "method"]):
        g = g.dropna(subset=["err"]).sort_values("t_s")
        dv = g.dv.to_numpy() - g.dv.mean()
        ac1 = float(dv[1:] @ dv[:-1] / max(dv @ dv, 1e-12))
        out.append((folder.parent.name, cam, marker, method, len(g), g.err.median(), g.err.quantile(0.95),
                    g.du.mean(), g.dv.mean(), ac1))
    return pd.DataFrame(out, columns=["session", "camera", "marker", "method", "n", "median", "p95", "bias_u",
                                      "bias_v", "ac1_v"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sessions", type=Path, nargs="+")
    parser.add_argument("--frames", type=int, help="compare on the first N frames only")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    with pd.option_context("display.width", 160, "display.max_rows", 500, "display.float_format", "{:.3f}".format):
        for folder in args.sessions:
            log.info("%s\n%s", folder, compare(folder, args.frames).to_string(index=False))


if __name__ == "__main__":
    main()
