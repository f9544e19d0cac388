"""The grey-box fit on synthetic sessions with a known truth (model-simulated angles + noise)."""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import pandas as pd
import pytest

import align_fit_synth as synth
from pipeline.errors import SessionError
from pipeline.fit import fit_session
from pipeline.fit_data import FitData, covered
from pipeline.io_utils import write_json_atomic
from pipeline.model import log_motion, params_from_session, sinusoidal_motion, still_motion
from pipeline.platform_log import read_platform_log
from pipeline.session import ANGLES, Fit

TRUTH = {"antiswing.k_l": 0.5, "rig.damping.theta1_n_m_s": 2.0, "rig.damping.psi1_n_m_s": 2.0,
         "rig.damping.theta2_n_m_s": 0.5, "rig.damping.psi2_n_m_s": 0.5}
GUESS = synth.ANTISWING_TOML.format(k_l=0.3, c1=1.0, p1=1.0, c2=0.3)


def _sessions(tmp_path, free: str, truth_toml=None, guess_toml=GUESS, double=True):
    truth = synth.write_session(tmp_path / "truth", truth_toml or synth.ANTISWING_TOML.format(
        k_l=0.5, c1=2.0, p1=2.0, c2=0.5), double=double)
    guess = synth.write_session(tmp_path / "guess", guess_toml + f"\n[fit]\nfree = {free}\n", double=double)
    return truth, guess


def test_fit_recovers_k_l_damping_and_state(tmp_path):
    truth_s, guess_s = _sessions(tmp_path, '["damping", "k_l", "initial_state"]')
    truth = params_from_session(truth_s)
    t = np.arange(0.0, 30.0, synth.FRAME_S)
    aligned = synth.measured_angles(truth, sinusoidal_motion(truth_s.simulation.excitation), [10] * 4, [0] * 4, t)
    result = fit_session(guess_s, aligned, None, None)
    out = result.to_json()
    par = out["parameters"]
    assert par["antiswing.k_l"]["value"] == pytest.approx(0.5, rel=0.05)
    for name, value in TRUTH.items():
        assert par[name]["value"] == pytest.approx(value, rel=0.2), name
    for name in ("antiswing.k_l", "rig.damping.theta1_n_m_s", "simulation.initial_deg.theta1"):
        truth_value = TRUTH.get(name, 10.0)
        assert abs(par[name]["value"] - truth_value) < 2 * par[name]["std"], name
    assert all(out["metrics"][a]["fit_percent"] >= 95.0 for a in ANGLES)
    assert all(out["metrics"][a]["rmse_deg"] == pytest.approx(0.05, rel=0.2) for a in ANGLES)  # the noise level
    # contract shape: bounds, fixed parameters, correlation, whiteness, swing numbers, tables
    assert par["rig.main_cable_m"] == {"value": 1.0, "std": 0.0, "bounds": [0.8, 1.2], "free": False}
    n_free = sum(p["free"] for p in par.values())
    corr = np.array(out["correlation"]["matrix"])
    assert corr.shape == (n_free, n_free) and np.allclose(np.diag(corr), 1.0)
    assert 0.5 <= out["whiteness"]["theta1"]["fraction_inside"] <= 1.0
    assert out["swing"]["theta1"]["swing_reduction_percent_simulated"] == pytest.approx(
        out["swing"]["theta1"]["swing_reduction_percent_measured"], abs=5.0)
    assert list(result.simulation.columns) == ["t_s", *(f"{a}_deg" for a in ANGLES)]
    assert np.allclose(result.simulation["t_s"], t) and len(result.residuals) == t.size
    write_json_atomic(tmp_path / "fit.json", out)  # numpy numbers and infinite bounds must serialise
    back = json.loads((tmp_path / "fit.json").read_text())
    assert back["parameters"]["antiswing.k_l"]["bounds"] == [0.0, None]


