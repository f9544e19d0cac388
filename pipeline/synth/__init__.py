"""Synthetic rig: sessions with known truth, rendered like a high-speed camera records them.

``synthesize(scenario, out)`` is `python -m pipeline synth`; ``render_frame`` and
``render_twin`` re-render trajectories for the error budget. docs/synth.md has the format.
"""

from pipeline.synth.generate import synthesize
from pipeline.synth.scenario import load_scenario

__all__ = ["synthesize", "load_scenario"]
