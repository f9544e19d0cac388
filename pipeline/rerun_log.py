"""The Rerun recording (results/recording.rrd) and the viewer launcher (docs/outputs.md).

Entities (timelines "time" = camera clock as a duration, "frame" = frame counter / row k):
  /plots/<angle>/{measured, measured_plus_std, measured_minus_std, simulated}   the Fig. 11/12 panels
  /plots/platform/{roll, pitch}, /plots/residuals/<angle>                         (deg)
  /cameras/<cam>/{image, detected, rejected, estimate, model}                     JPEG frames + 2D overlays
  /world/{measured, simulated}/{deck, axes, A, cables, hook, payload, aux_cables, pulleys}   the 3D rig
Frames are downscaled to at most ``max_width`` px and JPEG-compressed; when the whole run
would exceed ``budget_mb``, every n-th frame is kept (the stride is logged and documented).
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb

from pipeline.frames import open_frames
from pipeline.log_once import demoted
from pipeline.io_utils import atomic_path
from pipeline.model.geometry import ship_to_world
from pipeline.report.artifacts import (Results, angle_matrix, load_results, platform_motion, residuals,
                                       rig_trajectory, simulated_at)
from pipeline.session import ANGLES, Session
from pipeline.progress import progress

log = logging.getLogger(__name__)

APP_ID = "crane_rig"
PANELS = {"theta1": "in-plane, primary (θ1)", "theta2": "in-plane, secondary (θ2)",
          "psi1": "out-of-plane, primary (ψ1)", "psi2": "out-of-plane, secondary (ψ2)"}
PANEL_ORDER = ("theta1", "theta2", "psi1", "psi2")  # the paper's (a)-(d)
MEASURED, SIMULATED, BAND = [31, 119, 180], [255, 127, 14], [158, 202, 225]
DETECTED, REJECTED = [44, 200, 44], [214, 39, 40]


def write_recording(session: Session, results_dir: Path, path: Path, *, max_width: int = 640,
                    jpeg_quality: int = 70, budget_mb: float = 150.0) -> None:
    """Write the recording for ``results_dir``'s artifacts to ``path`` (atomically)."""
    res = load_results(Path(results_dir), session)
    rec = rr.RecordingStream(APP_ID, recording_id=session.name)
    with atomic_path(path) as tmp:
        rec.save(tmp, default_blueprint=build_blueprint(session, res))
        _log_series(rec, res)
        if res.angles is not None:
            _log_world(rec, session, res)
        _log_cameras(rec, session, res, max_width, jpeg_quality, budget_mb)
        rec.flush()
        rec.disconnect()
    log.info("recording written to %s (%.1f MB)", path, Path(path).stat().st_size / 1e6)


def build_blueprint(session: Session, res: Results) -> rrb.Blueprint:
    """Four Fig. 11/12 panels, platform and residual panels, camera views and two 3D views."""
    angles = [a for a in PANEL_ORDER if a in res.measured_angles()] or list(PANEL_ORDER[:1])
    panels = [rrb.TimeSeriesView(origin=f"/plots/{a}", name=PANELS[a]) for a in angles]
    lower = [rrb.TimeSeriesView(origin="/plots/platform", name="platform roll / pitch (deg)")]
    if res.simulation is not None:
        lower.append(rrb.TimeSeriesView(origin="/plots/residuals", name="residuals measured − simulated (deg)"))
    cams = [rrb.Spatial2DView(origin=camera_entity(c.name), name=c.name) for c in session.cameras]
    worlds = [rrb.Spatial3DView(origin="/world/measured", name="3D measured")]
    if res.simulation is not None:
        worlds.append(rrb.Spatial3DView(origin="/world/simulated", name="3D simulated"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Grid(*panels, grid_columns=2), rrb.Horizontal(*lower), row_shares=[2, 1]),
            rrb.Vertical(rrb.Grid(*cams, grid_columns=min(2, len(cams))), rrb.Horizontal(*worlds)),
            column_shares=[3, 2]),
        collapse_panels=True)


# ---- time series ------------------------------------------------------------------------

