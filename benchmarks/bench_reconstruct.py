"""Reconstruction benchmark: UKF + RTS vs a plain per-frame approach on the same synthetic tracks.

Plain approach (no filter): two cameras -> cv2.triangulatePoints of each frame's
undistorted hook and payload pixels; one camera -> the hook's ray cast onto the sphere of
radius L1 about A, the payload's onto that of radius L2 about the hook. Angles from the
positions with geometry.swing_angles. Run:

    PYTHONPATH=.:tests /work/venv/bin/python benchmarks/bench_reconstruct.py [--duration 60]
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from pipeline.model.geometry import swing_angles
from pipeline.reconstruct import reconstruct
from pipeline.ukf_model import pixel_rays, ray_sphere_below
from reconstruct_fixtures import (A_S, FRONT, OBLIQUE, SIDE, SynthConfig, angle_errors, look_at_camera,
                                  make_session, synth_tracks)

log = logging.getLogger("bench_reconstruct")


def _pixels(tracks: pd.DataFrame, cam: str, marker: str) -> pd.DataFrame:
    rows = tracks[(tracks["camera"] == cam) & (tracks["marker"] == marker) & (tracks["status"] == "ok")]
    return rows.set_index("frame")[["u_px", "v_px"]]


def triangulate(cals, uv0: np.ndarray, uv1: np.ndarray) -> np.ndarray:
    """Two cameras' pixels (N, 2) each -> world points (N, 3) by linear triangulation."""
    c0, c1 = cals
    n = [cv2.undistortPoints(uv.reshape(-1, 1, 2), c.K, c.dist).reshape(-1, 2).T for c, uv in ((c0, uv0), (c1, uv1))]
    P = [np.hstack([c.R, np.asarray(c.tvec, float).reshape(3, 1)]) for c in (c0, c1)]
    X = cv2.triangulatePoints(P[0], P[1], n[0], n[1])
    return (X[:3] / X[3]).T


def plain_angles(tracks: pd.DataFrame, cals: dict, n_frames: int) -> np.ndarray:
    """(n_frames, 4) deg per frame counter, NaN where the plain method has no answer."""
    names = list(cals)
    out = np.full((n_frames, 4), np.nan)
    hook = [_pixels(tracks, c, "hook") for c in names]
    load = [_pixels(tracks, c, "load") for c in names]
    if len(names) >= 2:
        both = hook[0].index.intersection(hook[1].index).intersection(load[0].index).intersection(load[1].index)
        M = triangulate([cals[c] for c in names[:2]], hook[0].loc[both].to_numpy(), hook[1].loc[both].to_numpy())
        K = triangulate([cals[c] for c in names[:2]], load[0].loc[both].to_numpy(), load[1].loc[both].to_numpy())
    else:
        both = hook[0].index.intersection(load[0].index)
        cal = cals[names[0]]
        o, d = pixel_rays(cal, hook[0].loc[both].to_numpy())
        M = ray_sphere_below(o, d, A_S, 1.0)
        o, d = pixel_rays(cal, load[0].loc[both].to_numpy())
        K = np.array([ray_sphere_below(o, d[i:i + 1], M[i], 0.5)[0] for i in range(len(M))])
    out[both.to_numpy(), 0], out[both.to_numpy(), 1] = np.degrees(swing_angles(M - A_S))
    out[both.to_numpy(), 2], out[both.to_numpy(), 3] = np.degrees(swing_angles(K - M))
    return out


def run_case(name: str, cals: dict, duration: float, folder: Path) -> dict:
    session = make_session(folder / name, cameras=tuple(cals))
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=duration, sigma_px=0.3, seed=21))
    t0 = time.perf_counter()
    plain = plain_angles(tracks, cals, len(truth))
    t_plain = time.perf_counter() - t0
    t0 = time.perf_counter()
    rec = reconstruct(session, tracks, cals)
    t_ukf = time.perf_counter() - t0
    e_plain = plain - np.degrees(truth)
    ok = np.isfinite(e_plain).all(axis=1)
    # the plain method has large outliers (1 % of rows): report its RMSE on the frames it answers
    rmse_plain = np.sqrt(np.nanmean(e_plain[ok] ** 2, axis=0))
    rmse_ukf = np.sqrt(np.mean(angle_errors(rec.angles, truth) ** 2, axis=0))
    n_frames = len(truth) * len(cals)
    return {"case": name, "frames_per_camera": len(truth), "rmse_plain_deg": rmse_plain, "rmse_ukf_deg": rmse_ukf,
            "ratio": rmse_ukf / rmse_plain, "plain_coverage": ok.mean(),
            "ms_per_camera_frame_ukf": 1e3 * t_ukf / n_frames, "ms_per_camera_frame_plain": 1e3 * t_plain / n_frames}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of synthetic tracks")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("two colour cameras", {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}),
                 ("one grey camera", {"cam0": look_at_camera("cam0", OBLIQUE)})]
        for name, cals in cases:
            r = run_case(name.replace(" ", "_"), cals, args.duration, Path(tmp))
            log.info("%s (%d frames/camera): plain RMSE %s deg (answers %.1f %% of frames), UKF+RTS RMSE %s deg, "
                     "ratio %s; time per camera frame: UKF %.3f ms, plain %.3f ms", name, r["frames_per_camera"],
                     np.round(r["rmse_plain_deg"], 3), 100 * r["plain_coverage"], np.round(r["rmse_ukf_deg"], 3),
                     np.round(r["ratio"], 2), r["ms_per_camera_frame_ukf"], r["ms_per_camera_frame_plain"])


if __name__ == "__main__":
    main()
