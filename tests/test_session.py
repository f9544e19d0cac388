"""session.toml parsing: the contract's example, defaults, and one-line errors naming the key."""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest

from pipeline.errors import SessionError
from pipeline.session import SEA_STATES, load_session
from pipeline.session_schema import _SCHEMA, REQUIRED
from tests.conftest import REPO, replace_line


def test_contract_example_parses_with_units(write_session):
    s = load_session(write_session())
    assert s.rig.main_cable_m == 1.0 and s.rig.link_cable_m == 0.5 and s.rig.is_double
    np.testing.assert_allclose(s.rig.suspension_point_m, [1.18, 0.0, 2.21])
    np.testing.assert_allclose(s.rig.damping.as_array(), [0.3, 0.3, 0.05, 0.05])
    np.testing.assert_allclose(s.rig.pulleys.J, [0.84, -0.78, 2.15])
    assert s.antiswing.enabled and s.antiswing.k_l == 0.5 and s.antiswing.law == "paper"
    assert s.simulation.excitation.roll_amplitude_deg == SEA_STATES[5][0] == 9.0
    assert s.cameras[0].source == s.path / "cam0"
    assert s.marker("hook").bgr == (40, 40, 200) and s.marker("pivot").radius_m == 0.03
    assert s.fit.window_s == (0.0, 60.0)


MINIMAL = """
[session]
[rig]
hook_mass_kg = 2.0
main_cable_m = 0.6
suspension_point_m = [0, 0, 1]
[[camera]]
name = "c"
source = "c.mp4"
calibration = "c.json"
[[marker]]
name = "bob"
role = "hook"
appearance = "bright"
radius_m = 0.02
"""


def test_defaults_for_a_minimal_single_pendulum(write_session):
    folder = write_session(MINIMAL, name="minimal")
    s = load_session(folder)
    assert s.name == "minimal" and s.frame_interval_s == 0.03
    assert not s.rig.is_double and s.rig.gravity_m_s2 == 9.81 and s.rig.pulleys is None
    assert not s.antiswing.enabled and s.platform.log is None
    assert s.simulation.excitation.is_zero and s.alignment.method == "auto"


@pytest.mark.parametrize("pattern, new, key", [
    (r"main_cable_m", "", "rig.main_cable_m"),
    (r"main_cable_m", "main_cable_m = -1.0", "rig.main_cable_m"),
    (r"hook_mass_kg", "hook_mass_kg = nan", "rig.hook_mass_kg"),
    (r"suspension_point_m", "suspension_point_m = [1.0, 2.0]", "rig.suspension_point_m"),
    (r"k_l", "k_l = \"fast\"", "antiswing.k_l"),
    (r"sea_state", "sea_state = 9", "simulation.excitation.sea_state"),
    (r"role = \"hook\"", "role = \"crane\"", "marker[0].role"),
    (r"bgr = \[40, 40, 200\]", "bgr = [40, 40, 300]", "marker[0].bgr"),
    (r"name = \"cam0\"", "name = \"left/cam0\"", "camera[0].name"),  # it names results/calibration/<camera>.json
    (r"name = \"cam0\"", "name = \"..\"", "camera[0].name"),
])
def test_bad_value_is_one_line_naming_file_and_key(write_session, example_toml, pattern, new, key):
    folder = write_session(replace_line(example_toml, pattern, new))
    with pytest.raises(SessionError) as err:
        load_session(folder)
    message = str(err.value)
    assert "\n" not in message and f"'{key}'" in message and "session.toml" in message


def test_misspelt_required_key_errors_and_suggests(write_session, example_toml, caplog):
    folder = write_session(replace_line(example_toml, r"main_cable_m", "main_cabel_m = 1.0"))
    with caplog.at_level(logging.WARNING), pytest.raises(SessionError, match="main_cabel_m"):
        load_session(folder)
    assert any("did you mean 'main_cable_m'" in r.getMessage() for r in caplog.records)


def test_unknown_optional_key_warns_with_closest(write_session, example_toml, caplog):
    folder = write_session(replace_line(example_toml, r"pretension_n", "pretension = 5.0"))
    with caplog.at_level(logging.WARNING):
        s = load_session(folder)
    assert s.antiswing.pretension_n == 0.0
    assert any("did you mean 'pretension_n'" in r.getMessage() for r in caplog.records)


def test_every_misspelt_key_is_named_before_a_missing_key_stops_the_run(write_session, example_toml, caplog):
    """An outside check misspelt rig.main_cable_m and a damping key: only the first was named before the error."""
    text = replace_line(example_toml, r"main_cable_m", "main_cabel_m = 1.0")
    text = text.replace("[[camera]]", "[[camera]]\nexposure = 0.01", 1)
    with caplog.at_level(logging.WARNING), pytest.raises(SessionError, match="rig.main_cable_m': missing required key"):
        load_session(write_session(text + "\n[calibration]\nbord = 1\n"))
    named = [r.getMessage() for r in caplog.records]
    misspelt = (("rig.main_cabel_m", "main_cable_m"), ("camera[0].exposure", "exposure_s"), ("calibration.bord", "board"))
    for key, hint in misspelt:
        assert sum(f"unknown key '{key}' ignored; did you mean '{hint}'?" in m for m in named) == 1, named


