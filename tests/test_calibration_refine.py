"""Rig-constrained refinement of the camera extrinsics (calibration/refine.py).

Tracks are exact projections of a known swing through the TRUE calibrations plus 0.2 px
noise (tests/reconstruct_fixtures.py); the refinement starts from the poses solvePnP gives
on a small, far, nearly face-on board's corners with 0.2 px noise, as a real board image does.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from calibration.boards import world_board_points
from calibration.io import CameraCalibration
from calibration.refine import refine_extrinsics
from pipeline.model.geometry import rig_points
from pipeline.reconstruct import reconstruct
from pipeline.reconstruct_std import joint_parameter_cov
from pipeline.session import Session
from reconstruct_fixtures import (FRONT, SIDE, SynthConfig, angle_errors, look_at_camera, make_session,
                                  synth_tracks, truth_angles)

SHORT = SynthConfig(duration_s=8.0, sigma_px=0.2, outlier_rate=0.01, drop_rate=0.0, seed=3)
# a small board (9 x 6, 25 mm squares) 3 m away, nearly face-on to each camera: an ill-conditioned pose
BOARDS = {"cam0": ([1.6, -0.1, 1.5], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]),
          "cam1": ([0.9, -0.5, 1.5], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0])}


def with_boards(session: Session) -> Session:
    """The session with each camera's world-board keys set (BOARDS)."""
    cams = tuple(dataclasses.replace(c, board_origin_m=np.array(BOARDS[c.name][0]), board_x_axis=np.array(
        BOARDS[c.name][1]), board_y_axis=np.array(BOARDS[c.name][2])) for c in session.cameras)
    return dataclasses.replace(session, cameras=cams)


def board_pose(session: Session, true: CameraCalibration, rng, sigma_px: float = 0.2,
               intrinsics_std: np.ndarray | None = None) -> CameraCalibration:
    """The calibration the board image gives: solvePnP on the true corners' pixels + noise. With
    intrinsics_std (9,) (fx fy cx cy k1 k2 p1 p2 k3), the intrinsics are a draw off the truth by that
    std, stated as their covariance, and the pose is solved with them, as a real calibration errs."""
    cam = next(c for c in session.cameras if c.name == true.camera)
    obj = world_board_points(session.board, cam.board_origin_m, cam.board_x_axis, cam.board_y_axis)
    uv = true.project(obj) + rng.normal(0.0, sigma_px, (len(obj), 2))
    K, dist, quality = true.K.copy(), true.dist.copy(), {}
    if intrinsics_std is not None:
        dk = rng.normal(0.0, intrinsics_std)
        K[[0, 1, 0, 1], [0, 1, 2, 2]] += dk[:4]
        dist += dk[4:]
        quality["cov"] = np.diag(np.square(intrinsics_std)).tolist()
    _, rvec, tvec = cv2.solvePnP(obj, uv.reshape(-1, 1, 2), K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    start = dataclasses.replace(true, K=K, dist=dist, rvec=rvec.ravel(), tvec=tvec.ravel())
    quality["extrinsics_rms_px"] = float(np.sqrt(np.mean(np.sum((start.project(obj) - uv) ** 2, axis=1))))
    start.extra = {"quality": quality}
    return start


def rig_pixel_error(cal: CameraCalibration, true: CameraCalibration) -> float:
    """Largest distance (px) between the two calibrations' images of the swinging rig."""
    M, K = rig_points(np.array([1.18, 0.0, 2.21]), truth_angles(np.linspace(0, 8, 200)), 1.0, 0.5)
    P = np.concatenate([M, K])
    return float(np.max(np.linalg.norm(cal.project(P) - true.project(P), axis=1)))


def rmse_deg(session, tracks, calibrations, truth) -> np.ndarray:
    """(4,) RMSE (deg) of reconstruct() on these calibrations."""
    return np.sqrt(np.nanmean(angle_errors(reconstruct(session, tracks, calibrations).angles, truth) ** 2, axis=0))


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory):
    session = with_boards(make_session(tmp_path_factory.mktemp("refine2")))
    true = {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}
    for name, cal in true.items():
        cal.camera = name
    tracks, truth, _ = synth_tracks(session, true, SHORT)
    rng = np.random.default_rng(7)
    start = {name: board_pose(session, cal, rng) for name, cal in true.items()}
    return session, true, tracks, truth, start, refine_extrinsics(session, tracks, start)


