"""The fit's parameters: dotted session.toml names, units, bounds, and what [fit] free frees.

Every parameter is named by the session.toml key it sets and is held in that key's units
(degrees for angles): ``rig.damping.theta1_n_m_s``, ``antiswing.k_l``,
``antiswing.pretension_n``, ``rig.main_cable_m``, ``rig.link_cable_m``,
``simulation.initial_deg.<angle>``, ``simulation.initial_rate_deg_s.<angle>`` (the state
at the start of the fit window) and ``fit.time_offset_s`` (a residual camera-to-platform
offset added to alignment.json's; docs/fit.md).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from pipeline.errors import SessionError
from pipeline.model import ModelParams
from pipeline.session import ANGLES, Fit

log = logging.getLogger(__name__)

LENGTH_RANGE = 0.2  # effective cable lengths may move +-20 % from the session's
TIME_OFFSET_RANGE_S = 0.5
RATE_LIMIT_DEG_S = 500.0


@dataclass(frozen=True)
class Parameter:
    """One scalar: its dotted name, value (session units), bounds, and whether the fit moves it."""

    name: str
    value: float
    lower: float
    upper: float
    free: bool = False


def parameter_table(params: ModelParams, q0_deg: np.ndarray, qd0_deg_s: np.ndarray) -> list[Parameter]:
    """Every parameter the fit knows, at its start value; q0_deg, qd0_deg_s (4,) the window's first state."""
    angles = ANGLES if params.is_double else ANGLES[:2]
    table = [Parameter(f"rig.damping.{a}_n_m_s", float(params.damping[i]), 0.0, np.inf) for i, a in enumerate(angles)]
    table += [Parameter("antiswing.k_l", params.k_l, 0.0, np.inf),
              Parameter("antiswing.pretension_n", params.pretension_n, 0.0, params.max_tension_n),
              Parameter("rig.main_cable_m", params.L1, (1 - LENGTH_RANGE) * params.L1, (1 + LENGTH_RANGE) * params.L1)]
    if params.is_double:
        table.append(Parameter("rig.link_cable_m", params.L2, (1 - LENGTH_RANGE) * params.L2,
                               (1 + LENGTH_RANGE) * params.L2))
    table += [Parameter(f"simulation.initial_deg.{a}", float(np.clip(q0_deg[i], -89.0, 89.0)), -90.0, 90.0)
              for i, a in enumerate(angles)]
    table += [Parameter(f"simulation.initial_rate_deg_s.{a}", float(np.clip(qd0_deg_s[i], -499.0, 499.0)),
                        -RATE_LIMIT_DEG_S, RATE_LIMIT_DEG_S) for i, a in enumerate(angles)]
    table.append(Parameter("fit.time_offset_s", 0.0, -TIME_OFFSET_RANGE_S, TIME_OFFSET_RANGE_S))
    return table


def _group(name: str, group: str) -> bool:
    """Whether parameter ``name`` belongs to the [fit] free group ``group``."""
    prefixes = {"damping": ("rig.damping.",), "k_l": ("antiswing.k_l",), "pretension": ("antiswing.pretension_n",),
                "cable_lengths": ("rig.main_cable_m", "rig.link_cable_m"),
                "initial_state": ("simulation.initial_deg.", "simulation.initial_rate_deg_s."),
                "time_offset": ("fit.time_offset_s",)}
    return name.startswith(prefixes[group]) if group in prefixes else name == group


def free_parameters(session, table: list[Parameter], has_log: bool) -> list[Parameter]:
    """The table with ``free`` set from session.fit.free; unknown names raise a SessionError.

    The device's k_l and pretension stay fixed (with a warning) when antiswing is disabled,
    and the time offset when there is no platform log to shift.
    """
    free = set()
    for group in session.fit.free:
        group = "fit.time_offset_s" if group == "time_offset_s" else group
        hits = {p.name for p in table if _group(p.name, group)}
        if not hits:
            raise SessionError(f"{session.toml_path}: key 'fit.free': '{group}' names no parameter of this rig")
        free |= hits
    fixed_why = {}
    if not session.antiswing.enabled:
        fixed_why.update(dict.fromkeys(("antiswing.k_l", "antiswing.pretension_n"), "antiswing is disabled"))
    if not has_log:
        fixed_why["fit.time_offset_s"] = "there is no platform log"
    # the default free list (no [fit] free) names k_l for every rig: a free swing's fixed k_l is no news
    level = logging.INFO if tuple(session.fit.free) == Fit().free else logging.WARNING
    for name in sorted(free & set(fixed_why)):
        log.log(level, "%s: fit.free: %s stays fixed because %s", session.toml_path, name, fixed_why[name])
    free -= set(fixed_why)
    return [replace(p, free=p.name in free) for p in table]