def test_device_without_pulleys_is_an_error(write_session, example_toml):
    text = example_toml.replace("[rig.pulleys_m]\nC = [1.67, 0.0, 2.30]\nJ = [0.84, -0.78, 2.15]\nQ = [0.84, 0.78, 2.15]\n", "")
    with pytest.raises(SessionError, match="rig.pulleys_m"):
        load_session(write_session(text))


def test_not_toml_and_missing_file(write_session, tmp_path):
    with pytest.raises(SessionError, match="no session.toml"):
        load_session(tmp_path / "nowhere")
    with pytest.raises(SessionError, match="not valid TOML"):
        load_session(write_session("[rig\nx=1"))


def test_a_byte_order_mark_and_windows_line_ends_are_read(write_session):
    """Notepad's UTF-8 files start with a BOM, which tomllib alone rejects at line 1, column 1."""
    from conftest import EXAMPLE_TOML
    folder = write_session()
    (folder / "session.toml").write_bytes(b"\xef\xbb\xbf" + EXAMPLE_TOML.replace("\n", "\r\n").encode())
    bom, plain = load_session(folder), load_session(write_session(name="plain"))
    assert bom.rig.main_cable_m == plain.rig.main_cable_m and bom.name == plain.name
    assert [m.name for m in bom.markers] == [m.name for m in plain.markers]


def test_docs_list_every_schema_key_with_its_default():
    doc = (REPO / "docs" / "session-keys.md").read_text()
    for table, keys in _SCHEMA.items():
        section = doc.split(f"`[{table}]`" if table not in ("camera", "marker") else f"`[[{table}]]`")[1].split("\n## ")[0]
        for key, (_, default) in keys.items():
            row = re.search(rf"^\| `{re.escape(key)}` \|.*$", section, re.M)
            assert row, f"{table}.{key} missing from docs/session-keys.md"
            if default is REQUIRED:
                assert "**required**" in row.group(0)
            elif default not in (None, ""):
                assert f"`{default}`" in row.group(0), f"{table}.{key} default"


def test_simulation_only_session_needs_no_camera_or_marker(write_session, example_toml):
    text = example_toml.split("[[camera]]")[0] + "[simulation]\n" + example_toml.split("[simulation]\n")[1]
    folder = write_session(text)
    with pytest.raises(SessionError, match="camera"):
        load_session(folder)
    s = load_session(folder, require_recording=False)
    assert s.cameras == () and s.markers == () and s.simulation.duration_s == 60.0


def test_default_timestamps_of_a_frame_folder_whose_name_has_a_dot(write_session):
    """A frame folder "cam1.v2" is a folder: its timestamps.csv is the default (sweep 5: it was taken
    for a video's and ignored); a video "c.mp4" keeps c_timestamps.csv beside it."""
    text = MINIMAL.replace('[[camera]]', '[[camera]]\nname = "a"\nsource = "cam1.v2"\ncalibration = "a.json"\n[[camera]]', 1)
    folder = write_session(text)
    (folder / "cam1.v2").mkdir()
    (folder / "cam1.v2" / "timestamps.csv").write_text("frame,t_s\n0,0.0\n")
    (folder / "c_timestamps.csv").write_text("frame,t_s\n0,0.0\n")
    a, c = load_session(folder).cameras
    assert a.timestamps == folder / "cam1.v2" / "timestamps.csv"
    assert c.timestamps == folder / "c_timestamps.csv"


def test_frame_interval_from_the_timestamps_when_not_stated(write_session, caplog):
    """All cameras carry timestamps and [session] leaves frame_interval_s out: the grid follows the
    timestamps (sweep 5: the 0.03 s default kept one 120 fps frame in four); a stated interval that
    the timestamps contradict is kept, with a warning."""
    folder = write_session(MINIMAL)
    t = np.arange(50) / 120.0
    (folder / "c_timestamps.csv").write_text("frame,t_s\n" + "".join(f"{k},{v:.6f}\n" for k, v in enumerate(t)))
    assert load_session(folder).frame_interval_s == pytest.approx(1 / 120, rel=1e-3)
    (folder / "session.toml").write_text(MINIMAL.replace("[session]\n", "[session]\nframe_interval_s = 0.03\n", 1))
    with caplog.at_level(logging.WARNING):
        assert load_session(folder).frame_interval_s == 0.03
    assert "timestamps show a period of 0.00833" in caplog.text


def test_frame_interval_from_rounded_timestamps_with_a_drop_and_a_wild_stamp(tmp_path):
    """Stamps rounded to the microsecond (their median step is 0.033333 s: the grid crept 50 us over
    150 frames, sweep 6), a dropped frame and one wild stamp: the slope is the true period."""
    from pipeline.session_interval import timestamps_period

    frames = np.delete(np.arange(150), 40)
    t = np.round(frames / 30.0, 6)
    t[90] += 0.5
    path = tmp_path / "timestamps.csv"
    path.write_text("frame,t_s\n" + "".join(f"{k},{float(v)!r}\n" for k, v in zip(frames, t)))
    assert timestamps_period(path) == pytest.approx(1 / 30, abs=1e-8)