def test_fit_on_a_camera_clock_counting_unix_time(tmp_path):
    """t_s ~ 1.8e9 s (a capture tool's wall clock): the same fit as from t = 0. Integrated on the
    camera clock itself, every step's time was rounded (2.4e-7 s spacing) and the damping came out
    76 % low on a sweep session."""
    truth_s, guess_s = _sessions(tmp_path, '["damping", "k_l", "initial_state"]')
    t = 1_765_770_000.0 + np.arange(0.0, 20.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), sinusoidal_motion(truth_s.simulation.excitation),
                                    [10] * 4, [0] * 4, t)
    result = fit_session(guess_s, aligned, None, None)
    par = result.to_json()["parameters"]
    for name, value in TRUTH.items():
        assert par[name]["value"] == pytest.approx(value, rel=0.2), name
    assert np.array_equal(result.simulation["t_s"], t) and result.to_json()["window_s"][0] == t[0]


def test_fit_driven_by_the_aligned_log_finds_a_residual_offset(tmp_path):
    offset, drift = 3.217, 40.0
    truth_s, guess_s = _sessions(tmp_path, '["k_l", "initial_state", "fit.time_offset_s"]',
                                 guess_toml=synth.ANTISWING_TOML.format(k_l=0.3, c1=2.0, p1=2.0, c2=0.5))
    # truth driven by the exact (noise-free, dense) sea; the fit sees a noisy 50 Hz log of it
    synth.platform_log_frame(-5.0, 30.0, rate_hz=400.0, noise_deg=0.0).to_csv(tmp_path / "exact.csv", index=False)
    exact = log_motion(read_platform_log(tmp_path / "exact.csv"), offset, drift, lam=1e-12)
    synth.platform_log_frame(-5.0, 30.0, rate_hz=50.0).to_csv(tmp_path / "platform.csv", index=False)
    plog = read_platform_log(tmp_path / "platform.csv")
    t = np.arange(0.0, 20.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), exact, [5] * 4, [0] * 4, t)
    alignment = {"offset_s": offset + 0.01, "drift_ppm": drift}  # a 10 ms alignment error for the fit to find
    out = fit_session(guess_s, aligned, plog, alignment).to_json()
    dt = out["parameters"]["fit.time_offset_s"]
    assert abs(dt["value"] + 0.01) < max(2 * dt["std"], 2e-3)
    assert out["parameters"]["antiswing.k_l"]["value"] == pytest.approx(0.5, rel=0.05)
    assert out["excitation"] == "platform_log" and out["alignment_offset_s"] == pytest.approx(offset + 0.01)
    # the log's noise is a random input: its bootstrap share is in the std, never below the residuals' share
    assert "platform-log noise" in out["std_method"]
    names = [n for n, p in out["parameters"].items() if p["free"]]
    input_std = dict(zip(names, out["std_detail"]["input_std"]))
    assert 0.0 < input_std["antiswing.k_l"] <= out["parameters"]["antiswing.k_l"]["std"]
    assert all(out["metrics"][a]["fit_percent"] >= 95.0 for a in ANGLES)


def test_free_swing_single_pendulum_keeps_k_l_fixed(tmp_path, caplog):
    free_swing = "[rig.damping]\ntheta1_n_m_s = {c}\npsi1_n_m_s = {c}\n"
    # k_l named in [fit] free by the user (here first): a warning; by the default list only: said at INFO
    truth_s, guess_s = _sessions(tmp_path, '["k_l", "damping", "initial_state"]', free_swing.format(c=3.0),
                                 free_swing.format(c=1.0), double=False)
    t = np.arange(0.0, 20.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), still_motion(), [8, 5, 0, 0], [0, 3, 0, 0], t)
    with caplog.at_level(logging.WARNING):
        out = fit_session(guess_s, aligned, None, None).to_json()
    assert "antiswing.k_l stays fixed because antiswing is disabled" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        fit_session(dataclasses.replace(guess_s, fit=Fit()), aligned, None, None)
    assert "stays fixed" not in caplog.text
    par = out["parameters"]
    assert par["antiswing.k_l"]["free"] is False and "rig.damping.theta2_n_m_s" not in par
    assert par["rig.damping.theta1_n_m_s"]["value"] == pytest.approx(3.0, rel=0.2)
    assert out["metrics"]["theta2"] is None and out["metrics"]["theta1"]["fit_percent"] >= 95.0


