"""One grey camera, bright look-alike markers, a rolling platform: render -> track -> reconstruct.

The issue's bar for one grey camera is 0.3 deg RMSE on every angle. Two faults once broke it
on this setup (640 x 480 there, halved here): the payload's blob, cut by a deck marker's search
box, was taken for that marker too, so the two swapped identities for good (payload 28 deg off);
and the filter's start, whose prior straddled both ray-sphere intersections of a hook 17 deg from
its mirror image, took a second to settle (4.7 deg RMSE over 6 s).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from calibration import load_calibration
from pipeline.platform_log import read_platform_log
from pipeline.reconstruct import reconstruct
from pipeline.session import ANGLES, load_session
from pipeline.synth import synthesize
from pipeline.synth.toml_out import dumps
from pipeline.track import track_session

SEA5 = Path(__file__).resolve().parents[1] / "sample_data" / "sea5_antiswing" / "scenario.toml"
BRIGHT = {"appearance": "bright"}


def one_grey_camera_scenario() -> str:
    """The sea5 sample's rig and sea, device off, seen by its oblique camera alone, grey, at half size,
    for 4 s, with bright look-alike markers: hook, payload, pivot and a deck marker the payload passes."""
    sc = tomllib.loads(SEA5.read_text())
    for key in ("antiswing", "alignment", "fit"):
        sc.pop(key)
    sc["rig"].pop("pulleys_m")
    sc["marker"] = [{**{k: v for k, v in m.items() if k != "bgr"}, **BRIGHT} for m in sc["marker"]]
    sc["marker"].append({"name": "deck_1", "role": "platform", "position_m": [0.0, 0.6, 0.05], **BRIGHT,
                         "radius_m": 0.03})
    oblique = {k: v for k, v in sc["synth"]["camera"][1].items() if k != "principal_px"}
    sc["synth"].update(seed=21, duration_s=4.0, board_poses=6, calib_format="png")
    sc["synth"]["platform_log"].update(rate_hz=100.0)
    sc["synth"]["camera"] = [{**oblique, "name": "cam0", "image_size": [320, 240], "focal_px": [300.0, 300.0],
                              "color": "gray", "format": "png"}]
    return dumps(sc)


@pytest.fixture(scope="module")
def one_camera(tmp_path_factory):
    """The session, the true calibration, the tracks and the truth (tracked through the true camera)."""
    root = tmp_path_factory.mktemp("one_camera")
    (root / "s.toml").write_text(one_grey_camera_scenario())
    folder = synthesize(root / "s.toml", root / "session")
    session = load_session(folder)
    cals = {"cam0": load_calibration(folder / "truth" / "cam0.json")}
    return folder, session, cals, track_session(session, cals)


def test_look_alike_markers_keep_their_identity(one_camera):
    """The payload's image passes near the (smaller) deck marker's: neither takes the other's blob."""
    folder, session, cals, tracks = one_camera
    truth = json.loads((folder / "truth" / "truth.json").read_text())
    ok = tracks[tracks.status == "ok"]
    deck = ok[ok.marker == "deck_1"][["u_px", "v_px"]].to_numpy()
    payload = ok[ok.marker == "payload"]
    assert len(payload) >= 0.95 * tracks.frame.nunique()
    # the deck rides the platform (a few px of roll), the payload swings through tens of px
    assert np.ptp(deck, axis=0).max() < 0.5 * np.ptp(payload[["u_px", "v_px"]].to_numpy(), axis=0).max()
    assert truth["offset_s"] == 3.217


def test_one_grey_camera_meets_the_accuracy_bar(one_camera):
    folder, session, cals, tracks = one_camera
    truth = pd.read_csv(folder / "truth" / "truth.csv")
    alignment = {"method": "manual", "offset_s": 3.217, "drift_ppm": 40.0}
    rec = reconstruct(session, tracks, cals, read_platform_log(session.platform.log), alignment)
    joined = rec.angles.merge(truth, on="t_s", suffixes=("", "_true"))
    err = np.array([joined[f"{a}_deg"] - joined[f"{a}_deg_true"] for a in ANGLES]).T
    rmse = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rmse <= 0.3), rmse
    assert rec.info["n_reinit"] <= 2  # the payload crosses its mirror branch once here (restarted)
    # honest std: the tracker's slow errors (one camera cannot measure them: the assumed 0.025 px)
    # are in it; without them std / RMSE was 0.93-1.54 with 78-86 % of errors within 2 std
    std = joined[[f"{a}_std_deg" for a in ANGLES]].to_numpy()
    ratio = np.sqrt(np.mean(std**2, axis=0)) / rmse
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert np.all(np.mean(np.abs(err) <= 2 * std, axis=0) >= 0.9)
