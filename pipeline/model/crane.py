"""The paper's crane geometry (its eqs. 2-4 and 10) as the contract's ship-frame points."""

from __future__ import annotations

import numpy as np


def crane_points(alpha, beta, L_OC, L_OH, L_HI, L_LJ, L_OA, base=(0.0, 0.0, 2.0)) -> dict[str, np.ndarray]:
    """Ship-frame points A, C, J, Q (each (3,), m) from the boom parameters.

    alpha: boom luffing angle, beta: out angle of the folding arm (rad); lengths in m;
    base: the crane base O in S (the paper's L_x, L_y, L_z). Eq. (10) with the ship level
    gives A = O + L_OA [cos alpha, 0, sin alpha] (its printed z component has cos alpha
    where the x component's geometry needs sin alpha: a typo); eqs. (2)-(4) give J, Q, C.
    """
    O = np.asarray(base, dtype=float)
    ca, sa = np.cos(alpha), np.sin(alpha)
    reach_J = L_OH + L_LJ * np.sin(beta)  # along the boom, to the folding arm's tip
    J = O + np.array([reach_J * ca, -L_HI - L_LJ * np.cos(beta), reach_J * sa])
    return {
        "A": O + L_OA * np.array([ca, 0.0, sa]),
        "C": O + L_OC * np.array([ca, 0.0, sa]),
        "J": J,
        "Q": J * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 2 * O[1], 0.0]),
    }
