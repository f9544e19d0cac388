"""Equations of motion M(q) q'' = f(t, q, q') of the rig (numba kernel; derivation in docs/model.md).

Projected Newton-Euler: with the hook M = A + L1 u1 and the payload K = M + L2 u2,
their Jacobians J_M = [L1 u1_th, L1 u1_ps, 0, 0] and J_K = [L1 u1_th, L1 u1_ps, L2 u2_th,
L2 u2_ps] (3 x 4), the mass matrix is M = m1 J_M^T J_M + m2 J_K^T J_K and the right side
f = J_M^T (m1 g + F_aux - m1 a_M0) + J_K^T (m2 g - m2 a_K0) - c * q', where a_M0, a_K0
are the accelerations at q'' = 0 (A's acceleration plus the velocity-product terms).

The tension law is evaluated per *mode*, not per sign of the current rate, so that the
right-hand side is smooth inside an integration step; the integrator switches modes at
located events (integrator.py). psi mode +1: psi1' >= 0 branch, -1: psi1' < 0 branch,
0: Filippov sliding on psi1' = 0. theta mode 0: C slack (theta1' >= 0), 1: C pulling.
"""

from __future__ import annotations

import math

from numba import njit

from pipeline.model.nbkin import NJ, pose, ship_point, ship_point_acc, swing_frame, vadd, vdot, vscale, vsub
from pipeline.model.params import P_C, P_DEVICE, P_DOUBLE, P_G, P_KL, P_L1, P_L2, P_LAW, P_M1, P_M2, P_PRE, P_TMAX


@njit(**NJ)
def branch_tensions(psi_mode, th_mode, psid, thd, par):
    """(T_C, T_J, T_Q) in N for one mode (+1 or -1 for psi): the contract's law, clipped above.

    Inside its own region each formula is >= 0; outside (only at trial points of a step
    that the integrator cuts back to the event) it is the smooth continuation.
    """
    G = par[P_KL] * par[P_M1] * par[P_G]
    pre, tmax = par[P_PRE], par[P_TMAX]
    extra = pre if par[P_LAW] == 1.0 else 0.0  # "symmetric": pretension stays on the far cable too
    if psi_mode > 0:
        t_q, t_j = pre, extra + G * psid
    else:
        t_j, t_q = pre, extra - G * psid
    t_c = -G * thd if th_mode == 1 else 0.0
    return min(t_c, tmax), min(t_j, tmax), min(t_q, tmax)


@njit(**NJ)
def _cholesky_solve(mm, n, col):
    """Solve with the Cholesky factor stored in mm[:n, :n] (lower) for column ``col`` in place."""
    for i in range(n):
        s = mm[i, col]
        for k in range(i):
            s -= mm[i, k] * mm[k, col]
        mm[i, col] = s / mm[i, i]
    for i in range(n - 1, -1, -1):
        s = mm[i, col]
        for k in range(i + 1, n):
            s -= mm[k, i] * mm[k, col]
        mm[i, col] = s / mm[i, i]


