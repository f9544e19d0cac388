"""Geometry of the contract (docs/model.md, the paper's equations 1-5 and 8-10).

All angles in radians. Arrays broadcast over leading dimensions: a "(..., 3)" argument
may be a single point (3,) or a trajectory (N, 3).
"""

from __future__ import annotations

import numpy as np


def rot_x(a):
    """Active rotation about x by ``a`` (rad): (...,) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a):
    """Active rotation about y by ``a`` (rad): (...,) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a):
    """Active rotation about z by ``a`` (rad): (...,) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def platform_rotation(roll, pitch, yaw=0.0):
    """Ship-to-world rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` (rad): (...,) -> (..., 3, 3)."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (roll, pitch, yaw)))
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def ship_to_world(p_S, roll, pitch, yaw=0.0, translation=(0.0, 0.0, 0.0)):
    """World position of a point fixed on the platform.

    p_S: (3,) ship-frame point; roll, pitch, yaw: (N,) or scalars (rad);
    translation: (..., 3) surge, sway, heave (m). Returns (..., 3).
    p_W = [surge, sway, heave] + Rz(yaw) Ry(pitch) Rx(roll) p_S
    """
    R = platform_rotation(roll, pitch, yaw)
    return np.asarray(translation, dtype=float) + R @ np.asarray(p_S, dtype=float)


def swing_direction(theta, psi):
    """Unit cable direction u(theta, psi) = [cos psi sin theta, sin psi, -cos psi cos theta].

    theta, psi: (...,) rad. Returns (..., 3).
    """
    theta, psi = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(psi, dtype=float))
    return np.stack([np.cos(psi) * np.sin(theta), np.sin(psi), -np.cos(psi) * np.cos(theta)], -1)


def swing_angles(d):
    """Inverse of :func:`swing_direction` for any non-zero vector d: (..., 3) -> (theta, psi) (...,).

    psi = asin(d_y / |d|) in [-pi/2, pi/2]; theta = atan2(d_x, -d_z).
    """
    d = np.asarray(d, dtype=float)
    n = np.linalg.norm(d, axis=-1)
    psi = np.arcsin(np.clip(d[..., 1] / n, -1.0, 1.0))
    theta = np.arctan2(d[..., 0], -d[..., 2])
    return theta, psi


def rig_points(A, q, L1, L2=None):
    """Hook centre M and payload centre K (the contract's swing angles; paper eqs. 1, 5).

    A: (..., 3) suspension point in W; q: (..., 4) = theta1, psi1, theta2, psi2 (rad);
    L1, L2: cable lengths (m), L2 None for a single pendulum (K is then NaN).
    Returns M, K, each (..., 3).
    """
    q = np.asarray(q, dtype=float)
    M = np.asarray(A, dtype=float) + L1 * swing_direction(q[..., 0], q[..., 1])
    if L2 is None:
        return M, np.full_like(M, np.nan)
    return M, M + L2 * swing_direction(q[..., 2], q[..., 3])


def swing_direction_partials(theta, psi):
    """Partial derivatives of u(theta, psi): (u_theta, u_psi), each (..., 3).

    u_theta = [cos psi cos theta, 0, cos psi sin theta], u_psi = [-sin psi sin theta, cos psi, sin psi cos theta].
    """
    theta, psi = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(psi, dtype=float))
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    u_theta = np.stack([cp * ct, np.zeros_like(ct), cp * st], -1)
    u_psi = np.stack([-sp * st, cp, sp * ct], -1)
    return u_theta, u_psi
