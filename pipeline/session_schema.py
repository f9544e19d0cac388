"""The schema of session.toml: every key's type, default and allowed values, and the reader
that checks one table against it (errors name the file and the dotted key).

docs/session-keys.md lists the same keys; tests/test_session.py checks the two agree.
"""

from __future__ import annotations

import difflib
import logging
import math
from pathlib import Path

import numpy as np

from pipeline.errors import SessionError

log = logging.getLogger("pipeline.session")

ANGLES = ("theta1", "psi1", "theta2", "psi2")  # the order of q everywhere in code and files

# ----------------------------------------------------------------------------------------
# Schema: table -> {key: (kind, default)}. kind is one of the checkers in _CHECK.
# REQUIRED marks keys with no default. "*" tables are free-form (checked elsewhere).
REQUIRED = object()

_SCHEMA: dict[str, dict[str, tuple[str, object]]] = {
    "session": {"name": ("str", None), "frame_interval_s": ("pos", 0.03), "notes": ("str", "")},
    "rig": {
        "hook_mass_kg": ("pos", REQUIRED), "payload_mass_kg": ("pos", None),
        "main_cable_m": ("pos", REQUIRED), "link_cable_m": ("pos", None),
        "suspension_point_m": ("vec3", REQUIRED), "gravity_m_s2": ("pos", 9.81),
    },
    "rig.damping": {f"{a}_n_m_s": ("nonneg", 0.0) for a in ANGLES},
    "rig.pulleys_m": {"C": ("vec3", REQUIRED), "J": ("vec3", REQUIRED), "Q": ("vec3", REQUIRED)},
    "antiswing": {
        "enabled": ("bool", False), "k_l": ("nonneg", 0.1), "pretension_n": ("nonneg", 0.0),
        "max_tension_n": ("pos", 200.0), "law": ("str", "paper"),
    },
    "platform": {"log": ("str", None), "clock": ("str", "platform")},
    "alignment": {
        "method": ("str", "auto"), "offset_s": ("num", 0.0), "drift_ppm": ("num", 0.0),
        "search_s": ("pos", 20.0),
    },
    "calibration.board": {
        "type": ("str", "chessboard"), "inner_corners": ("int2", (9, 6)), "square_m": ("pos", 0.025),
        "dictionary": ("str", "DICT_5X5_100"), "marker_m": ("pos", None),
    },
    "camera": {
        "name": ("str", REQUIRED), "source": ("str", REQUIRED), "timestamps": ("str", None),
        "exposure_s": ("nonneg", None), "calibration": ("str", None), "intrinsics_images": ("str", None),
        "extrinsics_image": ("str", None), "board_origin_m": ("vec3", None),
        "board_x_axis": ("vec3", None), "board_y_axis": ("vec3", None),
    },
    "marker": {
        "name": ("str", REQUIRED), "role": ("str", REQUIRED), "appearance": ("str", "color"),
        "bgr": ("bgr", None), "radius_m": ("pos", REQUIRED), "position_m": ("vec3", None),
    },
    "simulation": {
        "initial_deg": ("vec4", (0.0, 0.0, 0.0, 0.0)), "initial_rate_deg_s": ("vec4", (0.0, 0.0, 0.0, 0.0)),
        "duration_s": ("pos", 60.0),
    },
    "simulation.excitation": {
        "sea_state": ("int", None), "roll_amplitude_deg": ("num", None), "pitch_amplitude_deg": ("num", None),
        "roll_period_s": ("pos", None), "pitch_period_s": ("pos", None),
    },
    "fit": {"free": ("strlist", ("damping", "k_l", "initial_state")), "window_s": ("num2", None)},
}
_SUBTABLES = {"rig": ("damping", "pulleys_m"), "calibration": ("board",), "simulation": ("excitation",)}
TOP_TABLES = frozenset(name.split(".")[0] for name in _SCHEMA)
_CHOICES = {
    ("antiswing", "law"): ("paper", "symmetric"),
    ("alignment", "method"): ("auto", "manual"),
    ("calibration.board", "type"): ("chessboard", "charuco"),
    ("marker", "role"): ("hook", "payload", "pivot", "platform"),
    ("marker", "appearance"): ("color", "bright"),
}


