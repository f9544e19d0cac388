"""Picture-type lag of inter-frame video (pipeline/codec_lag.py): measured, taken out, and only there."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.codec_lag import has_picture_types, on_intra_timing, picture_lags, track_velocity
from pipeline.reconstruct import reconstruct
from reconstruct_fixtures import FRONT, SIDE, SynthConfig, angle_errors, look_at_camera, make_session, synth_tracks

GOP = 12  # OpenCV's mp4v: one intra picture in 12


def _rows(n=1200, lead_s=(-0.0005, -0.003), sigma_px=0.05, seed=0):
    """One track at 30 fps swinging in u and v; its P pictures show it lead_s (u, v) earlier."""
    t = np.arange(n) / 30.0
    true = lambda tt: np.column_stack([300 + 40 * np.sin(2.1 * tt), 200 + 15 * np.sin(3.3 * tt + 1)])  # noqa: E731
    picture = np.where(np.arange(n) % GOP == 0, "I", "P")
    lead = np.where((picture == "P")[:, None], np.asarray(lead_s), 0.0)
    h = 1e-4
    velocity = (true(t + h) - true(t - h)) / (2 * h)
    uv = true(t) + lead * velocity + np.random.default_rng(seed).normal(0, sigma_px, (n, 2))
    rows = pd.DataFrame({"cam": 0, "role": 0, "t_s": t, "picture": picture, "u_px": uv[:, 0], "v_px": uv[:, 1]})
    return rows, true(t)


def test_the_predicted_pictures_lead_is_measured_and_taken_out():
    rows, predicted = _rows()
    velocity = track_velocity(rows, predicted)
    (lag,) = picture_lags(rows, predicted, velocity)
    assert (lag.camera, lag.role, lag.picture, lag.n) == (0, 0, "P", 1100)
    assert np.all(np.abs(lag.lead_s - [-0.0005, -0.003]) < 3 * lag.std_s) and np.all(lag.std_s < 3e-4), lag
    fixed = on_intra_timing(rows, velocity, [lag])
    intra = rows["picture"] == "I"
    np.testing.assert_array_equal(fixed.loc[intra, ["u_px", "v_px"]], rows.loc[intra, ["u_px", "v_px"]])
    (after,) = picture_lags(fixed, predicted, velocity)
    assert np.all(np.abs(after.lead_s) < 3 * after.std_s), after


def test_no_lag_where_there_are_no_picture_types_or_too_few_intra_pictures():
    rows, predicted = _rows()
    assert has_picture_types(rows)
    for kinds in ("", np.nan, "I"):
        assert not has_picture_types(rows.assign(picture=kinds))
    assert not has_picture_types(rows.drop(columns="picture"))
    few = rows.assign(picture=np.where(np.arange(len(rows)) % 24 == 0, "I", "P"))  # 50 intra pictures
    assert picture_lags(few, predicted, track_velocity(few, predicted)) == []


def test_reconstruction_takes_the_payloads_predicted_picture_lag_out(tmp_path):
    """Both cameras' payload lagging 5 ms on their P pictures (the hook not): a relative lag of
    payload and hook, which makes theta2's error follow theta2's rate (what the fit reads as
    damping). The second pass finds the lag in its residuals and takes most of that error out."""
    session = make_session(tmp_path / "s")
    cals = {"cam0": look_at_camera("cam0", FRONT), "cam1": look_at_camera("cam1", SIDE)}
    tracks, truth, _ = synth_tracks(session, cals, SynthConfig(duration_s=24.0, sigma_px=0.1, outlier_rate=0.0,
                                                               drop_rate=0.0))
    tracks["picture"] = np.where(tracks["frame"] % GOP == 0, "I", "P")
    for cam in cals:
        payload = (tracks.camera == cam) & (tracks.marker == "load")
        rate = np.gradient(tracks.loc[payload, ["u_px", "v_px"]].to_numpy(), tracks.loc[payload, "t_s"], axis=0)
        lagged = (tracks.loc[payload, "picture"] == "P").to_numpy()
        tracks.loc[payload & (tracks.picture == "P"), ["u_px", "v_px"]] -= 0.005 * rate[lagged]
    rec = reconstruct(session, tracks, cals, calibration_std=False)
    plain = reconstruct(session, tracks.drop(columns="picture"), cals, calibration_std=False)
    for lag in rec.info["picture_lags"]:
        expected = -0.005 if lag.role == 1 else 0.0
        assert np.all(np.abs(lag.lead_s - expected) < np.maximum(3 * lag.std_s, 1e-3)), lag

    def theta2_lag_s(r):  # the slope of theta2's error on theta2's rate
        err = angle_errors(r.angles, truth)[:, 2]
        rate = np.gradient(truth[: len(err), 2], r.angles["t_s"].to_numpy()[: len(err)])
        return np.polyfit(rate, err, 1)[0]
    assert abs(theta2_lag_s(plain)) > 2e-3  # the lag shows in theta2
    assert abs(theta2_lag_s(rec)) < 0.4 * abs(theta2_lag_s(plain)), (theta2_lag_s(rec), theta2_lag_s(plain))
