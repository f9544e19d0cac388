"""The HTML report: every section, embedded figures only, fit numbers shown, missing artifacts explained."""

from __future__ import annotations

import base64
import dataclasses
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from fake_results import write_results, write_session
from pipeline.model.motion import log_motion
from pipeline.platform_log import read_platform_log
from pipeline.report import write_report
from pipeline.report.artifacts import LOG_MARGIN_S, load_results, platform_motion
from pipeline.report.cells import pm
from pipeline.report.sections import fit_section
from pipeline.session import load_session

SECTION_IDS = ("summary", "session", "calibration", "tracking", "alignment", "overlay", "fit", "residuals", "swing", "budget")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("rep")
    session = load_session(write_session(root / "s"))
    results = write_results(root / "s" / "results")
    path = results / "report.html"
    write_report(session, results, path)
    return results, path.read_text(encoding="utf-8")


def test_every_section_is_there_with_embedded_figures(report):
    _, text = report
    for key in SECTION_IDS:
        assert f'<section id="{key}">' in text
    images = re.findall(r'<img src="([^"]+)"', text)
    # 4 overlays + platform + residuals + budget
    assert len(images) == 7
    for uri in images:
        assert uri.startswith("data:image/png;base64,")
        assert base64.b64decode(uri.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "not available" not in text


def test_no_external_references(report):
    _, text = report
    assert not re.search(r'(src|href)="(?!data:|#)', text)
    assert "http://" not in text and "https://" not in text and "@import" not in text


def _row(*cells: str) -> str:
    """Table cells as the report writes them: numbers right-aligned (class num), words not."""
    return "".join(f'<td class="num">{c}</td>' if re.match(r"[−\d]", c) else f"<td>{c}</td>" for c in cells)


def test_fit_numbers_and_budget_come_from_the_artifacts(report):
    results, text = report
    fit = json.loads((results / "fit.json").read_text())
    for name, p in fit["parameters"].items():
        assert f"<td>{name}</td>" in text
    k_l = fit["parameters"]["antiswing.k_l"]
    assert (k_l["value"], k_l["std"]) == (0.4871, 0.0213)
    assert _row("0.487", "0.021", "0.5") in text  # to the std's decimals, beside session.toml's value
    assert _row(f"{fit['metrics']['psi1']['fit_percent']:.3g}") in text
    budget = json.loads((results / "error_budget.json").read_text())
    total, resid = budget["angles"]["theta1"]["total_deg"], budget["fit_residual_rms_deg"]["theta1"]
    assert _row(f"{total / resid:.3g}", "100+" if total > resid else f"{100 * budget['measurement_share']['theta1']:.3g}") in text
    # tracking: cam0 hook has 25 frames, 23 ok, 1 rejected (k=5), 1 missing (k=10), 2 gaps of 1 frame
    assert _row("cam0", "hook", "25", "23", "1", "1", "2", "1") in text
    # residual RMS of theta1 = |sim offset| = 0.5 deg, its mean -0.5 with a typeset minus
    assert _row("θ1", "0.5", "−0.5") in text


def test_summary_quotes_the_artifacts(report):
    results, text = report
    summary = text[text.index('<section id="summary">'):text.index('<section id="session">')]
    fit = json.loads((results / "fit.json").read_text())
    assert "K_l fitted 0.487 ± 0.021 s/rad (session.toml 0.5)" in summary
    assert f"ψ1 {fit['metrics']['psi1']['fit_percent']:.3g} %" in summary
    budget = json.loads((results / "error_budget.json").read_text())
    assert f"θ1 {budget['angles']['theta1']['total_deg']:.2g}° / " in summary


def test_an_epoch_clock_is_quoted_at_the_records_middle():
    """offset_s of a camera clock counting from 1.8e9 s refers to camera time 0 (66620 +- 106296 s in an outside
    check): the summary quotes t_platform - t_camera at the record's middle instead, and the table has both."""
    from pipeline.report.artifacts import Results
    from pipeline.report.sections import alignment_section
    from pipeline.report.summary import _clock
    epoch = {"method": "auto", "offset_s": 66620.0, "offset_std_s": 106296.0, "drift_ppm": -37.0, "drift_std_ppm": 59.0,
             "quality": 0.8, "t_mid_s": 1.8e9 + 7.5, "clock_difference_mid_s": 0.420066, "offset_std_mid_s": 0.000227}
    text = _clock(Results(dir=Path("."), alignment=epoch))
    assert "t_platform − t_camera 0.42007 ± 0.00023 s at the record's middle" in text and "66620" not in text
    near = {**epoch, "offset_s": 0.4201, "offset_std_s": 0.0003, "t_mid_s": 7.5}
    assert "offset 0.42010 ± 0.00030 s" in _clock(Results(dir=Path("."), alignment=near))
    body = alignment_section(None, Results(dir=Path("."), alignment=epoch))[2]
    assert "middle (camera t = 1800000007.500 s)" in body and "0.42007 ± 0.00023" in body


def test_a_settling_time_in_the_records_last_window_is_marked():
    from pipeline.report.sections import _settling
    angles = pd.DataFrame({"t_s": np.arange(0.0, 30.01, 0.03)})
    assert _settling(28.9, angles) == "28.9*" and _settling(15.0, angles) == 15.0  # settled for 15 s: kept
    assert np.isnan(_settling(float("nan"), angles))


def test_printed_pages_carry_the_session_and_page_numbers(report):
    from pipeline.report import _css_string
    _, text = report
    assert '@bottom-left { content: "fake: model-validation report, ' in text and 'counter(pages)' in text
    assert _css_string('run "3" \\ </style>') == 'run \\"3\\" \\\\ \\3c /style>'  # cannot end the string or the style


def test_values_are_shown_to_their_std():
    assert pm(0.49953, 0.00095) == ("0.49953", "0.00095")
    assert pm(0.49953, 0.0042) == ("0.4995", "0.0042")
    assert pm(10.006, 0.0042) == ("10.0060", "0.0042")
    assert pm(-15.5, 27.9) == ("−16", "28")
    assert pm(3.2171, None) == ("3.217", "–")


def test_missing_artifacts_are_explained(tmp_path):
    session = load_session(write_session(tmp_path / "s", double=False, with_log=False))
    results = write_results(tmp_path / "s" / "results", double=False, with_fit=False, with_log=False)
    (results / "tracks.csv").unlink()
    write_report(session, results, results / "report.html")
    text = (results / "report.html").read_text()
    for what in ("Tracking", "The fit", "Residuals", "The error budget", "The simulated curves"):
        assert f"<strong>{what} not available:</strong>" in text
    assert "tracks.csv was not produced" in text
    assert len(re.findall(r'<img src="data:image/png', text)) == 3  # theta1, psi1 overlays + platform


def test_single_pendulum_with_a_fit(tmp_path):
    """fit.json's metrics are null for theta2 / psi2 of a single pendulum: the report leaves them out."""
    from pipeline.error_budget import fit_residual_rms
    session = load_session(write_session(tmp_path / "s", double=False))
    results = write_results(tmp_path / "s" / "results", double=False)
    write_report(session, results, results / "report.html")
    text = (results / "report.html").read_text()
    assert _row("ψ1", "0.3", "92.5") in text and _row("θ2", "0.2") not in text
    assert set(fit_residual_rms(load_results(results, session))) == {"theta1", "psi1"}


def test_damping_caution_for_inter_frame_video_only(report, tmp_path):
    results, text = report
    assert 'class="caution"' not in text  # frame folders: nothing to caution about
    session = load_session(write_session(tmp_path / "s"))
    res = load_results(results, session)
    for fourcc, name, cautioned in (("mp4v", "c.mp4", True), ("MJPG", "c.avi", False)):
        path = tmp_path / name
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30, (32, 24), True)
        for k in range(3):
            writer.write(np.full((24, 32, 3), 40 * k, np.uint8))
        writer.release()
        video = dataclasses.replace(session, cameras=(dataclasses.replace(session.cameras[0], source=path),))
        assert ("inter-frame video compression" in fit_section(video, res)[2]) is cautioned, fourcc