def apply_values(params: ModelParams, table: list[Parameter], values: dict[str, float]):
    """ModelParams, q0 (4,) rad, qd0 (4,) rad/s and the residual time offset (s) for ``values``.

    ``values`` overrides the table's values by name (session units).
    """
    v = {p.name: values.get(p.name, p.value) for p in table}
    angles = ANGLES if params.is_double else ANGLES[:2]
    damping = np.array(params.damping, float)
    damping[:len(angles)] = [v[f"rig.damping.{a}_n_m_s"] for a in angles]
    model = replace(params, damping=damping, k_l=v["antiswing.k_l"], pretension_n=v["antiswing.pretension_n"],
                    L1=v["rig.main_cable_m"], L2=v.get("rig.link_cable_m", params.L2))
    q0, qd0 = np.zeros(4), np.zeros(4)
    q0[:len(angles)] = np.radians([v[f"simulation.initial_deg.{a}"] for a in angles])
    qd0[:len(angles)] = np.radians([v[f"simulation.initial_rate_deg_s.{a}"] for a in angles])
    return model, q0, qd0, v["fit.time_offset_s"]


_START_WORDS = {"initial_deg": "initial angles", "initial_rate_deg_s": "initial rates"}


def fixed_start(session, table: list[Parameter], window_start_s: float, record_start_s: float) -> list[Parameter]:
    """The table with a fixed initial state taken from [simulation] where that is the window's start.

    A fixed start state is a value, not a guess, and the contract makes [simulation] the fit's
    starting point: when the window starts at the record's first frame (within half a frame)
    the fixed initial angles and rates that session.toml states are its. A key it leaves out
    (its default 0 says nothing about the record), or a window starting later, keeps the data's
    estimate (a cubic over the window's first 0.5 s), the latter with a warning: its error is
    not in the parameters' std. Sweep 4 (free = ["cable_lengths"]): the
    cubic's psi2 rate was 7.3 deg/s off, and the cable lengths came out 11 and 8 std off.
    """
    stated = session.simulation.stated  # a key left out means 0, no statement about this record
    fixed = [p for p in table if not p.free and p.name.startswith(tuple(f"simulation.{k}." for k in stated))]
    guessed = [p for p in table if not p.free and p.name.startswith("simulation.initial_") and p not in fixed]
    if guessed:  # sweep 7: rates 1-2.6 deg/s off this way put psi1's damping at z -5.9
        log.warning("fit: %s neither free nor stated in [simulation]: fixed at the data's estimate over the first 0.5 s "
                    "(%s), whose error the parameters' std leaves out; free 'initial_state' in [fit] free, or state them",
                    " and ".join(sorted({_START_WORDS[p.name.split(".")[1]] for p in guessed})) + " are",
                    ", ".join(f"{p.name.split('.', 1)[1]} {p.value:+.2f}" for p in guessed))
    if not fixed:
        return table
    if window_start_s - record_start_s > 0.5 * session.frame_interval_s:
        log.warning("fit: the initial state is fixed but the window starts at %.3f s, after the record's start "
                    "(%.3f s): taken from the data's first 0.5 s, whose error the parameters' std leaves out; free "
                    "'initial_state' in [fit] free, or start the window at the record", window_start_s, record_start_s)
        return table
    sim = session.simulation
    given = {**{f"simulation.initial_deg.{a}": float(v) for a, v in zip(ANGLES, sim.initial_deg)},
             **{f"simulation.initial_rate_deg_s.{a}": float(v) for a, v in zip(ANGLES, sim.initial_rate_deg_s)}}
    log.info("fit: the fixed %s are [simulation]'s (the window starts at the record's start)",
             " and ".join(_START_WORDS[k] for k in stated))
    return [replace(p, value=given[p.name]) if p in fixed else p for p in table]