def camera_entity(name: str) -> str:
    """/cameras/<name>, the name escaped: a space or a slash in a camera's name is not a path separator
    (sweep 5: "left/cam0" and "right " gave Rerun warnings and split entities)."""
    return f"/cameras/{rr.escape_entity_path_part(name)}"


def _send(rec, entity: str, t: np.ndarray, y: np.ndarray, color, name: str, width: float = 1.5) -> None:
    """One scalar series (N,) on both timelines; NaN samples are left out (gaps)."""
    ok = np.isfinite(y) & np.isfinite(t)
    if not ok.any():
        return
    rec.log(entity, rr.SeriesLines(colors=color, names=name, widths=width), static=True)
    k = np.rint(t[ok] / _frame_interval(t)).astype(np.int64)
    rec.send_columns(entity, indexes=[rr.TimeColumn("time", duration=t[ok]), rr.TimeColumn("frame", sequence=k)],
                     columns=rr.Scalars.columns(scalars=y[ok]))


def _frame_interval(t: np.ndarray) -> float:
    d = np.diff(t[np.isfinite(t)])
    return float(np.median(d)) if d.size else 1.0


def _log_series(rec, res: Results) -> None:
    if res.angles is not None:
        t = res.angles["t_s"].to_numpy(float)
        for a in res.measured_angles():
            y = res.angles[f"{a}_deg"].to_numpy(float)
            s = res.angles[f"{a}_std_deg"].to_numpy(float) if f"{a}_std_deg" in res.angles else np.zeros_like(y)
            _send(rec, f"/plots/{a}/measured", t, y, MEASURED, "measured")
            _send(rec, f"/plots/{a}/measured_plus_std", t, y + s, BAND, "measured + 1σ", 0.75)
            _send(rec, f"/plots/{a}/measured_minus_std", t, y - s, BAND, "measured − 1σ", 0.75)
    if res.simulation is not None:
        t = res.simulation["t_s"].to_numpy(float)
        for a in res.measured_angles() or ANGLES:
            if f"{a}_deg" in res.simulation:
                _send(rec, f"/plots/{a}/simulated", t, res.simulation[f"{a}_deg"].to_numpy(float), SIMULATED,
                      "simulated")
    if res.aligned is not None:
        t = res.aligned["t_s"].to_numpy(float)
        for name, color in (("roll", [148, 103, 189]), ("pitch", [140, 86, 75])):
            if f"{name}_deg" in res.aligned:
                _send(rec, f"/plots/platform/{name}", t, res.aligned[f"{name}_deg"].to_numpy(float), color, name)
    r = residuals(res)
    if r is not None:
        colors = dict(zip(ANGLES, ([31, 119, 180], [44, 160, 44], [214, 39, 40], [148, 103, 189])))
        for a in res.measured_angles():
            _send(rec, f"/plots/residuals/{a}", r["t_s"].to_numpy(float), r[f"{a}_deg"].to_numpy(float),
                  colors[a], a)


# ---- 3D rig -------------------------------------------------------------------------------

def _deck_outline(session: Session) -> np.ndarray:
    """Deck rectangle in the ship frame, (5, 3): spans the rig's ship-frame points with a margin."""
    pts = [np.zeros(3), session.rig.suspension_point_m]
    if session.rig.pulleys is not None:
        pts += [session.rig.pulleys.C, session.rig.pulleys.J, session.rig.pulleys.Q]
    xy = np.array(pts)[:, :2]
    (x0, y0), (x1, y1) = xy.min(0) - 0.3, xy.max(0) + 0.3
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0], [x0, y0, 0]])


