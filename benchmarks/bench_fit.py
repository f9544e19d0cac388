"""Fit speed: the pipeline's fit against a straightforward solve_ivp + least_squares fit, one run.

60 s of synthetic four-angle data (sea state 5 sinusoid, anti-swing on, noise 0.05 deg),
8 free parameters (k_l, 3 damping, 4 initial rates), start values 40-50 % off.
The baseline is the same least_squares problem (trf, soft_l1, same residuals and bounds)
with scipy's serial 2-point Jacobian and the model integrated by solve_ivp (RK45, same
tolerance) over pipeline.model.reference's pure-Python right-hand side. A full baseline
fit takes tens of minutes, so it is timed per simulation and extrapolated to the number
of simulations the fast fit needed (the baseline cannot need fewer: same optimizer, same
problem); --baseline-nfev N also runs a real baseline fit capped at N evaluations.

--log drives both truth and fit by a 200 Hz platform log instead (fast fit only: the
reference model takes sinusoids only); the time then includes the log's spline.

    python benchmarks/bench_fit.py [--duration 60] [--baseline-nfev 0] [--log]
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import align_fit_synth as synth  # noqa: E402
from pipeline import fit as fitmod  # noqa: E402
from pipeline import fit_problem  # noqa: E402
from pipeline.fit_params import apply_values  # noqa: E402
from pipeline.fit_data import initial_state, window  # noqa: E402
from pipeline.model import log_motion, params_from_session, simulate, sinusoidal_motion  # noqa: E402
from pipeline.platform_log import read_platform_log  # noqa: E402
from pipeline.model.reference import simulate_reference  # noqa: E402

# psi1's damping is fixed (at the truth): next to the device's k_l it is not identifiable (docs/fit.md)
# the initial angles are stated (the truth's): the fit frees the rates only
FREE = '\n[simulation]\ninitial_deg = [10.0, 10.0, 10.0, 10.0]\n[fit]\nfree = ["k_l", "rig.damping.theta1_n_m_s", "rig.damping.theta2_n_m_s", "rig.damping.psi2_n_m_s", ' \
       '"simulation.initial_rate_deg_s.theta1", "simulation.initial_rate_deg_s.psi1", ' \
       '"simulation.initial_rate_deg_s.theta2", "simulation.initial_rate_deg_s.psi2"]\n'


class _BaselineProblem(fit_problem.Problem):
    """The same residuals, integrated by solve_ivp over the pure-Python reference model."""

    def simulate(self, x):
        model, q0, qd0, _ = apply_values(self.params, self.table, {p.name: v for p, v in zip(self.free, x)})
        return np.degrees(simulate_reference(model, self.motion, q0, qd0, self.data.t, rtol=fit_problem.SIM_TOL,
                                             atol=fit_problem.SIM_TOL, method="RK45"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--log", action="store_true", help="drive by a 200 Hz platform log (no baseline)")
    ap.add_argument("--baseline-nfev", type=int, default=0, help="also run a real baseline fit capped at N evaluations")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory(prefix="bench_fit_") as folder:  # the sessions are scratch: removed after
        _bench(args, Path(folder))


def _bench(args: argparse.Namespace, folder: Path) -> None:
    """The fast fit against the baseline (or the log-driven fit) on sessions written under folder."""
    truth_s = synth.write_session(folder / "truth", synth.ANTISWING_TOML.format(k_l=0.5, c1=2.0, p1=2.0, c2=0.5))
    guess_s = synth.write_session(folder / "guess", synth.ANTISWING_TOML.format(k_l=0.3, c1=1.0, p1=2.0, c2=0.3) + FREE)
    truth = params_from_session(truth_s)
    motion = sinusoidal_motion(truth_s.simulation.excitation)
    t = np.arange(0.0, args.duration, synth.FRAME_S)
    simulate(truth, motion, np.radians([10] * 4), np.zeros(4), t[:10], with_forces=False)  # numba load/compile
    if args.log:
        _log_fit(folder, truth, guess_s, t)
        return
    aligned = synth.measured_angles(truth, motion, [10, 10, 10, 10], [0, 0, 0, 0], t)

    started = time.perf_counter()
    result = fitmod.fit_session(guess_s, aligned, None, None).to_json()
    fast_s = time.perf_counter() - started
    n_free = sum(p["free"] for p in result["parameters"].values())
    sims = result["n_simulations"]

    data = window(guess_s, aligned)
    q0, qd0 = initial_state(data)
    table = fitmod.free_parameters(guess_s, fitmod.parameter_table(params_from_session(guess_s), q0, qd0), False)
    pool = ThreadPoolExecutor(1)  # unused: the baseline lets least_squares difference serially
    base = _BaselineProblem(params_from_session(guess_s), table, motion, data, None, pool)
    x0 = np.array([p.value for p in base.free])
    started = time.perf_counter()
    base.residuals(x0)
    ref_sim_s = time.perf_counter() - started
    print(f"fit: {args.duration:g} s, 4 angles, {n_free} free parameters")
    print(f"fast fit        : {fast_s:7.2f} s  ({result['nfev']} evaluations + {result['njev']} Jacobians = "
          f"{sims} simulations, coarse pass included; "
          f"k_l {result['parameters']['antiswing.k_l']['value']:.4f} (truth 0.5))")
    print(f"baseline        : {ref_sim_s:7.2f} s per simulation -> {ref_sim_s * sims:7.1f} s for {sims} simulations "
          f"(extrapolated)")
    print(f"speed-up        : {ref_sim_s * sims / fast_s:7.1f} x  (target >= 20 x; fast fit target < 5 s)")
    if args.baseline_nfev:
        bounds = (np.array([p.lower for p in base.free]), np.array([p.upper for p in base.free]))
        started = time.perf_counter()
        res = fitmod.least_squares(base.residuals, x0, bounds=bounds, method="trf", loss="soft_l1",
                                   f_scale=fitmod.F_SCALE, x_scale="jac", max_nfev=args.baseline_nfev)
        print(f"baseline capped : {time.perf_counter() - started:7.1f} s for max_nfev={args.baseline_nfev} "
              f"({res.nfev} evaluations, status {res.status})")
    pool.shutdown()


def _log_fit(folder: Path, truth, guess_s, t: np.ndarray) -> None:
    """The fast fit driven by a noisy 200 Hz log (truth: the exact sea, offset 3.2 s, drift 40 ppm)."""
    span = (-5.0, t[-1] + 10.0)
    synth.platform_log_frame(*span, rate_hz=400.0, noise_deg=0.0).to_csv(folder / "exact.csv", index=False)
    exact = log_motion(read_platform_log(folder / "exact.csv"), 3.2, 40.0, lam=1e-12)
    synth.platform_log_frame(*span, rate_hz=200.0).to_csv(folder / "platform.csv", index=False)
    plog = read_platform_log(folder / "platform.csv")
    aligned = synth.measured_angles(truth, exact, [10, 10, 10, 10], [0, 0, 0, 0], t)
    started = time.perf_counter()
    result = fitmod.fit_session(guess_s, aligned, plog, {"offset_s": 3.2, "drift_ppm": 40.0}).to_json()
    print(f"log-driven fit  : {time.perf_counter() - started:7.2f} s ({result['nfev']} evaluations + "
          f"{result['njev']} Jacobians = {result['n_simulations']} simulations, coarse pass included; "
          f"k_l {result['parameters']['antiswing.k_l']['value']:.4f} (truth 0.5), min fit % "
          f"{min(m['fit_percent'] for m in result['metrics'].values()):.1f})")


if __name__ == "__main__":
    main()