def test_two_cameras_recover_the_rig_projections_and_the_angles(two_cameras):
    session, true, tracks, truth, start, result = two_cameras
    assert result.status == "ok"
    assert max(rig_pixel_error(start[n], true[n]) for n in true) > 1.0, "the board poses must be off"
    for name, cal in result.calibrations.items():
        assert rig_pixel_error(cal, true[name]) < 0.3
        np.testing.assert_array_equal(cal.K, start[name].K)
        report = cal.extra["refinement"]
        assert report["rms_after_px"] < 0.3 and report["rms_after_px"] < report["rms_before_px"]
        assert report["frames_used"] <= 200 and report["prior"]["kind"] == "board"
    before, after = rmse_deg(session, tracks, start, truth), rmse_deg(session, tracks, result.calibrations, truth)
    assert np.max(before) > 0.2, before
    assert np.all(after <= 0.1), after


def test_a_calibration_stated_exact_is_held_and_its_neighbours_std_stays_finite(two_cameras):
    """A JSON calibration with rms_px 0 and no std is exact: refined beside a board camera it moved 0.2 deg with
    zero covariance, whose cross-covariance with the other made psi1 / psi2's std NaN (an outside check)."""
    session, true, tracks, truth, start, _ = two_cameras
    exact = dataclasses.replace(true["cam1"], rms_px=0.0, extra={})
    result = refine_extrinsics(session, tracks, {"cam0": start["cam0"], "cam1": exact})
    report = result.calibrations["cam1"].extra["refinement"]
    assert result.status == "ok" and report["rotation_change_deg"] < 1e-3 and report["centre_change_m"] < 1e-4
    assert result.calibrations["cam0"].extra["refinement"]["rotation_change_deg"] > 0.01
    S = joint_parameter_cov(result.calibrations, {"cam0": None, "cam1": None})
    assert np.linalg.eigvalsh(S).min() >= -1e-12 * np.abs(S).max() and not S[15:].any()
    angles = reconstruct(session, tracks, result.calibrations).angles
    assert np.isfinite(angles[[f"{a}_std_deg" for a in ("theta1", "psi1", "theta2", "psi2")]].to_numpy()).all()
    assert np.all(np.sqrt(np.nanmean(angle_errors(angles, truth) ** 2, axis=0)) <= 0.1)


def test_refined_poses_state_their_covariance_with_the_intrinsics(tmp_path):
    """The refined poses' stated covariance (calibration/refine_cov.py) covers their errors together with the
    intrinsics' errors that moved them: Mahalanobis^2 per degree of freedom of all cameras' pose and intrinsics
    errors below but near 1 (0.53 / 0.79 on these two draws: the covariance allows for the tracker's
    sub-pixel biases, which these tracks lack). With the pose-intrinsics correlation's sign flipped it is
    590 / 1760: the pose takes up the intrinsics' error so that the rig stays reprojected, and the angles'
    std rests on that correlation."""
    session = with_boards(make_session(tmp_path))
    true = {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}
    for name, cal in true.items():
        cal.camera = name
    intrinsics_std = np.array([1.0, 1.0, 0.5, 0.5, 2e-3, 0, 0, 0, 0])  # px, px, px, px, k1; the rest known
    stated = np.r_[np.arange(6), 6 + np.flatnonzero(intrinsics_std)]
    stated = np.r_[stated, 15 + stated]
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        tracks, _, _ = synth_tracks(session, true, dataclasses.replace(SHORT, seed=200 + seed))
        start = {name: board_pose(session, cal, rng, intrinsics_std=intrinsics_std) for name, cal in true.items()}
        result = refine_extrinsics(session, tracks, start)
        assert result.status == "ok"
        error = np.concatenate([np.r_[cal.rvec - true[n].rvec, cal.tvec - true[n].tvec,
                                      (cal.K - true[n].K)[[0, 1, 0, 1], [0, 1, 2, 2]], cal.dist - true[n].dist]
                                for n, cal in result.calibrations.items()])[stated]
        cov = joint_parameter_cov(result.calibrations, {name: None for name in true})[np.ix_(stated, stated)]
        assert 0.2 < error @ np.linalg.solve(cov, error) / len(stated) < 2.5
        report = result.calibrations["cam0"].extra["refinement"]
        assert np.shape(report["pose_cov"]) == (6, 6) and np.shape(report["cross_cov"]["cam1"]) == (6, 15)


