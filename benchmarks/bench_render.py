"""Render speed of the synthetic rig (frames per second, one core's worth of numpy).

    /work/venv/bin/python benchmarks/bench_render.py [--frames 30]

A typical frame: hook, payload and pivot spheres, five cables, 5 sub-exposure renders,
4 x 4 supersampling, full sensor model; encoding/writing the frame is not included.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.synth.camera import look_at_calibration  # noqa: E402
from pipeline.synth.render import CameraView, Imaging, Scene, SphereSpec, SubStates, render_frame  # noqa: E402

log = logging.getLogger("bench_render")


def _states(t: float, substeps: int, exposure: float) -> SubStates:
    """A swinging rig (3 spheres, 5 cables) at the sub-exposure times around t."""
    ts = t + exposure * ((np.arange(substeps) + 0.5) / substeps - 0.5)
    A = np.array([1.18, 0.0, 2.21])
    M = A + np.stack([0.17 * np.sin(3 * ts), 0.1 * np.cos(3 * ts), -0.98 + 0 * ts], 1)
    K = M + np.stack([0.08 * np.sin(4 * ts), 0.05 * np.cos(4 * ts), -0.49 + 0 * ts], 1)
    pulleys = np.array([[1.67, 0, 2.3], [0.84, -0.78, 2.15], [0.84, 0.78, 2.15]])
    centres = np.stack([np.broadcast_to(A, M.shape), M, K], 1)
    cables = np.stack([np.stack([np.broadcast_to(A, M.shape), M], 1), np.stack([M, K], 1)]
                      + [np.stack([M, np.broadcast_to(p, M.shape)], 1) for p in pulleys], 1)
    return SubStates(centres, cables)


def bench(width: int, height: int, frames: int) -> float:
    f = 0.875 * width
    cal = look_at_calibration("bench", (width, height), (f, f), ((width - 1) / 2, (height - 1) / 2),
                              (-0.12, 0.06, 0, 0, 0), (1.25, -3.2, 1.45), (1.2, 0.0, 1.4))
    imaging = Imaging()
    view = CameraView.build(cal, imaging, 0)
    scene = Scene((SphereSpec("pivot", 0.03, (40, 200, 220)), SphereSpec("hook", 0.05, (40, 40, 210)),
                   SphereSpec("payload", 0.05, (210, 90, 30))))
    rng = np.random.default_rng(0)
    render_frame(scene, view, _states(0.0, imaging.substeps, imaging.exposure_s), imaging, rng)  # warm-up
    start = time.perf_counter()
    for k in range(frames):
        render_frame(scene, view, _states(0.03 * k, imaging.substeps, imaging.exposure_s), imaging, rng)
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for w, h in ((640, 480), (960, 720), (1280, 1024)):
        log.info("%dx%d: %.1f frames/s", w, h, bench(w, h, args.frames))


if __name__ == "__main__":
    main()
