"""What the cameras see of the rig: marker spheres and cables at given camera times.

The pendulum state q(t) comes from the model (pipeline.model.simulate) or from any
trajectory; A, the pulleys and the deck markers move with the platform
(``PlatformMotion.point``, i.e. geometry.ship_to_world); M and K follow the contract's
swing angles (geometry.rig_points).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.interpolate import CubicSpline

from pipeline.model import PlatformMotion
from pipeline.model.geometry import rig_points
from pipeline.session import Session
from pipeline.synth.render import Scene, SphereSpec, SubStates

BRIGHT_BGR = (235.0, 235.0, 235.0)  # a "bright" marker: white, retro-reflective look

Trajectory = Callable[[np.ndarray], np.ndarray]  # camera times (n,) -> q (n, 4) rad


def rig_scene(session: Session) -> Scene:
    """The marker spheres of ``session`` in its [[marker]] order."""
    return Scene(tuple(SphereSpec(m.name, m.radius_m, BRIGHT_BGR if m.appearance == "bright" else tuple(map(float, m.bgr)))
                       for m in session.markers))


def rig_states(session: Session, motion: PlatformMotion, trajectory: Trajectory, times: np.ndarray) -> SubStates:
    """Sphere centres (S, M, 3) and cable ends (S, C, 2, 3) in W at camera times (S,)."""
    times = np.asarray(times, float)
    rig = session.rig
    A = motion.point(rig.suspension_point_m, times)
    M, K = rig_points(A, trajectory(times), rig.main_cable_m, rig.link_cable_m)
    where = {"hook": M, "payload": K, "pivot": A}
    centres = [where[m.role] if m.role != "platform" else motion.point(m.position_m, times) for m in session.markers]
    cables = [(A, M)]
    if rig.is_double:
        cables.append((M, K))
    if session.antiswing.enabled and rig.pulleys is not None:
        cables += [(M, motion.point(p, times)) for p in (rig.pulleys.C, rig.pulleys.J, rig.pulleys.Q)]
    return SubStates(np.stack(centres, axis=1), np.stack([np.stack(c, axis=1) for c in cables], axis=1))


def exposure_times(t_frame: float, exposure_s: float, substeps: int) -> np.ndarray:
    """Sub-exposure sample times (substeps,), evenly spread over an exposure centred on t_frame."""
    return t_frame + exposure_s * ((np.arange(substeps) + 0.5) / substeps - 0.5)


def trajectory_from_samples(t: np.ndarray, q: np.ndarray) -> Trajectory:
    """A smooth q(t) through samples t (N,), q (N, 4) rad (cubic spline; NaN columns stay NaN)."""
    q = np.asarray(q, float)
    spline = CubicSpline(np.asarray(t, float), np.nan_to_num(q), axis=0)
    single = np.isnan(q).all(axis=0)
    def trajectory(times):
        out = spline(np.clip(times, t[0], t[-1]))
        out[:, single] = np.nan
        return out
    return trajectory


def lookup_trajectory(t: np.ndarray, q: np.ndarray) -> Trajectory:
    """q at exactly the sample times t (N,) (q (N, 4)); times before t[0] hold q[0] (the rig
    is held until it is released at t[0])."""
    def trajectory(times):
        idx = np.searchsorted(t, np.maximum(times, t[0]))
        if np.any(idx >= len(t)) or np.any(t[np.minimum(idx, len(t) - 1)] != np.maximum(times, t[0])):
            raise ValueError("lookup_trajectory: a time that was not simulated")
        return q[idx]
    return trajectory
