"""One camera looking at the hook along the tangent of its cable's sphere: a warning.

One camera places the hook where its line of sight meets the sphere of radius L1 about the
suspension point. Where that line grazes the sphere (it runs nearly perpendicular to the main
cable), the two intersections merge and the hook's depth is seen only to second order: a pixel
bias of a few hundredths of a pixel then moves the angles by tenths of a degree, which the
linearised std does not show. An outside check's grey camera level with the hook, 45 deg off
the swing plane's normal (|cos| median 0.09 between its line of sight and the cable): theta1 /
psi1 0.44 / 0.46 deg RMSE against a std 5x smaller (a 0.06 px shading bias, multiplied); raised to
look down 35 deg (|cos| >= 0.57): 0.026 / 0.007 deg. Within GRAZING_COS: 51 % of that session's
frames; none of the one-camera round trip's (7 deg above the hook, |cos| ~ 0.12, 0.07-0.10 deg RMSE);
15 % of tests/test_reconstruct.py's camera 11 deg above the hook, where psi1's std spikes. Two cameras
seeing the hook at the same moment need no sphere, so only the frames one camera alone saw count.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from calibration.io import CameraCalibration
from pipeline.log_once import warn_once

log = logging.getLogger(__name__)

GRAZING_COS = 0.1  # |cos(line of sight, cable)| below this: within 5.7 deg of the sphere's tangent
MIN_GRAZED_SHARE = 0.05  # of the frames that saw the hook: a warning above this


def grazing_cos(cal: CameraCalibration, A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """|cos| (N,) of the angle between the camera's line of sight to the hook M (N, 3) and the
    main cable from the suspension point A (N, 3) to M, both in W."""
    sight = M - cal.centre_W
    cable = M - A
    return np.abs(np.einsum("ij,ij->i", sight, cable)) / (np.linalg.norm(sight, axis=1) * np.linalg.norm(cable, axis=1))


def lone_grazed_frames(rows: pd.DataFrame, calibrations: list[CameraCalibration], grid_t: np.ndarray,
                       A: np.ndarray, M: np.ndarray, frame_interval_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(seen, grazed) bool (N,) over the grid times grid_t (N,): some camera saw the hook there
    (rows: reconstruct_inputs.measurement_rows, role 0 = hook, cam indexes calibrations), and one
    camera alone did, its line of sight within GRAZING_COS of the cable's sphere's tangent."""
    hook = rows[rows["role"] == 0]
    k = np.rint((hook["t_s"].to_numpy(float) - grid_t[0]) / frame_interval_s).astype(int)
    inside = (k >= 0) & (k < len(grid_t))
    k, cams = k[inside], hook["cam"].to_numpy(int)[inside]
    saw = np.zeros((len(grid_t), len(calibrations)), bool)
    saw[k, cams] = True
    seen = saw.any(axis=1)
    lone = saw.sum(axis=1) == 1
    cos = np.column_stack([grazing_cos(cal, A, M) for cal in calibrations])  # (N, C)
    lone_cos = cos[np.arange(len(grid_t)), saw.argmax(axis=1)]
    return seen, lone & (lone_cos < GRAZING_COS) & np.isfinite(M).all(axis=1)


def warn_if_grazing(rows: pd.DataFrame, calibrations: dict[str, CameraCalibration], grid_t: np.ndarray,
                    A: np.ndarray, M: np.ndarray, frame_interval_s: float) -> float:
    """Warn when more than MIN_GRAZED_SHARE of the frames that saw the hook were seen by one camera
    alone along the cable sphere's tangent (:func:`lone_grazed_frames`); returns that share."""
    seen, grazed = lone_grazed_frames(rows, list(calibrations.values()), grid_t, A, M, frame_interval_s)
    share = float(grazed.sum() / max(seen.sum(), 1))
    if share > MIN_GRAZED_SHARE:
        warn_once(log, ("grazing", *calibrations, round(share, 3)),
                  "reconstruct: at %d of %d frame times (%.0f %%) one camera alone saw the hook, its line of sight "
                  "within %.1f deg of the tangent to the main cable's sphere: there it sees the hook's depth only to "
                  "second order, and a sub-pixel bias of the tracker (shading, a cable at the marker's rim) moves "
                  "theta1 / psi1 by more than their std says; add a camera, or view the rig from higher up",
                  int(grazed.sum()), int(seen.sum()), 100 * share, np.degrees(np.arcsin(GRAZING_COS)))
    return share
