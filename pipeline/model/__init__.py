"""The rig model: geometry, platform kinematics, equations of motion, fast integrator.

docs/model.md derives the equations; the public API is re-exported here.
"""

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path

import numba as _numba

# numba's cache=True checks only the source file of the function it compiles, not the
# kernel files it calls; key the cache folder on all kernel sources so an edit anywhere
# in the kernel cannot leave a stale compiled integrator behind.
_KERNEL = ("nbkin.py", "dynamics.py", "integrator.py", "params.py")
_digest = _hashlib.sha1(b"".join((_Path(__file__).with_name(f)).read_bytes() for f in _KERNEL)).hexdigest()[:12]
_numba.config.CACHE_DIR = str(_Path(_os.environ.get("NUMBA_CACHE_DIR") or _Path(__file__).with_name("__pycache__"))
                              / f"numba-{_digest}")

from pipeline.model.crane import crane_points
from pipeline.model.metrics import mechanical_energy, natural_frequencies, settling_time_s, swing_reduction_percent
from pipeline.model.motion import PlatformMotion, log_motion, sinusoidal_motion, still_motion
from pipeline.model.params import ModelParams, params_from_session
from pipeline.model.simulator import SimResult, rig_rhs, simulate

__all__ = [
    "ModelParams", "params_from_session", "PlatformMotion", "still_motion", "sinusoidal_motion", "log_motion",
    "simulate", "rig_rhs", "SimResult", "crane_points", "natural_frequencies", "mechanical_energy",
    "swing_reduction_percent", "settling_time_s",
]
