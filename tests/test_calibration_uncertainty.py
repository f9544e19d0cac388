"""The calibration covariance (pipeline.reconstruct_std.parameter_cov) against the real spread.

A synthetic camera is calibrated again and again from board corners with fresh corner noise
(12 intrinsics views near the camera, one world-board view far away, as on the rig); the
std of the rig's projections that the covariance predicts must match their actual spread
over the seeds.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.boards import board_points, world_board_points
from calibration.intrinsics import intrinsics_covariance
from calibration.io import CameraCalibration
from pipeline.reconstruct_std import parameter_cov
from pipeline.session import Board

BOARD = Board(inner_corners=(9, 6), square_m=0.06)
SIZE = (640, 480)
K_TRUE = np.array([[560.0, 0, 321.0], [0, 560.0, 239.0], [0, 0, 1]])
DIST_TRUE = np.array([-0.12, 0.08, 0.0005, -0.0003, 0.0])
R_TRUE = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # looks along +y, world z up
C_TRUE = np.array([0.0, -3.0, 1.2])
WORLD_BOARD = dict(origin=(-0.24, -0.3, 1.35), x_axis=(1.0, 0, 0), y_axis=(0, 0, -1.0))
SIGMA_INTR_PX, SIGMA_WORLD_PX = 0.05, 0.07
N_SEEDS = 12


def _intrinsics_poses(rng, n=12):
    """Board poses (rvec, tvec) spread over the image at 0.7-1.1 m, tilted up to ~30 deg."""
    centre = board_points(BOARD).mean(axis=0)
    poses = []
    for _ in range(n):
        rvec = rng.uniform(-0.5, 0.5, 3) * np.array([1.0, 1.0, 0.3])
        R = cv2.Rodrigues(rvec)[0]
        u, v, z = rng.uniform(200, 440), rng.uniform(160, 320), rng.uniform(0.7, 1.1)
        tvec = z * np.linalg.solve(K_TRUE, [u, v, 1.0]) - R @ centre
        poses.append((rvec, tvec))
    return poses


def _project(points, rvec, tvec, K, dist):
    return cv2.projectPoints(points.reshape(-1, 1, 3), rvec, tvec, K, dist)[0].reshape(-1, 2)


def _calibrate_once(rng, poses, world_W):
    """One board calibration from noisy corners: the camera with its quality report."""
    obj = board_points(BOARD).astype(np.float32)
    img = [(_project(obj, r, t, K_TRUE, DIST_TRUE) + rng.normal(0, SIGMA_INTR_PX, (len(obj), 2)))
           .astype(np.float32).reshape(-1, 1, 2) for r, t in poses]
    objs = [obj] * len(poses)
    rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(objs, img, SIZE, None, None)
    dist = dist.ravel()[:5]
    cov = intrinsics_covariance(objs, img, K, dist, rvecs, tvecs)
    rvec_true, tvec_true = cv2.Rodrigues(R_TRUE)[0].ravel(), -R_TRUE @ C_TRUE
    uv = _project(world_W, rvec_true, tvec_true, K_TRUE, DIST_TRUE) + rng.normal(0, SIGMA_WORLD_PX, (len(world_W), 2))
    _, rvec, tvec = cv2.solvePnP(world_W, uv.reshape(-1, 1, 2), K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    world_rms = float(np.sqrt(np.mean(np.sum((_project(world_W, rvec, tvec, K, dist) - uv) ** 2, axis=1))))
    quality = {"std": dict(zip(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"), std.ravel()[:9].tolist())),
               "cov": cov.tolist(), "extrinsics_rms_px": world_rms}
    return CameraCalibration("cam0", SIZE, K, dist, rvec.ravel(), tvec.ravel(), float(rms), extra={"quality": quality})


@pytest.fixture(scope="module")
def calibrations():
    rng = np.random.default_rng(5)
    poses = _intrinsics_poses(rng)
    world_W = world_board_points(BOARD, *WORLD_BOARD.values())
    return world_W, [_calibrate_once(rng, poses, world_W) for _ in range(N_SEEDS)]


def test_intrinsics_covariance_diagonal_is_opencv_std(calibrations):
    _, cals = calibrations
    for cal in cals[:3]:
        q = cal.extra["quality"]
        std = np.array([q["std"][k] for k in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")])
        np.testing.assert_allclose(np.sqrt(np.diag(q["cov"])), std, rtol=1e-3)


def test_predicted_rig_projection_std_matches_the_spread_over_noise_seeds(calibrations):
    """Rig points around the world board (as the hook and payload are): predicted vs actual within 1.5x."""
    world_W, cals = calibrations
    axes = (np.linspace(-0.4, 0.4, 3), np.linspace(-0.6, 0.2, 3), np.linspace(0.8, 1.6, 3))
    rig = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    truth = _project(rig, cv2.Rodrigues(R_TRUE)[0].ravel(), -R_TRUE @ C_TRUE, K_TRUE, DIST_TRUE)
    predicted, actual = [], []
    for cal in cals:
        _, J = cv2.projectPoints(rig.reshape(-1, 1, 3), cal.rvec, cal.tvec, cal.K, cal.dist)
        predicted.append(np.einsum("mp,pq,mq->m", J, parameter_cov(cal, world_W), J))
        actual.append((cal.project(rig) - truth).ravel() ** 2)
    ratio = np.sqrt(np.mean(predicted) / np.mean(actual))
    assert 1 / 1.5 < ratio < 1.5, ratio
