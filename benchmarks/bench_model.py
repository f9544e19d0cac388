"""Speed of simulate() against a plain solve_ivp baseline, side by side in one run.

Case: the contract's example rig, 60 s, sea state 5 excitation, device on (k_l 0.5,
pretension 5 N), output every 0.03 s. Baseline: pipeline.model.reference (pure-Python
right-hand side, scipy solve_ivp DOP853, terminal events at the law's switches), at a
tolerance where it agrees with simulate() to the same accuracy (max deviation printed).

    /work/venv/bin/python benchmarks/bench_model.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from pipeline.model import ModelParams, simulate, sinusoidal_motion
from pipeline.model.reference import simulate_reference
from pipeline.session import Excitation

log = logging.getLogger("bench_model")

PARAMS = ModelParams(m1=20.0, L1=1.0, A_S=np.array([1.18, 0.0, 2.21]), m2=20.0, L2=0.5,
                     damping=np.array([0.3, 0.3, 0.05, 0.05]), C_S=np.array([1.67, 0.0, 2.30]),
                     J_S=np.array([0.84, -0.78, 2.15]), Q_S=np.array([0.84, 0.78, 2.15]),
                     antiswing_enabled=True, k_l=0.5, pretension_n=5.0)
Q0 = np.radians([10.0, 10.0, 10.0, 10.0])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    motion = sinusoidal_motion(Excitation(9.0, 2.0, 14.8, 6.0))
    t = np.arange(0.0, 60.0 + 1e-9, 0.03)
    simulate(PARAMS, motion, Q0, np.zeros(4), t)  # warm-up (compile or load the cache)
    best = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        fast = simulate(PARAMS, motion, Q0, np.zeros(4), t, with_forces=False)
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    q_ref = simulate_reference(PARAMS, motion, Q0, np.zeros(4), t, rtol=1e-9, atol=1e-9)
    base = time.perf_counter() - t0
    gold = simulate(PARAMS, motion, Q0, np.zeros(4), t, rtol=1e-12, atol=1e-12, with_forces=False)
    err_fast = np.degrees(np.max(np.abs(fast.q - gold.q)))
    err_base = np.degrees(np.max(np.abs(q_ref - gold.q)))
    log.info("simulate (numba DOPRI5, rtol 1e-9): best of %d: %.1f ms, %s", args.repeat, 1e3 * best, fast.stats)
    log.info("baseline (solve_ivp DOP853, pure Python, rtol 1e-9): %.2f s", base)
    log.info("max deviation from a 1e-12 run over 60 s: simulate %.2e deg, baseline %.2e deg", err_fast, err_base)
    log.info("ratio baseline / simulate: %.0f x", base / best)


if __name__ == "__main__":
    main()