def test_unknown_free_parameter_names_the_key(tmp_path):
    truth_s, guess_s = _sessions(tmp_path, '["rig.damping.theta9_n_m_s"]')
    aligned = synth.measured_angles(params_from_session(truth_s), still_motion(), [5] * 4, [0] * 4,
                                    np.arange(0.0, 1.0, synth.FRAME_S))
    with pytest.raises(SessionError, match=r"session\.toml: key 'fit\.free'.*theta9"):
        fit_session(guess_s, aligned, None, None)


def test_fit_estimates_the_reconstructions_constant_calibration_offsets(tmp_path):
    """A constant error per angle (a calibration's) is estimated as a measurement offset
    within its prior (the *_std_calib_deg columns), not absorbed by the model's parameters."""
    truth_s, guess_s = _sessions(tmp_path, '["damping", "k_l", "initial_state"]')
    truth = params_from_session(truth_s)
    t = np.arange(0.0, 30.0, synth.FRAME_S)
    aligned = synth.measured_angles(truth, sinusoidal_motion(truth_s.simulation.excitation), [10] * 4, [0] * 4, t)
    bias = np.array([0.08, -0.06, 0.05, -0.1])
    for a, b in zip(ANGLES, bias):
        aligned[f"{a}_deg"] += b
        aligned[f"{a}_std_calib_deg"] = 0.1
    result = fit_session(guess_s, aligned, None, None)
    out = result.to_json()
    offsets = out["measurement_offsets"]
    for a, b in zip(ANGLES, bias):
        assert offsets[a]["prior_std"] == pytest.approx(0.1)
        assert abs(offsets[a]["value"] - b) < max(2 * offsets[a]["std"], 0.01), a
    assert out["parameters"]["rig.damping.theta1_n_m_s"]["value"] == pytest.approx(2.0, rel=0.2)
    assert all(out["metrics"][a]["rmse_deg"] == pytest.approx(0.05, rel=0.2) for a in ANGLES)  # the noise, not the bias
    # simulation.csv is the fitted prediction of the measured angles (model + offsets), as the metrics use
    resid = aligned[[f"{a}_deg" for a in ANGLES]].to_numpy() - result.simulation[[f"{a}_deg" for a in ANGLES]].to_numpy()
    assert np.abs(resid.mean(axis=0)).max() < 0.01


def test_fit_without_calibration_std_has_no_offsets(tmp_path):
    truth_s, guess_s = _sessions(tmp_path, '["damping", "k_l", "initial_state"]')
    t = np.arange(0.0, 10.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), sinusoidal_motion(truth_s.simulation.excitation),
                                    [10] * 4, [0] * 4, t)
    assert fit_session(guess_s, aligned, None, None).to_json()["measurement_offsets"] == {}


def test_a_window_beyond_the_record_fits_what_there_is_and_says_so(tmp_path, caplog):
    import dataclasses
    truth_s, guess_s = _sessions(tmp_path, '["damping"]')
    aligned = synth.measured_angles(params_from_session(truth_s), still_motion(), [5] * 4, [0] * 4,
                                    np.arange(0.0, 3.0, synth.FRAME_S))
    guess_s = dataclasses.replace(guess_s, fit=dataclasses.replace(guess_s.fit, window_s=(1.0, 15.0)))
    with caplog.at_level(logging.WARNING):
        result = fit_session(guess_s, aligned, None, None)
    assert "key 'fit.window_s' [1, 15] s reaches beyond the record (0.000 to 2.970 s)" in caplog.text
    assert result.info["window_s"] == pytest.approx([1.02, 2.97], abs=0.011)


