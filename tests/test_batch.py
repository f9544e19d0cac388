"""Campaigns on a toy stage graph: the pool, Dask, failure rows, the table, the CLI.

The toy graph (tests/batch_toy.py) is installed inside each worker process, so these tests
check batch's own machinery independently of the heavy stages; tests/test_batch_samples.py
runs the real stages on shipped and synthetic sessions.
"""

from __future__ import annotations

import hashlib
import json
import math
import os

import cv2
import numpy as np
import pandas as pd
import pytest
from batch_toy import env_probe_run_session, expected_reduction, toy_run_session
from conftest import EXAMPLE_TOML, replace_line

from pipeline import batch, stages
from pipeline.__main__ import main
from pipeline.campaign_table import budget_columns, fit_columns, run_row, run_specific

RUNS = [  # (folder, k_l, sea state, notes)
    ("sea4_kl02", 0.2, 4, ""), ("sea5_kl05", 0.5, 5, ""), ("sea5_kl10", 1.0, 5, ""), ("sea6_crash", 0.5, 6, "crash"),
]


def _toml(k_l: float, sea: int, notes: str) -> str:
    text = replace_line(EXAMPLE_TOML, "k_l =", f"k_l = {k_l}")
    text = replace_line(text, "sea_state =", f"sea_state = {sea}")
    return replace_line(text, "notes =", f'notes = "{notes}"')


@pytest.fixture
def campaign(write_session):
    """Four toy sessions (one crashes in its fit) and one with a missing required key."""
    folders = []
    for name, k_l, sea, notes in RUNS:
        folder = write_session(_toml(k_l, sea, notes), name=name)
        (folder / "platform.csv").write_text("t_s,roll_deg,pitch_deg\n0,0,0\n1,0,0\n2,0,0\n3,0,0\n")
        folders.append(folder)
    folders.append(write_session(replace_line(EXAMPLE_TOML, "main_cable_m", ""), name="no_l1"))
    return folders


def _digest(folders) -> str:
    h = hashlib.sha256()
    for folder in folders:
        for f in sorted(p for p in folder.rglob("*") if p.is_file()):
            h.update(str(f).encode() + f.read_bytes())
    return h.hexdigest()


def _comparable(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=run_specific(table.columns)).reset_index(drop=True)


def test_pool_campaign_rows_failures_and_table(campaign, tmp_path):
    before = _digest(campaign)
    out = tmp_path / "camp"
    table = batch.run_campaign(campaign, out, workers=2, runner=toy_run_session)
    assert list(table["name"]) == ["sea5_kl05_run03"] * 4 + ["no_l1"], "rows in input order"
    assert list(table["status"]) == ["ok", "ok", "ok", "failed", "failed"]
    crash, missing = table.iloc[3], table.iloc[4]
    assert crash["error"] == "internal error: RuntimeError: toy fit diverged"
    assert "session.toml" in missing["error"] and "rig.main_cable_m" in missing["error"]
    assert "\n" not in missing["error"]
    ok = table[table["status"] == "ok"]
    np.testing.assert_allclose(ok["fit.swing_reduction_percent.theta1"], [expected_reduction(k) for k in (0.2, 0.5, 1.0)])
    np.testing.assert_allclose(ok["k_l"], [0.2, 0.5, 1.0])
    assert list(ok["sea_state"]) == [4, 5, 5]
    np.testing.assert_allclose(ok["param.antiswing.k_l"], 0.97 * ok["k_l"])
    np.testing.assert_allclose(ok["image_error_deg.psi2"], 0.2)
    assert ok["fit.settling_time_s.measured.theta1"].notna().all()
    assert math.isnan(crash["fit_percent.theta1"]), "a failed run has no results"
    assert _digest(campaign) == before, "inputs untouched"
    assert (out / "runs" / "sea5_kl05_run03-2" / "fit.json").exists(), "results under OUT/runs/<name>"
    assert not (campaign[0] / "results").exists()
    csv = pd.read_csv(out / "campaign.csv", keep_default_na=False, na_values=[""])
    assert list(csv.columns) == list(table.columns) and len(csv) == 5
    page = (out / "campaign.html").read_text()
    assert page.count("data:image/png;base64,") == 4
    assert "Swing reduction against K_l" in page and "toy fit diverged" in page


def test_dask_local_cluster_and_one_by_one_give_the_same_table(campaign, tmp_path, monkeypatch):
    pool = batch.run_campaign(campaign, tmp_path / "pool", workers=2, runner=toy_run_session)
    dask = batch.run_campaign(campaign, tmp_path / "dask", workers=2, scheduler="local", runner=toy_run_session)
    pd.testing.assert_frame_equal(_comparable(dask), _comparable(pool))
    monkeypatch.setattr(stages, "STAGES", stages.STAGES)  # restored after the toy graph replaces it here
    folders = batch.run_folders(campaign, tmp_path / "serial")
    serial = pd.DataFrame([batch.run_one(s, r, toy_run_session) for s, r in zip(campaign, folders)])
    pd.testing.assert_frame_equal(_comparable(batch.order_columns(serial)), _comparable(pool))


