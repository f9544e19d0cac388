"""The warning for one camera whose line of sight grazes the main cable's sphere (pipeline/reconstruct_grazing.py)."""

import logging

import numpy as np
import pandas as pd

from pipeline.model.geometry import rig_points
from pipeline.reconstruct_grazing import GRAZING_COS, grazing_cos, lone_grazed_frames, warn_if_grazing
from reconstruct_fixtures import look_at_camera

A = np.array([0.8, -0.2, 2.4])
DT = 0.03


def _swing(n: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) * DT
    q = np.radians(4.0) * np.column_stack([np.sin(2.9 * t), np.cos(2.9 * t), 0 * t, 0 * t])
    M, _ = rig_points(np.tile(A, (n, 1)), q, 1.1)
    return t, np.tile(A, (n, 1)), M


def _hook_rows(t: np.ndarray, cams: list[int]) -> pd.DataFrame:
    return pd.DataFrame({"t_s": np.repeat(t, len(cams)), "cam": np.tile(cams, len(t)), "role": 0})


def test_a_camera_level_with_the_hook_grazes_its_cable_sphere_and_one_looking_down_does_not():
    t, A_t, M = _swing()
    level = look_at_camera("level", A + [-2.3, -2.3, -1.1], target=A + [0, 0, -1.1])  # as the outside check's S5
    above = look_at_camera("above", A + [-2.3, -2.3, 1.0], target=A + [0, 0, -1.1])
    assert grazing_cos(level, A_t, M).max() < GRAZING_COS < grazing_cos(above, A_t, M).min()
    seen, grazed = lone_grazed_frames(_hook_rows(t, [0]), [level], t, A_t, M, DT)
    assert seen.all() and grazed.all()
    seen, grazed = lone_grazed_frames(_hook_rows(t, [0]), [above], t, A_t, M, DT)
    assert seen.all() and not grazed.any()


def test_grazing_is_warned_for_frames_one_camera_saw_alone(caplog):
    t, A_t, M = _swing()
    level = look_at_camera("level", A + [-2.3, -2.3, -1.1], target=A + [0, 0, -1.1])
    side = look_at_camera("side", A + [2.5, -2.0, 0.5], target=A + [0, 0, -1.1])
    both = _hook_rows(t, [0, 1])  # a second camera sees the hook at the same moments: no sphere needed
    with caplog.at_level(logging.WARNING):
        assert warn_if_grazing(both, {"level": level, "side": side}, t, A_t, M, DT) == 0.0
    assert "sphere" not in caplog.text
    alone = pd.concat([_hook_rows(t, [0]), _hook_rows(t[40:], [1])])  # the side camera lost the hook at first
    with caplog.at_level(logging.WARNING):
        share = warn_if_grazing(alone, {"level": level, "side": side}, t, A_t, M, DT)
    assert share == 0.4
    assert "at 40 of 100 frame times (40 %) one camera alone saw the hook" in caplog.text
