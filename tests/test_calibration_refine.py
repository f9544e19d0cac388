"""Rig-constrained refinement of the camera extrinsics (calibration/refine.py).

Tracks are exact projections of a known swing through the TRUE calibrations plus 0.2 px
noise (tests/reconstruct_fixtures.py); the refinement starts from extrinsics perturbed by
about a degree and several centimetres, as a poorly seen board leaves them.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from calibration.io import CameraCalibration
from calibration.refine import refine_extrinsics
from pipeline.model.geometry import rig_points
from pipeline.reconstruct import reconstruct
from reconstruct_fixtures import (FRONT, SIDE, SynthConfig, angle_errors, look_at_camera, make_session,
                                  synth_tracks, truth_angles)

SHORT = SynthConfig(duration_s=8.0, sigma_px=0.2, outlier_rate=0.01, drop_rate=0.0, seed=3)


def perturbed(cal: CameraCalibration, rot_deg: float, shift_m, axis) -> CameraCalibration:
    """cal rotated by rot_deg about ``axis`` (camera frame) and its centre moved by shift_m (3,)."""
    w = np.radians(rot_deg) * np.asarray(axis, float) / np.linalg.norm(axis)
    R = cv2.Rodrigues(w)[0] @ cal.R
    centre = cal.centre_W + np.asarray(shift_m, float)
    return dataclasses.replace(cal, rvec=cv2.Rodrigues(R)[0].ravel(), tvec=-R @ centre)


def rig_pixel_error(cal: CameraCalibration, true: CameraCalibration) -> float:
    """Largest distance (px) between the two calibrations' images of the swinging rig."""
    M, K = rig_points(np.array([1.18, 0.0, 2.21]), truth_angles(np.linspace(0, 8, 200)), 1.0, 0.5)
    P = np.concatenate([M, K])
    return float(np.max(np.linalg.norm(cal.project(P) - true.project(P), axis=1)))


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory):
    session = make_session(tmp_path_factory.mktemp("refine2"))
    true = {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}
    tracks, truth, _ = synth_tracks(session, true, SHORT)
    start = {"cam0": perturbed(true["cam0"], 0.8, [0.04, -0.02, 0.03], [1, 2, 0.5]),
             "cam1": perturbed(true["cam1"], 0.6, [-0.03, 0.03, -0.02], [-1, 0.5, 1])}
    return session, true, tracks, truth, start, refine_extrinsics(session, tracks, start)


def test_two_cameras_recover_the_rig_projections_and_the_angles(two_cameras):
    session, true, tracks, truth, start, result = two_cameras
    assert result.status == "ok"
    for name, cal in result.calibrations.items():
        assert rig_pixel_error(start[name], true[name]) > 5.0, "the perturbation must matter"
        assert rig_pixel_error(cal, true[name]) < 0.3
        np.testing.assert_array_equal(cal.K, start[name].K)
        report = cal.extra["refinement"]
        assert report["rms_after_px"] < 0.3 < report["rms_before_px"]
        assert report["frames_used"] <= 200 and report["prior"]["kind"] == "diagonal"
    before = np.sqrt(np.nanmean(angle_errors(reconstruct(session, tracks, start).angles, truth) ** 2, axis=0))
    after = np.sqrt(np.nanmean(angle_errors(reconstruct(session, tracks, result.calibrations).angles,
                                            truth) ** 2, axis=0))
    assert np.all(before > 0.3), before
    assert np.all(after <= 0.1), after


def test_prior_keeps_a_single_camera_in_place(tmp_path):
    session = make_session(tmp_path, cameras=("cam1",))
    true = {"cam1": look_at_camera("cam1", SIDE)}
    tracks, _, _ = synth_tracks(session, true, SHORT)
    result = refine_extrinsics(session, tracks, true)
    report = result.calibrations["cam1"].extra["refinement"]
    assert result.status == "ok"
    assert report["rotation_change_deg"] < 0.1 and report["centre_change_m"] < 0.01, report
    assert rig_pixel_error(result.calibrations["cam1"], true["cam1"]) < 0.3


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
