"""The error budget's prediction against the actual error on a synthetic session with known truth.

The truth session is rendered by the same synthetic rig (a different noise seed, its own
drops and jitter), run through track + reconstruct like a real one; the budget then only
sees the results folder (tracks, angles, calibration), as in a real run.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from fake_results import DT, cameras, write_session
from pipeline.error_budget import calibration_rms, estimate_error_budget, record_std_rms
from pipeline.error_budget_twin import Twin, exact_tracks, render_twin
from pipeline.io_utils import write_csv_atomic, write_json_atomic
from pipeline.platform_log import read_platform_log
from pipeline.reconstruct import reconstruct
from pipeline.reconstruct_std import parameter_cov, perturbed_calibrations
from pipeline.report.artifacts import platform_motion
from pipeline.session import ANGLES, load_session
from pipeline.synth.render import Imaging
from pipeline.track import track_session
from calibration.io import save_calibration

N_FRAMES = 90  # 3.6 s at 25 fps
TRUTH_READ_NOISE_DN = 30.0  # noisier than the twin's default: the budget must find the noise from the tracks
ALIGNMENT = {"offset_s": 0.0, "offset_std_s": 0.0, "drift_ppm": 0.0, "drift_std_ppm": 0.0, "method": "manual",
             "quality": 1.0}


def truth_rad(t):
    """Known swing: (N,) s -> (N, 4) rad."""
    amp = np.radians([9.0, 6.0, 12.0, 7.0])
    return amp * np.exp(-0.1 * t[..., None]) * np.sin(2 * np.pi * np.array([0.55, 0.5, 0.8, 0.75]) * t[..., None]
                                                     + np.array([0.3, 1.0, 0.2, 0.9]))


def _frame_pattern(rng):
    """Counters with a few dropped frames and times with 1 ms jitter (DataFrame frame, t_s)."""
    k = np.arange(N_FRAMES)
    k = k[~np.isin(k, rng.choice(np.arange(5, N_FRAMES - 5), 4, replace=False))]
    return pd.DataFrame({"frame": k, "t_s": k * DT + rng.normal(0, 0.001, k.size)})


@pytest.fixture(scope="module")
def synthetic_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("budget")
    cams = cameras(image_size=(640, 480), focal_px=380.0, rms_px=0.0)
    folder = write_session(root / "s", n_frames=N_FRAMES, cams=cams)
    session = load_session(folder)
    cals = {c.camera: c for c in cams}
    rng = np.random.default_rng(3)
    for c in session.cameras:
        shutil.rmtree(c.source)
    twin = Twin(session, cals, platform_motion(session, ALIGNMENT, np.arange(N_FRAMES) * DT), truth_rad,
                {c.name: _frame_pattern(rng) for c in session.cameras}, {c.name: 0.004 for c in session.cameras},
                {c.name: False for c in session.cameras})
    render_twin(twin, folder, Imaging(read_noise_dn=TRUTH_READ_NOISE_DN), seed=11)
    session = load_session(folder)
    tracks = track_session(session, cals)
    plog = read_platform_log(session.platform.log)
    angles = reconstruct(session, tracks, cals, plog, ALIGNMENT).angles
    results = folder / "results"
    for c in cams:
        save_calibration(c, results / "calibration" / f"{c.camera}.json")
    write_csv_atomic(results / "tracks.csv", tracks)
    write_csv_atomic(results / "angles.csv", angles)
    write_json_atomic(results / "alignment.json", ALIGNMENT)
    return session, twin, results, angles


def test_budget_predicts_the_actual_error_within_1_5x(synthetic_run):
    session, _, results, angles = synthetic_run
    budget = estimate_error_budget(session, results, twin_duration_s=10.0, calibration_draws=1, seed=5)
    t = angles["t_s"].to_numpy()
    keep = (t >= t[0] + budget["trim_s"]) & (t <= t[-1] - budget["trim_s"])
    truth = np.degrees(truth_rad(t[keep]))
    for i, a in enumerate(ANGLES):
        actual = float(np.sqrt(np.mean((angles[f"{a}_deg"].to_numpy()[keep] - truth[:, i]) ** 2)))
        predicted = budget["angles"][a]["total_deg"]
        assert actual / 1.5 <= predicted <= 1.5 * actual, (a, predicted, actual)
    assert set(budget["angles"]["theta1"]["sources"]) == {"pixel_noise", "calibration", "sphere_bias", "motion_blur",
                                                          "timing_jitter", "dropped_frames", "clock_alignment"}
    assert budget["angles"]["theta1"]["sources"]["clock_alignment"] == 0.0  # no platform log: no clock to align
    assert budget["angles"]["theta1"]["sources"]["calibration"] == 0.0  # rms_px 0: an exact calibration
    assert budget["calibration_term"] == "linear, whole record"
    assert budget["calibration_monte_carlo_deg"]["theta1"] == 0.0
    assert budget["n_frames"] == sum(N_FRAMES - 4 for _ in session.cameras)
    assert budget["measurement_share"] == {}  # no fit: nothing to compare with
    json.dumps(budget)  # JSON-serialisable as is


def test_a_twin_that_cannot_be_reconstructed_says_it_is_the_twin(synthetic_run, monkeypatch):
    """The twin's reconstruction error named tracks.csv, the session's file, which was fine (sweep 6)."""
    import pipeline.error_budget as budget_module
    from pipeline.errors import StageError

    def fails(*args, **kwargs):
        raise StageError("tracks.csv: no usable hook measurement (status ok) in any calibrated camera")

    session, _, results, _ = synthetic_run
    monkeypatch.setattr(budget_module, "reconstruct", fails)
    with pytest.raises(StageError, match=r"closed-loop twin .* could not be reconstructed: tracks.csv: no usable hook"):
        estimate_error_budget(session, results, twin_duration_s=2.0, calibration_draws=1, seed=5)


def test_exact_tracks_toggle_each_effect(synthetic_run):
    _, twin, _, _ = synthetic_run
    base = exact_tracks(twin)
    assert len(base) == 2 * 2 * N_FRAMES and (base["status"] == "ok").all()
    dropped = exact_tracks(twin, drops=True)
    assert len(dropped) == 2 * 2 * (N_FRAMES - 4)
    jit = exact_tracks(twin, jitter=True)
    assert not np.allclose(jit["t_s"], base["t_s"]) and np.allclose(jit["t_s"], base["t_s"], atol=0.006)
    blur = exact_tracks(twin, blur=True)
    shift = np.hypot(blur["u_px"] - base["u_px"], blur["v_px"] - base["v_px"])
    assert 0 < shift.max() < 0.5  # averaging a 4 ms exposure moves the centroid by a fraction of a pixel
    noisy = exact_tracks(twin, sigma_px={"cam0": 0.3, "cam1": 0.3}, rng=np.random.default_rng(0))
    assert np.std(noisy["u_px"] - base["u_px"]) == pytest.approx(0.3, rel=0.15)


def test_calibration_draws_follow_the_calibration_covariance():
    """The Monte Carlo draws from parameter_cov, the per-frame std's covariance; an exact calibration stays put."""
    cal = cameras(rms_px=0.4)[0]
    cov = np.diag([2.0, 2.0, 1.0, 1.0, 1e-3, 0, 0, 0, 0]) ** 2
    cov[0, 1] = cov[1, 0] = 0.9 * 4.0  # fx-fy correlated, as a board calibration makes them
    cal.extra = {"quality": {"std": {"fx": 2.0, "fy": 2.0, "cx": 1.0, "cy": 1.0}, "cov": cov.tolist(),
                             "pose_std": [1e-3, 2e-3, 1e-3, 0.004, 0.004, 0.002]}}
    rng = np.random.default_rng(1)
    draws = [perturbed_calibrations({"c": cal}, rng, {"c": None})["c"] for _ in range(400)]
    d = np.array([[x.K[0, 0] - cal.K[0, 0], x.K[1, 1] - cal.K[1, 1], x.dist[0] - cal.dist[0]] for x in draws])
    assert np.std(d[:, 0]) == pytest.approx(2.0, rel=0.15)
    assert np.corrcoef(d[:, 0], d[:, 1])[0, 1] == pytest.approx(0.9, abs=0.05)
    assert np.std(d[:, 2]) == pytest.approx(1e-3, rel=0.15)
    spread = np.std([x.rvec - cal.rvec for x in draws], axis=0)
    np.testing.assert_allclose(spread, [1e-3, 2e-3, 1e-3], rtol=0.15)  # the file's stated pose std
    np.testing.assert_allclose(np.sqrt(np.diag(parameter_cov(cal, None))[:6]), [1e-3, 2e-3, 1e-3, 0.004, 0.004, 0.002])
    exact = cameras(rms_px=0.0)[1]
    assert all(np.array_equal(perturbed_calibrations({"c": exact}, rng, {"c": None})["c"].K, exact.K) for _ in range(3))