@pytest.mark.parametrize("period_s", [6.0, 0.9])
def test_the_fit_does_not_simulate_through_an_untrusted_log_gap(tmp_path, caplog, period_s):
    """0.4 s missing from the log at 4 s. Its fill drives the simulation: in a swell (6 s) it is trusted
    and the window stays whole; at a pendulum's period (0.9 s) it is a guess that would stay in the
    swing after it, so the fit keeps the longest stretch beside it (from 4.43 s: the gap and three samples of
    the spline's ringing) and says so."""
    session = synth.write_session(tmp_path / "s", GUESS)
    t = np.arange(0.0, 12.0, 0.01)
    roll = 1.5 * np.sin(2 * np.pi * t / period_s)
    frame = pd.DataFrame({"t_s": t, "roll_deg": roll, "pitch_deg": 0.5 * roll})
    frame[(t < 4.0) | (t > 4.4)].to_csv(tmp_path / "platform.csv", index=False)
    plog = read_platform_log(tmp_path / "platform.csv")
    t_cam = np.arange(0.5, 11.0, synth.FRAME_S)
    data = FitData(t_cam, np.zeros((t_cam.size, 4)), np.ones((t_cam.size, 4)))
    with caplog.at_level(logging.WARNING):
        kept = covered(data, plog, 0.0, 0.0, (0.0, 12.0), session.rig)
    if period_s > 1.0:
        assert kept.t.size == t_cam.size and "longest stretch" not in caplog.text
    else:
        assert kept.t[0] == pytest.approx(4.46, abs=0.031) and kept.t[-1] == t_cam[-1]
        assert "the fit simulates only camera time 4.4" in caplog.text


def test_restarts_keep_the_lowest_cost_and_report_the_minima(tmp_path, monkeypatch):
    """A first solve stopped far from the minimum (two iterations): the restarts must go on to it."""
    import pipeline.fit as fit

    stopped = {}

    def two_iterations(problem, bar):
        res = fit.least_squares(problem.residuals, problem.x0, jac=problem.jacobian, bounds=problem.bounds,
                                method="trf", loss="soft_l1", f_scale=fit.F_SCALE, x_scale=problem.x_scale,
                                max_nfev=2)
        stopped["cost"] = res.cost
        return problem, res, {"nfev": res.nfev, "njev": res.njev or 0, "n_simulations": problem.n_simulations}

    monkeypatch.setattr(fit, "_solve_passes", two_iterations)
    truth_s, guess_s = _sessions(tmp_path, '["damping", "k_l", "initial_state"]')
    t = np.arange(0.0, 15.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), sinusoidal_motion(truth_s.simulation.excitation),
                                    [10] * 4, [0] * 4, t)
    out = fit_session(guess_s, aligned, None, None).to_json()
    minima = out["std_detail"]["minima"]
    assert minima["restarts"] == 2 and out["cost"] == min(minima["costs"]) < 0.5 * stopped["cost"]
    assert out["parameters"]["antiswing.k_l"]["value"] == pytest.approx(0.5, rel=0.05)
    assert minima["weights"][0] == 1.0 and len(minima["weights"]) == len(minima["costs"])
    # the threshold the replacement passed (the report states the rule with it)
    assert fit.SIGNIFICANT_COST <= minima["significant_cost"] < stopped["cost"] - out["cost"]


@pytest.mark.parametrize("window", [None, (1.0, 12.0)])
def test_a_fixed_initial_state_is_the_sessions_at_the_record_start(tmp_path, caplog, window):
    """free = cable lengths only: the fixed start is [simulation]'s at the record's start (the lengths
    then come out right); a window starting later keeps the data's estimate and says so."""
    start = "\n[simulation]\ninitial_deg = [10.0, 10.0, 10.0, 10.0]\ninitial_rate_deg_s = [0.0, 0.0, 0.0, 0.0]\n"
    truth_s, guess_s = _sessions(tmp_path, '["cable_lengths"]' + (f"\nwindow_s = {list(window)}" if window else ""),
                                 guess_toml=synth.ANTISWING_TOML.format(k_l=0.5, c1=2.0, p1=2.0, c2=0.5) + start)
    t = np.arange(0.0, 12.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), sinusoidal_motion(truth_s.simulation.excitation),
                                    [10] * 4, [0] * 4, t)
    with caplog.at_level(logging.WARNING):
        par = fit_session(guess_s, aligned, None, None).to_json()["parameters"]
    if window is None:
        for name, true in (("rig.main_cable_m", 1.0), ("rig.link_cable_m", 0.5)):
            assert abs(par[name]["value"] - true) < max(3 * par[name]["std"], 1e-3), name
        assert par["simulation.initial_rate_deg_s.psi2"]["value"] == 0.0
    else:
        assert "the initial state is fixed but the window starts at 1.0" in caplog.text