def _log_world(rec, session: Session, res: Results) -> None:
    """Measured and simulated rig at every angle row, under /world/measured and /world/simulated."""
    t = res.angles["t_s"].to_numpy(float)
    motion = platform_motion(session, res.alignment, t)
    trajs = {"measured": rig_trajectory(session, motion, t, angle_matrix(res.angles))}
    sim = simulated_at(res, t)
    if sim is not None:
        trajs["simulated"] = rig_trajectory(session, motion, t, angle_matrix(sim))
    roll, pitch, yaw, trans = motion.pose(t)
    deck_S = _deck_outline(session)
    hook = session.marker("hook")
    payload = session.marker("payload")
    for k in progress(range(t.size), desc="recording 3D", unit="frame"):
        rec.set_time("time", duration=float(t[k]))
        rec.set_time("frame", sequence=int(round(t[k] / session.frame_interval_s)))
        R_args = (roll[k], pitch[k], yaw[k], trans[k])
        deck = np.array([ship_to_world(p, *R_args) for p in deck_S])
        origin = ship_to_world(np.zeros(3), *R_args)
        axes = np.array([ship_to_world(0.4 * e, *R_args) for e in np.eye(3)]) - origin
        for name, P in trajs.items():
            color = MEASURED if name == "measured" else SIMULATED
            root = f"/world/{name}"
            rec.log(f"{root}/deck", rr.LineStrips3D([deck], colors=[120, 120, 120], radii=0.005))
            rec.log(f"{root}/axes", rr.Arrows3D(origins=[origin] * 3, vectors=axes,
                                                 colors=[[255, 0, 0], [0, 255, 0], [0, 0, 255]]))
            rec.log(f"{root}/A", rr.Points3D([P["A"][k]], radii=0.03, colors=[60, 60, 60], labels=["A"]))
            strips = [[P["A"][k], P["M"][k]]] + ([[P["M"][k], P["K"][k]]] if np.isfinite(P["K"][k]).all() else [])
            rec.log(f"{root}/cables", rr.LineStrips3D(strips, colors=color, radii=0.006))
            if np.isfinite(P["M"][k]).all():
                rec.log(f"{root}/hook", rr.Points3D([P["M"][k]], radii=hook.radius_m, colors=color))
            if payload is not None and np.isfinite(P["K"][k]).all():
                rec.log(f"{root}/payload", rr.Points3D([P["K"][k]], radii=payload.radius_m, colors=color))
            if "C" in P:
                pulleys = [P[c][k] for c in "CJQ"]
                rec.log(f"{root}/pulleys", rr.Points3D(pulleys, radii=0.025, colors=[90, 90, 90], labels=list("CJQ")))
                rec.log(f"{root}/aux_cables", rr.LineStrips3D([[P["M"][k], p] for p in pulleys],
                                                                colors=[150, 150, 150], radii=0.003))


# ---- camera frames ------------------------------------------------------------------------

def _to_u8(img: np.ndarray) -> np.ndarray:
    """8- or 16-bit gray/BGR (H, W[, 3]) -> 8-bit; 16-bit keeps its top byte."""
    return (img >> 8).astype(np.uint8) if img.dtype == np.uint16 else img.astype(np.uint8, copy=False)


