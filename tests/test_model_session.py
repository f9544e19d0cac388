"""simulate_session / write_simulation_csv on a session written to the contract; metrics."""

import numpy as np
import pandas as pd
import pytest

from conftest import replace_line
from pipeline.errors import InputError
from pipeline.model import params_from_session, settling_time_s, swing_reduction_percent
from pipeline.platform_log import read_platform_log
from pipeline.session import load_session
from pipeline.simulate import COLUMNS, simulate_session, write_simulation_csv


def test_example_session_simulates(write_session, tmp_path):
    session = load_session(write_session())
    df = simulate_session(session)
    assert list(df.columns) == list(COLUMNS)
    assert len(df) == 2001 and df["t_s"].iloc[-1] == pytest.approx(60.0)
    assert np.allclose(np.diff(df["t_s"]), 0.03)
    assert np.allclose(df.iloc[0, 1:], 10.0)
    assert df.iloc[:, 1:].abs().max().max() < 30.0
    out = tmp_path / "res" / "simulation.csv"
    write_simulation_csv(df, out)
    back = pd.read_csv(out)
    assert list(back.columns) == list(COLUMNS) and np.allclose(back.to_numpy(), df.to_numpy())


def test_params_from_session_reads_rig_and_device(write_session):
    p = params_from_session(load_session(write_session()))
    assert (p.m1, p.m2, p.L1, p.L2, p.k_l, p.pretension_n) == (20.0, 20.0, 1.0, 0.5, 0.5, 5.0)
    assert np.allclose(p.damping, [0.3, 0.3, 0.05, 0.05]) and p.device_active
    assert np.allclose(p.Q_S, [0.84, 0.78, 2.15])


def test_platform_log_drives_the_same_motion_as_the_sinusoid(write_session, example_toml):
    folder = write_session(replace_line(example_toml, "duration_s", "duration_s = 20.0"))
    t = np.arange(-5, 40, 0.01)
    pd.DataFrame({"t_s": t + 3.0, "roll_deg": 9 * np.sin(2 * np.pi * t / 14.8),
                  "pitch_deg": 2 * np.sin(2 * np.pi * t / 6.0)}).to_csv(folder / "platform.csv", index=False)
    text = replace_line(example_toml, "duration_s", "duration_s = 20.0")
    text = replace_line(text, "offset_s", "offset_s = 3.0")
    (folder / "session.toml").write_text(text)
    session = load_session(folder)
    from_log = simulate_session(session, read_platform_log(folder / "platform.csv"))
    from_sine = simulate_session(session)
    assert np.max(np.abs(from_log.to_numpy() - from_sine.to_numpy())) < 0.01


def test_a_log_shorter_than_the_simulation_is_named_once_with_its_span(write_session, example_toml, caplog):
    import logging
    folder = write_session(replace_line(example_toml, "duration_s", "duration_s = 10.0"))
    t = np.arange(0, 8.0, 0.01)  # the log ends at 8 s on a 10 s simulation (offset 0)
    pd.DataFrame({"t_s": t, "roll_deg": np.sin(t), "pitch_deg": 0 * t}).to_csv(folder / "platform.csv", index=False)
    session = load_session(folder)
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            simulate_session(session, read_platform_log(folder / "platform.csv"))
    assert caplog.text.count("platform log spans camera time 0.00 to 7.99 s only, not all of 0.00 to 9.99 s") == 1


def test_single_pendulum_session_has_nan_payload_angles(write_session, example_toml):
    text = example_toml
    for key in ("payload_mass_kg", "link_cable_m"):
        text = replace_line(text, key, "")
    text = text.replace('[[marker]]\nname = "payload"\nrole = "payload"', '[[marker]]\nname = "payload"\nrole = "platform"\nposition_m = [0, 0, 0]')
    df = simulate_session(load_session(write_session(text)))
    assert df["theta2_deg"].isna().all() and df["psi2_deg"].isna().all()
    assert np.isfinite(df["theta1_deg"]).all()


def test_metrics_on_a_known_decay():
    t = np.arange(0, 60, 0.01)
    angle = 10 * np.exp(-t / 10) * np.cos(2 * np.pi * t / 2)
    # late window peak ~ 10 exp(-5) at t = 50
    assert swing_reduction_percent(t, angle) == pytest.approx(100 * (1 - np.exp(-5.0)), abs=0.1)
    # |angle| <= 1 deg from the last peak above 1 deg: 10 exp(-t/10) = 1 -> t = 23.0 (to a half period)
    assert 22.0 < settling_time_s(t, angle, band_deg=1.0) < 23.1
    assert np.isnan(settling_time_s(t, 10 * np.cos(t)))
    # a 10 s record: the first and the last half (the windows of 10 s would both be the whole record: 0 %)
    short = t[t <= 10.0]
    assert swing_reduction_percent(short, angle[: short.size]) == pytest.approx(100 * (1 - np.exp(-0.5)), abs=1.0)
    with pytest.raises(InputError):
        settling_time_s(t[:5], angle)
    # an all-NaN series (a failed simulation in the report): NaN, not an IndexError
    empty = np.full(t.size, np.nan)
    assert np.isnan(swing_reduction_percent(t, empty)) and np.isnan(settling_time_s(t, empty))


def test_one_study_writes_figure_and_table(tmp_path):
    from pipeline.studies import run_studies

    table = run_studies(tmp_path, only=("fig7_k_l",))
    assert (tmp_path / "fig7_k_l.png").stat().st_size > 1000
    assert (tmp_path / "studies.md").read_text().count("\n") == len(table) + 2
    reduction = table.set_index("case")["theta1_reduction_pct"]
    assert reduction["K_l = 0.15"] > reduction["K_l = 0.05"] > reduction["no device"] + 10  # stronger device, more