def test_fit_estimates_an_inter_frame_codecs_angle_lag(tmp_path, monkeypatch):
    """theta2 measured 3 ms late (a picture lag): with a camera on inter-frame video the fit
    models each angle's lag (prior INTER_FRAME_LAG_PRIOR_S) and recovers it; without the lag
    term the same data put the payload's damping 37 % off (z +10)."""
    import pipeline.fit_data as fit_data

    truth_s, guess_s = _sessions(tmp_path, '["damping", "k_l", "initial_state"]')
    truth = params_from_session(truth_s)
    motion = sinusoidal_motion(truth_s.simulation.excitation)
    t = np.arange(0.0, 20.0, synth.FRAME_S)
    aligned = synth.measured_angles(truth, motion, [10] * 4, [0] * 4, t)
    fine_t = np.arange(0.0, 20.0, 1e-3)  # the clean swing, finely sampled, to read theta2 3 ms late
    fine = synth.measured_angles(truth, motion, [10] * 4, [0] * 4, fine_t, noise_deg=0.0)["theta2_deg"]
    aligned["theta2_deg"] += np.interp(t - 3e-3, fine_t, fine) - np.interp(t, fine_t, fine)
    monkeypatch.setattr(fit_data, "inter_frame_codec", lambda camera: "mp4v")
    out = fit_session(guess_s, aligned, None, None).to_json()
    lags = out["measurement_lags"]
    assert set(lags) == set(ANGLES) and lags["theta2"]["prior_std_s"] == fit_data.INTER_FRAME_LAG_PRIOR_S
    assert abs(lags["theta2"]["value_s"] - 3e-3) < 2 * lags["theta2"]["std_s"]
    assert lags["theta2"]["std_s"] < fit_data.INTER_FRAME_LAG_PRIOR_S  # the data, not the prior, set it
    assert all(abs(lags[a]["value_s"]) < 2 * lags[a]["std_s"] for a in ("theta1", "psi1", "psi2"))
    assert out["parameters"]["rig.damping.theta2_n_m_s"]["value"] == pytest.approx(0.5, rel=0.15)

    monkeypatch.setattr(fit_data, "inter_frame_codec", lambda camera: None)  # PNG frames: no lag term
    plain = fit_session(guess_s, aligned, None, None).to_json()
    assert plain["measurement_lags"] == {}
    off = plain["parameters"]["rig.damping.theta2_n_m_s"]
    assert off["value"] - 0.5 > max(0.25 * 0.5, 4 * off["std"])


def test_an_initial_state_neither_free_nor_stated_is_named_in_a_warning(tmp_path, caplog):
    """Sweep 7: free = ["damping"] with no [simulation] initial_rate_deg_s: the rates were the data's
    cubic, 1-2.6 deg/s off, and nothing said so; the angles given, only the rates are named."""
    truth_s, guess_s = _sessions(tmp_path, '["damping"]')
    t = np.arange(0.0, 4.0, synth.FRAME_S)
    aligned = synth.measured_angles(params_from_session(truth_s), sinusoidal_motion(truth_s.simulation.excitation),
                                    [10] * 4, [0] * 4, t)
    with caplog.at_level(logging.WARNING):
        fit_session(guess_s, aligned, None, None)
    assert "fit: initial angles and initial rates are neither free nor stated in [simulation]" in caplog.text
    assert "initial_rate_deg_s.psi2" in caplog.text
