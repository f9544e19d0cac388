"""Round trip: pipeline/synth session -> calibrate -> track -> reconstruct, against truth/truth.csv.

Small sessions (4 s, 320 x 240, light rendering) keep this quick. Tracking and the filter
are checked through the true calibrations (truth/<cam>.json), and the whole chain through
calibration.calibrate_camera's board calibrations (8 cm squares: at 320 x 240 the 6 cm
board's world image is too small to be found).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from calibration import calibrate_camera
from calibration.io import load_calibration
from pipeline.reconstruct import reconstruct
from pipeline.reconstruct_bias import SLOW_ERROR_PRIOR_PX
from pipeline.session import ANGLES, load_session
from pipeline.synth import synthesize
from pipeline.track import track_session

SCENARIO = Path(__file__).resolve().parents[1] / "sample_data" / "free_swing" / "scenario.toml"
_SMALL = {'duration_s = 20.0\nboard_poses = 14': 'duration_s = 4.0\nboard_poses = 8',
          'square_m = 0.06': 'square_m = 0.08',  # at 320 x 240 a 6 cm chessboard's world image is too small to find
          'format = "mp4"': 'format = "png"', 'exposure_s = 0.004': 'exposure_s = 0.004\nsubsteps = 2\nsupersample = 2',
          'image_size = [640, 480]': 'image_size = [320, 240]', 'focal_px = [560.0, 560.0]': 'focal_px = [280.0, 280.0]',
          'focal_px = [600.0, 600.0]': 'focal_px = [300.0, 300.0]', 'principal_px = [322.4, 238.1]': 'principal_px = [161.2, 119.1]',
          'principal_px = [318.7, 241.6]': 'principal_px = [159.3, 120.8]'}
_GREY = {'appearance = "color"\nbgr = [40, 40, 210]': 'appearance = "bright"',
         'appearance = "color"\nbgr = [210, 90, 30]': 'appearance = "bright"', 'format = "png"': 'format = "png"\ncolor = "gray"',
         'position_m = [1.25, -3.2, 1.45]': 'position_m = [2.9, -2.4, 3.2]', 'look_at_m = [1.2, 0.0, 1.4]': 'look_at_m = [1.2, 0.0, 1.3]'}


def _scenario(folder: Path, grey: bool) -> Path:
    text = SCENARIO.read_text()
    for old, new in _SMALL.items():
        text = text.replace(old, new)
    if grey:  # one grey camera, bright markers, looking down ~35 deg
        text = text[: text.index('[[synth.camera]]\nname = "cam1"')]
        for old, new in _GREY.items():
            text = text.replace(old, new)
    path = folder / ("grey.toml" if grey else "colour.toml")
    path.write_text(text)
    return path


def _session(tmp_path_factory, grey: bool):
    folder = tmp_path_factory.mktemp("grey" if grey else "colour")
    session = load_session(synthesize(_scenario(folder, grey), folder / "session"))
    true_cals = {c.name: load_calibration(session.path / "truth" / f"{c.name}.json") for c in session.cameras}
    tracks = track_session(session, true_cals)
    return session, tracks, true_cals


@pytest.fixture(scope="module")
def colour(tmp_path_factory):
    return _session(tmp_path_factory, grey=False)


@pytest.fixture(scope="module")
def grey(tmp_path_factory):
    return _session(tmp_path_factory, grey=True)


def _scores(session, rec):
    """Per angle (4,): RMSE deg, rms std / RMSE, fraction within 2 std; and the fraction of rows estimated."""
    truth = pd.read_csv(session.path / "truth" / "truth.csv")
    n = min(len(truth), len(rec.angles))
    err = rec.angles[[f"{a}_deg" for a in ANGLES]].to_numpy()[:n] - truth[[f"{a}_deg" for a in ANGLES]].to_numpy()[:n]
    std = rec.angles[[f"{a}_std_deg" for a in ANGLES]].to_numpy()[:n]
    rmse = np.sqrt(np.mean(err**2, axis=0))
    return rmse, np.sqrt(np.mean(std**2, axis=0)) / rmse, np.mean(np.abs(err) <= 2 * std, axis=0), \
        np.isfinite(err).all(axis=1).mean()


def assert_reconstruction_ok(session, rec, max_rmse, max_ratio=2.0):
    rmse, ratio, inside, estimated = _scores(session, rec)
    assert estimated >= 0.99
    assert np.all(rmse <= max_rmse), rmse
    assert np.all((ratio > 0.5) & (ratio < max_ratio)), ratio
    assert np.all(inside > 0.7), inside  # measured 0.73-0.99 on 130 rows of correlated errors (target ~0.95)


def test_two_colour_cameras_round_trip(colour):
    session, tracks, cals = colour
    assert_reconstruction_ok(session, reconstruct(session, tracks, cals, calibration_std=False), 0.1)  # exact calibrations


def test_one_grey_camera_round_trip(grey):
    session, tracks, cals = grey
    assert_reconstruction_ok(session, reconstruct(session, tracks, cals, calibration_std=False), 0.3)  # exact calibrations


def test_two_colour_cameras_with_estimated_calibration(colour):
    """The whole chain through the board calibrations (measured with the 8 x 8 board rendering:
    std / RMSE 1.59 / 1.52 / 1.05 / 2.26; 4 x 4: 1.15 / 1.01 / 1.89 / 1.93).

    The std includes the calibration's expected error, and this session is one calibration
    draw, which falls below half its std a third of the time (the 16-seed ensemble of
    docs/reconstruction.md: the share is right on average); so the upper bound here is 3, the
    lower one, the dangerous side (a std too small), stays 0.5.
    """
    session, tracks, _ = colour
    cals = {c.name: calibrate_camera(session, c) for c in session.cameras}
    rec = reconstruct(session, tracks, cals)
    assert_reconstruction_ok(session, rec, 0.1, max_ratio=3.0)
    # estimated calibrations: the cameras' disagreement (0.104 px beyond the calibrations' here) is mostly
    # theirs; only up to the tracker's measured size counts as tracking
    assert rec.info["slow_error_px"] == SLOW_ERROR_PRIOR_PX
    assert (rec.angles[[f"{a}_std_slow_deg" for a in ANGLES]] > 0).all().all()


def test_slow_tracking_errors_measured_and_in_the_std(colour):
    """Every track offset by its own constant N(0, 0.15 px) per axis, exact calibrations, six draws:
    the cameras' disagreement gives sigma_b (0.157 px pooled) and the std covers the angles'
    errors (ensemble std / RMSE 1.26 / 1.07 / 1.20 / 1.62). One draw is four degrees of freedom
    of disagreement, hence the pooling."""
    session, tracks, cals = colour
    sigmas, rmse, std = [], [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        biased = tracks.copy()
        for idx in biased.groupby(["camera", "marker"]).groups.values():
            biased.loc[idx, ["u_px", "v_px"]] += rng.normal(0.0, 0.15, 2)
        rec = reconstruct(session, biased, cals, calibration_std=False)
        r, ratio, _, _ = _scores(session, rec)
        sigmas.append(rec.info["slow_error_px"])
        rmse.append(r)
        std.append(ratio * r)
    assert np.sqrt(np.mean(np.square(sigmas))) == pytest.approx(0.15, rel=0.25)
    ensemble = np.sqrt(np.mean(np.square(std), axis=0) / np.mean(np.square(rmse), axis=0))
    assert np.all((ensemble > 0.6) & (ensemble < 2.0)), ensemble
