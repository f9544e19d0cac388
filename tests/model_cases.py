"""Parameter sets shared by the model tests (the contract's example rig)."""

import dataclasses

import numpy as np

from pipeline.model import ModelParams

PULLEYS = dict(C_S=np.array([1.67, 0.0, 2.30]), J_S=np.array([0.84, -0.78, 2.15]), Q_S=np.array([0.84, 0.78, 2.15]))
FREE = ModelParams(m1=20.0, L1=1.0, A_S=np.array([1.18, 0.0, 2.21]), m2=20.0, L2=0.5)
DAMPED = dataclasses.replace(FREE, damping=np.array([0.3, 0.3, 0.05, 0.05]))
DEVICE = dataclasses.replace(DAMPED, **PULLEYS, antiswing_enabled=True, k_l=0.5, pretension_n=5.0)
Q0 = np.radians([10.0, 10.0, 10.0, 10.0])