@njit(**NJ)
def _cholesky(mm, n):
    for j in range(n):
        s = mm[j, j]
        for k in range(j):
            s -= mm[j, k] * mm[j, k]
        mm[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = mm[i, j]
            for k in range(j):
                s -= mm[i, k] * mm[j, k]
            mm[i, j] = s / mm[j, j]


@njit(**NJ)
def _aux_force(tc, tj, tq, M, pw):
    """Sum of the three cable pulls on the hook at M; pw = world positions of C, J, Q."""
    f = (0.0, 0.0, 0.0)
    for i, T in ((0, tc), (1, tj), (2, tq)):
        if T != 0.0:
            d = vsub(pw[i], M)
            f = vadd(f, vscale(T / math.sqrt(vdot(d, d)), d))
    return f


@njit(**NJ)
def accel(t, y, psi_mode, th_mode, par, pts, clock, msin, breaks, coefs, ws, mm, qdd, tens):
    """q'' (4,) and cable tensions (3,: C, J, Q) at time t, state y (8,) = q, q'.

    pts (4, 3): A, C, J, Q in S. ws (3, 6) and mm (4, 8) are scratch arrays. For a
    single pendulum (par[P_DOUBLE] = 0) only the first two angles move; qdd[2:] = 0.
    """
    pose(t, clock, msin, breaks, coefs, ws)
    A, rA = ship_point((pts[0, 0], pts[0, 1], pts[0, 2]), ws)
    a_A = ship_point_acc(rA, ws)
    m1, m2, L1, L2, g = par[P_M1], par[P_M2], par[P_L1], par[P_L2], par[P_G]
    n = 4 if par[P_DOUBLE] == 1.0 else 2
    u1, u1t, u1p, u1tt, u1tp = swing_frame(y[0], y[1])
    u2, u2t, u2p, u2tt, u2tp = swing_frame(y[2], y[3])
    td1, pd1, td2, pd2 = y[4], y[5], y[6], y[7]
    h1 = vadd(vadd(vscale(td1 * td1, u1tt), vscale(2.0 * td1 * pd1, u1tp)), vscale(-pd1 * pd1, u1))
    h2 = vadd(vadd(vscale(td2 * td2, u2tt), vscale(2.0 * td2 * pd2, u2tp)), vscale(-pd2 * pd2, u2))
    cols = (vscale(L1, u1t), vscale(L1, u1p), vscale(L2, u2t), vscale(L2, u2p))
    a_M0 = vadd(a_A, vscale(L1, h1))
    a_K0 = vadd(a_M0, vscale(L2, h2))
    f_M = vsub((0.0, 0.0, -m1 * g), vscale(m1, a_M0))
    f_K = vsub((0.0, 0.0, -m2 * g), vscale(m2, a_K0))
    f_MK = vadd(f_M, f_K)
    for i in range(n):
        for j in range(i + 1):
            mass = (m1 + m2) if j < 2 and i < 2 else m2  # J_M has no payload columns
            mm[i, j] = mass * vdot(cols[i], cols[j])
        mm[i, 4] = (vdot(cols[i], f_MK) if i < 2 else vdot(cols[i], f_K)) - par[P_C + i] * y[4 + i]
    _cholesky(mm, n)
    tens[0], tens[1], tens[2] = 0.0, 0.0, 0.0
    if par[P_DEVICE] == 1.0:
        M = vadd(A, vscale(L1, u1))
        pw = (ship_point((pts[1, 0], pts[1, 1], pts[1, 2]), ws)[0], ship_point((pts[2, 0], pts[2, 1], pts[2, 2]), ws)[0],
              ship_point((pts[3, 0], pts[3, 1], pts[3, 2]), ws)[0])
        lam = _sliding_blend(mm, n, cols, M, pw, th_mode, td1, pd1, par) if psi_mode == 0 else (
            1.0 if psi_mode == 1 else 0.0)  # weight of the +1 branch
        for side in (1, -1):
            w = lam if side == 1 else 1.0 - lam
            if w != 0.0:
                tc, tj, tq = branch_tensions(side, th_mode, pd1, td1, par)
                F = _aux_force(tc, tj, tq, M, pw)
                mm[0, 4] += w * vdot(cols[0], F)
                mm[1, 4] += w * vdot(cols[1], F)
                tens[0] += w * tc
                tens[1] += w * tj
                tens[2] += w * tq
    _cholesky_solve(mm, n, 4)
    for i in range(4):
        qdd[i] = mm[i, 4] if i < n else 0.0
    if psi_mode == 0:
        qdd[1] = 0.0  # exactly on the sliding surface psi1' = 0


@njit(**NJ)
def _sliding_blend(mm, n, cols, M, pw, th_mode, td1, pd1, par):
    """Filippov weight lam of the +1 branch that makes psi1'' = 0 (mm holds the factor and base rhs).

    psi1'' is linear in the generalized cable force, so psi1''(lam) = lam a+ + (1 - lam) a-
    and lam = a- / (a- - a+), clipped to [0, 1] (it lies inside while sliding is valid).
    """
    a = [0.0, 0.0]
    for k, side in enumerate((1, -1)):
        tc, tj, tq = branch_tensions(side, th_mode, pd1, td1, par)
        F = _aux_force(tc, tj, tq, M, pw)
        for i in range(n):
            mm[i, 5] = mm[i, 4]
        mm[0, 5] += vdot(cols[0], F)
        mm[1, 5] += vdot(cols[1], F)
        _cholesky_solve(mm, n, 5)
        a[k] = mm[1, 5]
    if a[1] == a[0]:
        return 0.5
    return min(max(a[1] / (a[1] - a[0]), 0.0), 1.0)
