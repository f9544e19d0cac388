"""simulate(params, motion, q0, qd0, t_out): the rig model integrated and sampled at t_out."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import InputError, StageError
from pipeline.log_once import warn_once
from pipeline.model.dynamics import accel
from pipeline.model.integrator import STATUS_MAX_STEPS, STATUS_OK, integrate, sample_tensions
from pipeline.model.motion import PlatformMotion
from pipeline.model.params import ModelParams

log = logging.getLogger(__name__)

DEFAULT_RTOL = 1e-9
DEFAULT_ATOL = 1e-9


@dataclass(frozen=True)
class SimResult:
    """Samples at t (N,): q, qd (N, 4) rad and rad/s (absolute, world frame; theta2/psi2 NaN
    for a single pendulum), tensions (N, 3) N on the cables to C, J, Q, A (N, 3) m in W."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tensions: np.ndarray
    A: np.ndarray
    stats: dict = field(default_factory=dict)


def model_tuple(params: ModelParams, motion: PlatformMotion) -> tuple:
    """The kernel's model tuple (par, pts, clock, msin, breaks, coefs)."""
    return (params.pack(), params.points_S(), *motion.encoded())


def simulate(params: ModelParams, motion: PlatformMotion, q0, qd0, t_out, *, rtol: float = DEFAULT_RTOL,
             atol: float = DEFAULT_ATOL, h_max: float = 0.1, max_steps: int = 2_000_000,
             with_forces: bool = True) -> SimResult:
    """Integrate from the state (q0 (4,) rad, qd0 (4,) rad/s) at t_out[0] and sample at t_out (N,).

    t_out must be increasing. rtol/atol are the step-size control tolerances (on angles in
    rad and rates in rad/s); with_forces=False skips the tensions and A (the fit's inner loop).
    """
    t_out = np.ascontiguousarray(t_out, dtype=float)
    if t_out.ndim != 1 or t_out.size < 1 or np.any(np.diff(t_out) <= 0) or not np.all(np.isfinite(t_out)):
        raise InputError("simulate: t_out must be a finite, strictly increasing 1-D array")
    y0 = np.concatenate([np.asarray(q0, float), np.asarray(qd0, float)])
    if y0.shape != (8,) or not np.all(np.isfinite(y0[[0, 1, 4, 5]])):
        raise InputError("simulate: q0 and qd0 must each hold 4 finite values (theta1, psi1, theta2, psi2)")
    if not params.is_double:
        y0[[2, 3, 6, 7]] = 0.0
    if not motion.covers(t_out[0], t_out[-1]):
        span = motion.camera_span()
        warn_once(log, ("uncovered",) + tuple(round(v, 2) for v in (*span, t_out[0], t_out[-1])),
                  "platform log spans camera time %.2f to %.2f s only, not all of %.2f to %.2f s: outside it its "
                  "end pose is held", *span, t_out[0], t_out[-1])
    model = model_tuple(params, motion)
    y, modes, stats, status = integrate(t_out, y0, model, rtol, atol, h_max, max_steps)
    if status != STATUS_OK:
        why = "too many steps" if status == STATUS_MAX_STEPS else "step size underflow"
        raise StageError(f"simulate: integration stopped at a sample of {t_out[np.isnan(y[:, 0]).argmax()]:.3f} s ({why})")
    if not params.is_double:
        y[:, [2, 3, 6, 7]] = np.nan
    tensions = sample_tensions(t_out, y, modes, model) if with_forces else np.full((t_out.size, 3), np.nan)
    A = motion.point(params.A_S, t_out) if with_forces else np.full((t_out.size, 3), np.nan)
    info = dict(zip(("steps", "rejected", "events", "sliding_entries"), (int(v) for v in stats)))
    return SimResult(t=t_out, q=y[:, :4], qd=y[:, 4:], tensions=tensions, A=A, stats=info)


def rig_rhs(t: float, x, u: PlatformMotion, params: ModelParams) -> np.ndarray:
    """The model as a python-control style ``f(t, x, u, params)``: dx/dt (8,).

    x (8,) = (q, q') rad and rad/s; u is the platform motion (the input). The tension law's
    branch is the one the signs of psi1' and theta1' at x select; switching and Filippov
    sliding are the integrator's business (:func:`simulate`), not this function's.
    """
    x = np.ascontiguousarray(x, dtype=float)
    par, pts, clock, msin, breaks, coefs = model_tuple(params, u)
    psi_mode = 1 if x[5] >= 0.0 else -1
    th_mode = 1 if x[4] < 0.0 else 0  # cable C pulls only while theta1' < 0
    qdd, tens = np.zeros(4), np.zeros(3)
    accel(float(t), x, psi_mode, th_mode, par, pts, clock, msin, breaks, coefs, np.zeros((3, 6)),
          np.zeros((4, 8)), qdd, tens)
    return np.concatenate([x[4:], qdd])