class _Reader:
    """Checks one TOML table against the schema; errors name the file and dotted key."""

    def __init__(self, file: Path):
        self.file = file

    def fail(self, key: str, what: str) -> SessionError:
        return SessionError(f"{self.file}: key '{key}': {what}")

    def table(self, data: dict, schema_name: str, label: str) -> dict:
        """Validated values of one table, defaults filled in. ``label`` is the dotted prefix."""
        if not isinstance(data, dict):
            raise self.fail(label, "must be a table")
        schema = _SCHEMA[schema_name]
        known = set(schema) | set(_SUBTABLES.get(schema_name, ()))  # its unknown keys: warn_unknown_keys
        out = {}
        for key, (kind, default) in schema.items():
            dotted = f"{label}.{key}"
            if key not in data:
                if default is REQUIRED:
                    close = difflib.get_close_matches(key, [k for k in data if k not in known], n=1)
                    hint = f" (found '{close[0]}': misspelt?)" if close else ""
                    raise self.fail(dotted, f"missing required key{hint}")
                out[key] = default
                continue
            out[key] = self.check(kind, data[key], dotted)
            choices = _CHOICES.get((schema_name, key))
            if choices and out[key] not in choices:
                raise self.fail(dotted, f"must be one of {', '.join(choices)}, got '{out[key]}'")
        return out

    def warn_unknown_keys(self, raw: dict) -> None:
        """Every table's unknown keys, named before any table is checked: a missing key's error would
        otherwise stop the run before a later table's misspelt keys were named (an outside check)."""
        for key in raw:
            if key not in TOP_TABLES:
                self.warn_unknown(key, key, TOP_TABLES)
        tables = {**_SCHEMA, **{name: {} for name in _SUBTABLES if name not in _SCHEMA}}  # [calibration]
        for name, schema in tables.items():
            data = raw
            for part in name.split("."):
                data = data.get(part) if isinstance(data, dict) else None
            known = set(schema) | set(_SUBTABLES.get(name, ()))
            items = data if isinstance(data, list) else [data]
            for i, item in enumerate(items):
                label = f"{name}[{i}]" if isinstance(data, list) else name
                for key in item if isinstance(item, dict) else ():
                    if key not in known:
                        self.warn_unknown(f"{label}.{key}", key, known)

    def warn_unknown(self, dotted: str, key: str, known) -> None:
        close = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        log.warning("%s: unknown key '%s' ignored%s", self.file, dotted, hint)

    def check(self, kind: str, value, key: str):
        return _CHECK[kind](self, value, key)

    def number(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        return float(value)

    def vector(self, value, key: str, n: int) -> np.ndarray:
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(key, f"must be a list of {n} numbers, got {value!r}")
        return np.array([self.number(v, key) for v in value])


def _positive(r: _Reader, v, k):
    x = r.number(v, k)
    if x <= 0:
        raise r.fail(k, f"must be positive, got {x:g}")
    return x


def _nonnegative(r: _Reader, v, k):
    x = r.number(v, k)
    if x < 0:
        raise r.fail(k, f"must not be negative, got {x:g}")
    return x


def _string(r: _Reader, v, k):
    if not isinstance(v, str):
        raise r.fail(k, f"must be a string, got {v!r}")
    return v


def _boolean(r: _Reader, v, k):
    if not isinstance(v, bool):
        raise r.fail(k, f"must be true or false, got {v!r}")
    return v


def _integer(r: _Reader, v, k):
    if isinstance(v, bool) or not isinstance(v, int):
        raise r.fail(k, f"must be an integer, got {v!r}")
    return v


def _int_pair(r: _Reader, v, k):
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and x > 1 for x in v)):
        raise r.fail(k, f"must be two integers > 1, got {v!r}")
    return (v[0], v[1])


def _bgr(r: _Reader, v, k):
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int) and 0 <= x <= 255 for x in v)):
        raise r.fail(k, f"must be three integers 0-255 (blue, green, red), got {v!r}")
    return (v[0], v[1], v[2])


def _string_list(r: _Reader, v, k):
    if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
        raise r.fail(k, f"must be a list of strings, got {v!r}")
    return tuple(v)


def _num_pair(r: _Reader, v, k):
    pair = r.vector(v, k, 2)
    if pair[1] <= pair[0]:
        raise r.fail(k, f"must be [start, end] with end > start, got {v!r}")
    return (pair[0], pair[1])


_CHECK = {
    "pos": _positive, "nonneg": _nonnegative, "num": _Reader.number, "str": _string, "bool": _boolean,
    "int": _integer, "int2": _int_pair, "bgr": _bgr, "strlist": _string_list, "num2": _num_pair,
    "vec3": lambda r, v, k: r.vector(v, k, 3), "vec4": lambda r, v, k: r.vector(v, k, 4),
}