def test_calibration_term_is_robust_to_a_failed_draw():
    rng = np.random.default_rng(0)
    s, noise = 0.05, 0.02
    draws = np.hypot(np.abs(rng.normal(0.0, s, 4000)), noise)
    assert calibration_rms(list(draws), noise) == pytest.approx(s, rel=0.05)
    few = list(draws[:7]) + [13.9]  # one draw whose reconstruction failed
    assert calibration_rms(few, noise) < 3 * s


def test_calibration_term_covers_the_whole_record():
    """A moving platform changes how much a calibration error moves the angles over the record
    (sea5: 0.025 deg over the first 6 s, up to 0.09 deg later): the term is the RMS of the
    angles' own calibration std over every frame, not over the twin's window."""
    t = np.arange(0.0, 30.0, 0.03)
    angles = pd.DataFrame({"t_s": t, "theta1_std_calib_deg": np.where(t < 6.0, 0.02, 0.08),
                           "psi1_std_calib_deg": np.nan})
    term = record_std_rms(angles, "calib")
    assert term["theta1"] == pytest.approx(np.sqrt(0.2 * 0.02**2 + 0.8 * 0.08**2), rel=0.01)
    assert "psi1" not in term  # a column without numbers (a single pendulum's payload) gives no term
    assert record_std_rms(angles[["t_s"]], "calib") == {}  # another tool's angles.csv: the Monte Carlo is used


