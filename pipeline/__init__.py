"""Measurement pipeline and model of the double-pendulum anti-swing crane rig.

Stages (one module each): session -> frames/track -> calibration -> reconstruct ->
align -> fit -> error_budget -> rerun_log / report. See docs/architecture.md.
"""

__version__ = "0.1.0"