def test_other_local_minima_are_mentioned_only_when_found(report, tmp_path):
    results, text = report
    session = load_session(write_session(tmp_path / "s"))
    res = load_results(results, session)
    assert "other local minim" not in fit_section(session, res)[2]
    res.fit["std_detail"] = {"minima": {"restarts": 2, "costs": [1010.87, 1007.55], "weights": [1.0, 1.87],
                                        "significant_cost": 10.6}}
    body = fit_section(session, res)[2]
    assert "1 other local minimum(s), with costs 3.32 lower than the reported one" in body
    assert "only when lower by more than 10.6" in body


def test_measurement_lags_are_tabled_in_ms_only_when_fitted(report, tmp_path):
    results, _ = report
    session = load_session(write_session(tmp_path / "s"))
    res = load_results(results, session)
    assert "measurement lag" not in fit_section(session, res)[2]
    res.fit["measurement_lags"] = {"theta2": {"value_s": 1.2e-3, "std_s": 0.8e-3, "prior_std_s": 1.5e-3}}
    body = fit_section(session, res)[2]
    assert _row("θ2", "1.20", "0.80", "1.5") in body and "does not determine them" not in body
    res.fit["measurement_lags"]["theta2"]["std_s"] = 1.5e-3  # no narrower than its prior: said so
    assert "does not determine them" in fit_section(session, res)[2]


def test_platform_motion_reads_only_the_logs_stretch_around_the_record(tmp_path):
    """A logger left running (here 2 h at 50 Hz around a 4 s record): only the record's stretch, plus
    a margin, is splined, and the motion there is the same as from the log cut by hand."""
    session = load_session(write_session(tmp_path / "s", n_frames=20))
    t = np.arange(0.0, 7200.0, 0.02)
    pd.DataFrame({"t_s": t, "roll_deg": 9 * np.sin(2 * np.pi * t / 14.8), "pitch_deg": 2 * np.sin(2 * np.pi * t / 6.0)}
                 ).to_csv(session.platform.log, index=False)
    alignment = {"offset_s": 3600.0, "drift_ppm": 0.0}
    t_cam = np.linspace(0.0, 4.0, 50)
    motion = platform_motion(session, alignment, t_cam)
    assert motion.breaks[0] >= 3600.0 - LOG_MARGIN_S - 0.02 and motion.breaks[-1] <= 3604.0 + LOG_MARGIN_S + 0.02
    by_hand = log_motion(read_platform_log(session.platform.log).cropped(3590.0, 3614.0), 3600.0, 0.0)
    np.testing.assert_allclose(motion.pose(t_cam)[0], by_hand.pose(t_cam)[0], atol=1e-6)


def test_calibration_quality_items_read_as_one_short_cell_each():
    """Per-image errors summarised, a covariance matrix named by its shape (the report showed 81 numbers)."""
    from pipeline.report.sections import _quality_value

    assert _quality_value([[0.1, 0.2], [0.2, 0.3]]) == "2 × 2 matrix (in the calibration JSON)"
    per_image = {f"board_{i:02d}.jpg": 0.03 + 0.001 * i for i in range(14)}
    assert _quality_value(per_image) == "14 values, median 0.0365, max 0.043 (board_13.jpg)"
    assert _quality_value(["a", "b"]) == "a; b" and _quality_value([]) == "none"