def test_workers_start_single_threaded_and_parent_env_is_restored(write_session, tmp_path):
    folder = write_session()
    os.environ.pop("NUMBA_NUM_THREADS", None)
    batch.run_campaign([folder], tmp_path / "c", workers=1, runner=env_probe_run_session)
    seen = json.loads((tmp_path / "c" / "runs" / "sea5_kl05_run03" / "env.json").read_text())
    assert seen.pop("numba_threads") == 1
    assert seen == batch.WORKER_ENV
    assert "NUMBA_NUM_THREADS" not in os.environ


def test_run_folders_are_named_by_session_name_and_unique(write_session, tmp_path):
    named = write_session(EXAMPLE_TOML.replace('name = "sea5_kl05_run03"', 'name = "sea 5/run"'), name="session")
    unnamed = tmp_path / "absent" / "run"  # no session.toml: the folder name
    assert batch.run_folders([named, unnamed, named], tmp_path / "o") == [
        tmp_path / "o/runs/sea_5_run", tmp_path / "o/runs/run", tmp_path / "o/runs/sea_5_run-2"]


def test_missing_or_unreadable_result_keys_are_nan(write_session, tmp_path, caplog):
    cols = fit_columns({"metrics": {"theta1": {"fit_percent": "n/a"}}, "settling_time_s": None, "label": "x",
                        "status": 2})
    assert cols["fit.status"] == 2, "fit.json's own keys cannot overwrite the run's status"
    assert math.isnan(cols["fit_percent.theta1"]) and math.isnan(cols["rmse_deg.psi2"])
    assert math.isnan(cols["fit.settling_time_s"]) and "fit.label" not in cols
    assert all(math.isnan(v) for v in budget_columns({"angles": {"theta1": None}}).values())
    results = tmp_path / "res"
    results.mkdir()
    (results / "fit.json").write_text("{truncated")
    row = run_row(write_session(), results, {"stages": [{"name": "recording", "status": "failed", "seconds": 1}]})
    assert row["status"] == "ok" and row["error"] == "stage(s) failed: recording"
    assert math.isnan(row["fit_percent.theta1"]) and "fit.json: unreadable" in caplog.text


def test_cli_batch_reports_failed_runs_with_exit_code_6(write_session, tmp_path, capsys):
    bad = write_session(replace_line(EXAMPLE_TOML, "hook_mass_kg", "hook_mass_kg = -1.0"), name="neg")
    code = main(["batch", str(bad), str(tmp_path / "absent"), "--workers", "2", "--out", str(tmp_path / "c")])
    assert code == 6
    table = pd.read_csv(tmp_path / "c" / "campaign.csv")
    assert list(table["status"]) == ["failed", "failed"]
    assert "rig.hook_mass_kg" in table["error"][0] and "no session.toml" in table["error"][1]
    err = capsys.readouterr().err
    assert "Traceback" not in err and "2 failed" in err


def test_zero_workers_is_a_usage_error(tmp_path):
    assert main(["batch", str(tmp_path), "--workers", "0", "--out", str(tmp_path / "c")]) == 2


def test_shortened_copy_keeps_the_first_seconds_and_leaves_the_source(tmp_path):
    from fake_results import write_session as write_fake_session

    from pipeline.session import load_session
    from pipeline.session_copy import shortened_copy

    src = write_fake_session(tmp_path / "src")  # frame folders with timestamps, dt 0.04 s, 25 frames
    video = cv2.VideoWriter(str(src / "cam2.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (32, 24))
    for _ in range(12):
        video.write(np.zeros((24, 32, 3), np.uint8))
    video.release()
    toml = src / "session.toml"
    toml.write_text(toml.read_text() + '\n[[camera]]\nname = "cam2"\nsource = "cam2.avi"\n'
                    'calibration = "calib/cam0.json"\n')
    before = _digest([src])
    dest = shortened_copy(src, tmp_path / "short", 0.3)
    assert _digest([src]) == before
    assert sorted(p.name for p in (dest / "cam0").glob("*.png")) == [f"frame_{k:06d}.png" for k in range(8)]
    assert list(pd.read_csv(dest / "cam1" / "timestamps.csv")["frame"]) == list(range(8))
    index = pd.read_csv(dest / "cam2_timestamps.csv")  # written for the video: 0.3 s / 0.04 s -> 8 frames
    assert list(index["frame"]) == list(range(8))
    session = load_session(dest)
    assert session.cameras[2].timestamps == dest / "cam2_timestamps.csv"
    assert (dest / "calib" / "cam0.json").exists() and (dest / "platform.csv").exists()