def test_prior_holds_the_gauge_of_true_poses(tmp_path):
    """Rotating every camera about A changes no marker residual; the prior must keep them in place,
    and board poses whose marker residuals are at the tracking noise are kept as they are."""
    session = make_session(tmp_path)  # calibration files, no board: the default diagonal prior
    true = {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}
    tracks, _, _ = synth_tracks(session, true, SHORT)
    result = refine_extrinsics(session, tracks, true)
    assert result.status == "skipped" and "already explain the markers" in result.reason
    for name, cal in result.calibrations.items():
        report = cal.extra["refinement"]
        assert report["prior"]["kind"] == "diagonal" and not report["applied"]
        assert report["rms_before_px"] <= 2.0 * report["pixel_sigma_px"]
        assert report["rotation_change_deg"] < 0.05 and report["centre_change_m"] < 0.005, report
        assert report["image_change_px"] < 0.3
        np.testing.assert_array_equal(cal.tvec, true[name].tvec)


def test_near_noiseless_tracks_do_not_make_good_board_poses_look_inconsistent():
    """The verdict on two real cases: lossless PNG frames tracked at 0.011 / 0.018 px, whose good
    board poses left 0.147 / 0.111 px of the tracker's own biases (refined, theta1 went 0.011 ->
    0.097 deg), are kept; the bad board pose of an mp4 session, 8x its 0.07 px noise, is refined."""
    from calibration.refine import refinement_verdict
    small = np.array([0.29, 0.23]), np.array([0.015, 0.013])
    status, reason = refinement_verdict(*small, np.array([0.147, 0.111]), np.array([0.011, 0.018]),
                                        np.array([0.54, 0.28]))
    assert status == "skipped" and "biases" in reason
    assert refinement_verdict(*small, np.array([0.57, 0.12]), np.array([0.07, 0.07]), np.array([1.2, 0.4]))[0] == "ok"
    assert refinement_verdict(np.array([6.0, 0.1]), *small[1:], np.array([0.57, 0.12]), np.array([0.07, 0.07]),
                              np.array([1.2, 0.4]))[0] == "rejected"


def test_consistent_board_poses_are_refined_when_that_predicts_smaller_angle_errors(two_cameras):
    """A far world board leaves poses 0.1-0.4 deg off whose markers still look consistent (0.125 / 0.233 px
    against 0.013 px of noise, far-board seed 710); predicted, the angles' std is 0.156 deg refined against
    0.238 with the board poses held, and refining took theta1 0.27 -> 0.20 deg (seed 711: 0.16 -> 0.036)."""
    from calibration.refine import refinement_verdict
    figures = np.array([0.06, 0.06]), np.array([0.006, 0.006]), np.array([0.125, 0.233]), np.array([0.013, 0.013]), \
        np.array([0.38, 0.31])
    assert refinement_verdict(*figures, (0.156, 0.238))[0] == "ok"
    status, reason = refinement_verdict(*figures, (0.05, 0.03))
    assert status == "skipped" and "0.050 deg refined against 0.030 held" in reason
    report = two_cameras[-1].calibrations["cam0"].extra["refinement"]
    assert 0 < report["angle_std_refined_deg"] < report["angle_std_board_deg"]  # bad board poses: refining helps


def test_a_single_camera_is_skipped(tmp_path):
    session = make_session(tmp_path, cameras=("cam1",))
    true = {"cam1": look_at_camera("cam1", SIDE)}
    tracks, _, _ = synth_tracks(session, true, SHORT)
    result = refine_extrinsics(session, tracks, true)
    assert result.status == "skipped" and "two or more cameras" in result.reason
    np.testing.assert_array_equal(result.calibrations["cam1"].rvec, true["cam1"].rvec)


def test_no_usable_tracks_skip_without_an_exception(two_cameras):
    session, _, tracks, _, start, _ = two_cameras
    cases = {"no tracks": tracks.iloc[:0], "only rejected rows": tracks.assign(status="rejected"),
             "too few frames": tracks[tracks["frame"] < 10]}
    for what, bad in cases.items():
        result = refine_extrinsics(session, bad, start)
        assert result.status == "skipped", what
        for name, cal in result.calibrations.items():
            assert cal.extra["refinement"]["status"] == "skipped" and cal.extra["refinement"]["reason"]
            np.testing.assert_array_equal(cal.rvec, start[name].rvec)
            np.testing.assert_array_equal(cal.tvec, start[name].tvec)


def test_a_hook_at_rest_gives_no_geometry(two_cameras):
    session, true, tracks, _, start, _ = two_cameras
    first = tracks[tracks["frame"] == 0].drop(columns="frame")
    still = first.merge(tracks[["frame"]].drop_duplicates(), how="cross")  # every frame the same pixels
    result = refine_extrinsics(session, still, start)
    assert result.status == "skipped" and "geometry" in result.reason
