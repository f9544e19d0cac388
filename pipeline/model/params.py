"""Model parameters (the contract's [rig] and [antiswing]) and their packing for the kernel."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import InputError
from pipeline.session import Session

LAWS = ("paper", "symmetric")

# Indices into the float64 parameter vector the numba kernel reads (see pack()).
P_M1, P_M2, P_L1, P_L2, P_G = 0, 1, 2, 3, 4
P_C = 5  # 5..8: damping in ANGLES order
P_KL, P_PRE, P_TMAX, P_LAW, P_DEVICE, P_DOUBLE = 9, 10, 11, 12, 13, 14
N_PAR = 15


@dataclass(frozen=True)
class ModelParams:
    """Point-mass double (or single) pendulum on the moving suspension point A.

    Lengths m, masses kg, damping (4,) N m s/rad in ANGLES order, points (3,) in the
    ship frame S. ``m2``/``L2`` None or 0 make a single pendulum (theta2/psi2 are NaN).
    """

    m1: float
    L1: float
    A_S: np.ndarray
    m2: float | None = None
    L2: float | None = None
    g: float = 9.81
    damping: np.ndarray = field(default_factory=lambda: np.zeros(4))
    C_S: np.ndarray | None = None
    J_S: np.ndarray | None = None
    Q_S: np.ndarray | None = None
    antiswing_enabled: bool = False
    k_l: float = 0.1
    pretension_n: float = 0.0
    max_tension_n: float = 200.0
    law: str = "paper"

    def __post_init__(self):
        if self.law not in LAWS:
            raise InputError(f"antiswing.law: must be one of {', '.join(LAWS)}, got '{self.law}'")
        if self.antiswing_enabled and any(p is None for p in (self.C_S, self.J_S, self.Q_S)):
            raise InputError("rig.pulleys_m: C, J and Q are required when the anti-swing device is enabled")
        if np.shape(self.damping) != (4,):
            raise InputError(f"rig.damping: need 4 values (theta1, psi1, theta2, psi2), got {np.shape(self.damping)}")

    @property
    def is_double(self) -> bool:
        return bool(self.m2) and bool(self.L2)

    @property
    def device_active(self) -> bool:
        return self.antiswing_enabled and self.C_S is not None

    def points_S(self) -> np.ndarray:
        """(4, 3): A, C, J, Q in the ship frame (pulleys zero when absent)."""
        pulleys = [np.zeros(3) if p is None else np.asarray(p, float) for p in (self.C_S, self.J_S, self.Q_S)]
        return np.vstack([np.asarray(self.A_S, float), *pulleys])

    def pack(self) -> np.ndarray:
        """(N_PAR,) float64 vector for the numba kernel; a single pendulum gets m2 = L2 = 0."""
        p = np.zeros(N_PAR)
        p[P_M1], p[P_L1], p[P_G] = self.m1, self.L1, self.g
        if self.is_double:
            p[P_M2], p[P_L2], p[P_DOUBLE] = self.m2, self.L2, 1.0
        p[P_C:P_C + 4] = np.asarray(self.damping, float)
        p[P_KL], p[P_PRE], p[P_TMAX] = self.k_l, self.pretension_n, self.max_tension_n
        p[P_LAW] = LAWS.index(self.law)
        p[P_DEVICE] = 1.0 if self.device_active else 0.0
        return p


def params_from_session(session: Session) -> ModelParams:
    """ModelParams from a loaded session (pulleys None when [rig.pulleys_m] is absent)."""
    rig, aux = session.rig, session.antiswing
    pulleys = rig.pulleys
    return ModelParams(
        m1=rig.hook_mass_kg, L1=rig.main_cable_m, A_S=np.asarray(rig.suspension_point_m, float),
        m2=rig.payload_mass_kg if rig.is_double else None, L2=rig.link_cable_m if rig.is_double else None,
        g=rig.gravity_m_s2, damping=rig.damping.as_array(),
        C_S=None if pulleys is None else np.asarray(pulleys.C, float),
        J_S=None if pulleys is None else np.asarray(pulleys.J, float),
        Q_S=None if pulleys is None else np.asarray(pulleys.Q, float),
        antiswing_enabled=aux.enabled, k_l=aux.k_l, pretension_n=aux.pretension_n,
        max_tension_n=aux.max_tension_n, law=aux.law,
    )