def _encode(img: np.ndarray, max_width: int, quality: int) -> tuple[rr.EncodedImage, float, int]:
    """Downscale to ≤ max_width (aspect kept) and JPEG-encode; returns (image, scale, bytes)."""
    img = _to_u8(img)
    scale = min(1.0, max_width / img.shape[1])
    if scale < 1.0:
        img = cv2.resize(img, (round(img.shape[1] * scale), round(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"), scale, buf.size


def _overlay_points(session: Session, res: Results, t_frames: np.ndarray) -> dict[str, np.ndarray]:
    """World points (N, n_points, 3) at frame times: 'estimate' from angles.csv, 'model' from simulation."""
    out = {}
    motion = platform_motion(session, res.alignment, np.r_[t_frames, res.angles["t_s"].to_numpy(float)])
    for name, frame in (("estimate", res.angles), ("model", res.simulation)):
        if frame is None:
            continue
        ts = frame["t_s"].to_numpy(float)
        q = np.stack([np.interp(t_frames, ts, c, left=np.nan, right=np.nan) for c in angle_matrix(frame).T], 1)
        P = rig_trajectory(session, motion, t_frames, q)
        out[name] = np.stack([P["A"], P["M"], P["K"]], axis=1)
    return out


def _log_cameras(rec, session: Session, res: Results, max_width: int, quality: int, budget_mb: float) -> None:
    """Stream every camera's frames into the recording, one stride for all chosen by the budget.

    The frame reader's warnings (a corrupt frame, a timestamps gap) are logged at INFO here, named
    'recording: ': the track stage warned of them already, and twice read as two faults."""
    with demoted("recording: ", ("pipeline.frames", "pipeline.png_decode")):
        _stream_cameras(rec, session, res, max_width, quality, budget_mb)


def _stream_cameras(rec, session: Session, res: Results, max_width: int, quality: int, budget_mb: float) -> None:
    sources = [open_frames(cam, session.frame_interval_s) for cam in session.cameras]
    n_total = sum(len(s) for s in sources)
    stride = None
    for src in sources:
        if stride is None:  # from the first readable frame's JPEG size
            first = next((f for f in src if f.image is not None), None)
            if first is None:
                continue
            stride = max(1, math.ceil(_encode(first.image, max_width, quality)[2] * n_total / (budget_mb * 1e6)))
            if stride > 1:
                log.info("recording keeps every %d-th frame to stay within %.0f MB", stride, budget_mb)
        _log_camera(rec, session, res, src, stride, max_width, quality)


def _log_camera(rec, session: Session, res: Results, src, stride: int, max_width: int, quality: int) -> None:
    """Frames (JPEG), detected/rejected markers from tracks.csv, estimate and model projected."""
    cam = src.camera.name
    root = camera_entity(cam)
    cal = res.calibrations.get(cam)
    row_of = {int(c): i for i, c in enumerate(src.index["frame"])}
    projected = _overlay_points(session, res, src.index["t_s"].to_numpy(float)) if cal is not None else {}
    tracks = _tracks_by_frame(res.tracks, cam)
    labels = np.array(["A", "hook", "payload"])
    for i, f in enumerate(progress(src, desc=f"recording {cam}", total=len(src), unit="frame")):
        if i % stride or f.image is None:
            continue
        rec.set_time("time", duration=float(f.t_s))
        rec.set_time("frame", sequence=int(f.counter))
        image, scale, _ = _encode(f.image, max_width, quality)
        rec.log(f"{root}/image", image)
        for status, entity, color in (("ok", "detected", DETECTED), ("rejected", "rejected", REJECTED)):
            rows = tracks.get((int(f.counter), status))
            if rows is not None:
                rec.log(f"{root}/{entity}", rr.Points2D(rows[["u_px", "v_px"]].to_numpy(float) * scale, radii=4,
                                                        colors=color, labels=rows["marker"].astype(str).tolist()))
        for name, color in (("estimate", MEASURED), ("model", SIMULATED)):
            if name in projected:
                P = projected[name][row_of[int(f.counter)]]
                ok = np.isfinite(P).all(axis=1)
                rec.log(f"{root}/{name}", rr.Points2D(cal.project(P[ok]) * scale, radii=3, colors=color,
                                                      labels=labels[ok].tolist()))


def _tracks_by_frame(tracks: pd.DataFrame | None, cam: str) -> dict:
    """{(frame, status): rows} for one camera's finite detections."""
    if tracks is None:
        return {}
    t = tracks[(tracks["camera"] == cam) & np.isfinite(tracks["u_px"]) & np.isfinite(tracks["v_px"])]
    return {(int(k[0]), str(k[1])): g for k, g in t.groupby(["frame", "status"])}


# ---- viewer -----------------------------------------------------------------------------

def view_recording(results_dir: Path) -> int:
    """Open results_dir/recording.rrd in the Rerun viewer; non-zero (and the command to run) if impossible."""
    path = Path(results_dir) / "recording.rrd"
    if not path.exists():
        log.error("%s not found: run `python -m pipeline run SESSION` first", path)
        return 4
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    has_display = sys.platform in ("darwin", "win32") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if not has_display or not Path(exe).exists():
        log.error("no display or no rerun viewer here; on a machine with one, run: rerun %s", path)
        return 1
    subprocess.Popen([exe, str(path)])  # noqa: S603  (the viewer outlives this command)
    log.info("viewer started on %s", path)
    return 0