def test_the_twins_warnings_are_named_as_the_twins(synthetic_run, monkeypatch, caplog):
    """A twin re-runs the session's stages on its own renders: what they warn of read as the session's
    (sweeps 6-7: 'reconstruct: ...' lines after the session's own reconstruction had passed). They are
    logged at INFO, named as the twin's; the session's own stages keep their warnings."""
    import logging

    import pipeline.error_budget as budget_module

    real = budget_module.reconstruct

    def warns(*args, **kwargs):
        logging.getLogger("pipeline.reconstruct").warning("reconstruct: the cameras barely see psi1")
        return real(*args, **kwargs)

    session, _, results, _ = synthetic_run
    monkeypatch.setattr(budget_module, "reconstruct", warns)
    with caplog.at_level(logging.INFO):
        estimate_error_budget(session, results, twin_duration_s=2.0, calibration_draws=1, seed=5)
    said = [r for r in caplog.records if "barely see" in r.getMessage()]
    assert said and all(r.levelno == logging.INFO for r in said)
    assert all(r.getMessage().startswith("error budget twin: reconstruct:") for r in said)
    with caplog.at_level(logging.INFO):
        logging.getLogger("pipeline.reconstruct").warning("reconstruct: after the budget")
    assert caplog.records[-1].levelno == logging.WARNING and caplog.records[-1].getMessage() == "reconstruct: after the budget"
