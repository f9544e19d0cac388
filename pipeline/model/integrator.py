"""Adaptive Dormand-Prince 5(4) integrator with dense output and located switching events.

Specialised to the rig (dynamics.accel): the tension law's mode is held fixed within a
step; after each accepted step the switching functions are checked and, when one has
changed sign, its zero is located on the step's quartic dense output by bisection, the
step is cut back to it and the mode changes there (docs/model.md, "Switching").

``model`` is the tuple (par, pts, clock, msin, breaks, coefs) of params.pack(),
ModelParams.points_S() and the motion encoding of nbkin.py.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pipeline.model.dynamics import accel
from pipeline.model.nbkin import NJ
from pipeline.model.params import P_DEVICE, P_DOUBLE

# Dormand-Prince 5(4) tableau and the quartic dense-output matrix (as in scipy's RK45).
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656]])
_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
_P = np.array([
    [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0.0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423]])

STATUS_OK, STATUS_MAX_STEPS, STATUS_STEP_UNDERFLOW = 0, 1, 2
EV_NONE, EV_PSI, EV_THETA = 0, 1, 2


@njit(**NJ)
def _deriv(t, y, pm, tm, model, ws, mm, qdd, tens, dy):
    """dy (8,) = (q', q'') for the mode pair (pm, tm)."""
    par, pts, clock, msin, breaks, coefs = model
    accel(t, y, pm, tm, par, pts, clock, msin, breaks, coefs, ws, mm, qdd, tens)
    for i in range(4):
        dy[i] = y[4 + i]
        dy[4 + i] = qdd[i]


@njit(**NJ)
def _branch_rates(t, y, tm, model, ws, mm, qdd, tens):
    """psi1'' on the +1 and on the -1 branch of the law at (t, y): (a_plus, a_minus)."""
    par, pts, clock, msin, breaks, coefs = model
    accel(t, y, 1, tm, par, pts, clock, msin, breaks, coefs, ws, mm, qdd, tens)
    a_plus = qdd[1]
    accel(t, y, -1, tm, par, pts, clock, msin, breaks, coefs, ws, mm, qdd, tens)
    return a_plus, qdd[1]


@njit(**NJ)
def _choose_psi_mode(t, y, tm, prefer, model, ws, mm, qdd, tens):
    """Mode on psi1' = 0: the branch whose acceleration leaves the surface into its own
    region; both do (repulsive): ``prefer``; neither (both push back): sliding (0)."""
    a_plus, a_minus = _branch_rates(t, y, tm, model, ws, mm, qdd, tens)
    plus_ok, minus_ok = a_plus >= 0.0, a_minus <= 0.0
    if plus_ok and minus_ok:
        return prefer
    if plus_ok:
        return 1
    if minus_ok:
        return -1
    return 0


@njit(**NJ)
def _choose_theta_mode(t, y, pm, model, ws, mm, qdd, tens):
    """C mode on theta1' = 0 (the law is continuous there): 1 when theta1' is about to go negative."""
    par, pts, clock, msin, breaks, coefs = model
    accel(t, y, pm, 0, par, pts, clock, msin, breaks, coefs, ws, mm, qdd, tens)
    return 1 if qdd[0] < 0.0 else 0


@njit(**NJ)
def _dense(y0, h, Q, theta, out):
    """Quartic dense output at fraction theta of the step: out = y0 + h Q [th, th^2, th^3, th^4]."""
    t2 = theta * theta
    for i in range(y0.shape[0]):
        out[i] = y0[i] + h * theta * (Q[i, 0] + theta * Q[i, 1] + t2 * Q[i, 2] + t2 * theta * Q[i, 3])


@njit(**NJ)
def _in_region(t, y, pm, tm, which, model, ws, mm, qdd, tens):
    """True while the state is inside the region of the current mode for switch ``which``."""
    if which == EV_THETA:
        return y[4] <= 0.0 if tm == 1 else y[4] >= 0.0
    if pm == 1:
        return y[5] >= 0.0
    if pm == -1:
        return y[5] <= 0.0
    a_plus, a_minus = _branch_rates(t, y, tm, model, ws, mm, qdd, tens)
    return a_plus < 0.0 and a_minus > 0.0  # sliding holds while both branches push back


@njit(**NJ)
def _locate(t, h, y0, Q, pm, tm, which, model, ws, mm, qdd, tens, yt):
    """Fraction of the step where the mode's region is first left (bisection on the dense output)."""
    lo, hi = 0.0, 1.0
    while (hi - lo) * h > 1e-13 * max(1.0, abs(t)):
        mid = 0.5 * (lo + hi)
        _dense(y0, h, Q, mid, yt)
        if _in_region(t + mid * h, yt, pm, tm, which, model, ws, mm, qdd, tens):
            lo = mid
        else:
            hi = mid
    return hi


@njit(**NJ)
def _error_norm(y, y_new, K, h, rtol, atol, n_active):
    s = 0.0
    for i in range(8):
        if n_active == 4 or i % 4 < 2:
            e = 0.0
            for k in range(7):
                e += _E[k] * K[k, i]
            sc = atol + rtol * max(abs(y[i]), abs(y_new[i]))
            s += (h * e / sc) ** 2
    return math.sqrt(s / (2 * n_active))


@njit(**NJ)
def integrate(t_out, y0, model, rtol, atol, h_max, max_steps):
    """Integrate from t_out[0] (state y0 (8,)) and sample at every t_out (N,), increasing.

    Returns y_out (N, 8), modes (N, 2) int (psi mode, theta mode at each sample),
    stats (4,) int (steps, rejected, events, sliding entries) and a status code.
    """
    par = model[0]
    device = par[P_DEVICE] == 1.0
    n_active = 4 if par[P_DOUBLE] == 1.0 else 2
    N = t_out.shape[0]
    y_out = np.full((N, 8), np.nan)
    modes = np.zeros((N, 2), dtype=np.int64)
    stats = np.zeros(4, dtype=np.int64)
    ws, mm = np.zeros((3, 6)), np.zeros((4, 8))
    qdd, tens = np.zeros(4), np.zeros(3)
    K = np.zeros((7, 8))
    Q = np.zeros((8, 4))
    y, y_new, ys, yt, f = y0.copy(), np.zeros(8), np.zeros(8), np.zeros(8), np.zeros(8)
    t, t_end = t_out[0], t_out[N - 1]
    pm, tm = 1, 0
    if device:
        pm = 1 if y[5] > 0.0 else (-1 if y[5] < 0.0 else _choose_psi_mode(t, y, 0, 1, model, ws, mm, qdd, tens))
        tm = 1 if y[4] < 0.0 else (0 if y[4] > 0.0 else _choose_theta_mode(t, y, pm, model, ws, mm, qdd, tens))
        if pm == 0:
            stats[3] += 1
    y_out[0, :] = y
    modes[0, 0], modes[0, 1] = pm, tm
    j = 1
    _deriv(t, y, pm, tm, model, ws, mm, qdd, tens, f)
    h = min(h_max, 0.01 / max(1.0, math.sqrt(np.sum(f[4:] ** 2))))
    status = STATUS_OK
    while j < N:
        if stats[0] + stats[1] >= max_steps:
            status = STATUS_MAX_STEPS
            break
        h = min(h, h_max, t_end - t)
        if h <= 1e-14 * max(1.0, abs(t)):
            status = STATUS_STEP_UNDERFLOW
            break
        K[0, :] = f
        for s in range(1, 6):
            for i in range(8):
                acc = 0.0
                for k in range(s):
                    acc += _A[s, k] * K[k, i]
                ys[i] = y[i] + h * acc
            _deriv(t + _C[s] * h, ys, pm, tm, model, ws, mm, qdd, tens, K[s])
        for i in range(8):
            acc = 0.0
            for k in range(6):
                acc += _B[k] * K[k, i]
            y_new[i] = y[i] + h * acc
        _deriv(t + h, y_new, pm, tm, model, ws, mm, qdd, tens, K[6])
        err = _error_norm(y, y_new, K, h, rtol, atol, n_active)
        factor = 10.0 if err == 0.0 else min(10.0, max(0.2, 0.9 * err ** -0.2))
        if err > 1.0:
            stats[1] += 1
            h *= min(1.0, factor)
            continue
        stats[0] += 1
        for i in range(8):
            for c in range(4):
                acc = 0.0
                for k in range(7):
                    acc += K[k, i] * _P[k, c]
                Q[i, c] = acc
        theta_ev, kind = 1.0, EV_NONE
        if device:
            for which in (EV_PSI, EV_THETA):
                if not _in_region(t + h, y_new, pm, tm, which, model, ws, mm, qdd, tens):
                    th = _locate(t, h, y, Q, pm, tm, which, model, ws, mm, qdd, tens, yt)
                    if th < theta_ev or kind == EV_NONE:
                        theta_ev, kind = th, which
        t_stop = t + theta_ev * h
        while j < N and t_out[j] <= t_stop:
            _dense(y, h, Q, (t_out[j] - t) / h, y_out[j])
            modes[j, 0], modes[j, 1] = pm, tm
            j += 1
        if kind == EV_NONE:
            t += h
            y[:] = y_new
            f[:] = K[6]
        else:
            stats[2] += 1
            _dense(y, h, Q, theta_ev, yt)
            y[:] = yt
            t = t_stop
            if kind == EV_PSI:
                prefer = -1 if pm == 1 else 1
                if pm != 0:
                    y[5] = 0.0
                pm = _choose_psi_mode(t, y, tm, prefer, model, ws, mm, qdd, tens)
                if pm == 0:
                    stats[3] += 1
            else:
                y[4] = 0.0
                tm = 1 - tm
            _deriv(t, y, pm, tm, model, ws, mm, qdd, tens, f)
        h *= factor
    return y_out, modes, stats, status


@njit(**NJ)
def sample_tensions(t_out, y_out, modes, model):
    """Cable tensions (N, 3: C, J, Q) in N at the samples, with the mode active at each."""
    par, pts, clock, msin, breaks, coefs = model
    N = t_out.shape[0]
    tens_out = np.full((N, 3), np.nan)
    ws, mm, qdd, tens = np.zeros((3, 6)), np.zeros((4, 8)), np.zeros(4), np.zeros(3)
    for j in range(N):
        if not np.isnan(y_out[j, 0]):
            accel(t_out[j], y_out[j], modes[j, 0], modes[j, 1], par, pts, clock, msin, breaks, coefs,
                  ws, mm, qdd, tens)
            tens_out[j, :] = tens
    return tens_out
