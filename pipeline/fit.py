"""Grey-box fit of the rig model to the measured angles (fit.json, simulation.csv, residuals.csv).

The model (pipeline.model.simulate) is driven by the aligned platform motion; the free
parameters chosen in [fit] free (fit_params.py) are estimated by bounded robust least
squares (scipy trf, soft_l1, as aniposelib does; x_scale from typical parameter sizes) on the residuals
weighted by 1 / std of each sample. The Jacobian is forward differences whose perturbed
simulations run on two threads (the numba kernel releases the GIL). Parameter std from a
Newey-West covariance of the robust-scaled residuals (they are coloured when model or
reconstruction error dominates). The platform log is denoised first (fit_motion.py).
See docs/fit.md.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from pipeline.errors import StageError
from pipeline.fit_params import Parameter, fixed_start, free_parameters, parameter_table
from pipeline.fit_residuals import angle_metrics, coloured_covariance, minima_spread, swing_metrics, whiteness
from pipeline.fit_data import (FitData, covered, excitation, from_window_start, initial_state, lag_prior,
                                offset_prior, window)
from pipeline.fit_motion import excitation_motion, renoised
from pipeline.fit_problem import Problem
from pipeline.model import params_from_session
from pipeline.platform_log import PlatformLog
from pipeline.session import ANGLES
from pipeline.progress import progress

log = logging.getLogger(__name__)

F_SCALE = 2.5  # soft_l1 knee, in weighted (std) units
# A first, cheap pass on the window's start brings far-off start values close; the full
# window then needs a few iterations only (most of a cold fit's iterations are far away).
COARSE_WINDOW_S, COARSE_FTOL, FTOL = 15.0, 1e-4, 1e-6
N_THREADS = 2
INPUT_DRAWS, INPUT_SEED = 16, 0  # the log-noise bootstrap (_input_covariance)
RESTART_STD = 2.0  # restarts from the solution +- this many std along its least-determined direction
SAME_BASIN_STD = 0.5  # a restart that ends closer than this (in std, every parameter) found the same minimum
SIGNIFICANT_COST = 2.0  # a restart's minimum replaces the first one when its cost is lower by this many c2


@dataclass
class FitResult:
    """fit.json (to_json), simulation.csv (.simulation) and residuals.csv (.residuals)."""

    parameters: list[Parameter]
    std: dict[str, float]
    correlation: np.ndarray  # (n_free, n_free), free parameters in table order
    metrics: dict
    swing: dict
    whiteness: dict
    simulation: pd.DataFrame
    residuals: pd.DataFrame
    info: dict = field(default_factory=dict)  # cost, nfev, wall_s, window_s, ...

    def to_json(self) -> dict:
        free = [p.name for p in self.parameters if p.free]
        return {
            "parameters": {p.name: {"value": p.value, "std": self.std.get(p.name, 0.0 if not p.free else None),
                                    "bounds": [p.lower, p.upper], "free": p.free} for p in self.parameters},
            "metrics": self.metrics, "swing": self.swing, "whiteness": self.whiteness,
            "correlation": {"names": free, "matrix": self.correlation.tolist()}, **self.info,
        }


def fit_session(session, aligned: pd.DataFrame, platform_log: PlatformLog | None, alignment: dict | None) -> FitResult:
    """Fit the free parameters of session.fit to ``aligned`` (angles.csv columns + roll_deg, pitch_deg)."""
    started = time.perf_counter()
    data = window(session, aligned)
    motion, clock, source, smoothing = excitation(session, platform_log, alignment, data)
    if clock is not None:
        data = covered(data, platform_log, *clock, motion.camera_span(), session.rig)
    aligned_offset, t_ref = None if clock is None else clock[0], float(data.t[0])
    data, motion, clock = from_window_start(data, motion, clock, t_ref)
    params = params_from_session(session)
    q0, qd0 = initial_state(data)
    table = free_parameters(session, parameter_table(params, q0, qd0), clock is not None)
    table = fixed_start(session, table, t_ref, float(aligned["t_s"].min()))
    if not any(p.free for p in table):
        raise StageError(f"{session.toml_path}: key 'fit.free': no free parameter left to fit")
    with ThreadPoolExecutor(N_THREADS) as pool:
        problem, res, counts = _solve(Problem(params, table, motion, data, clock, pool, offset_prior(aligned, data, t_ref),
                                               lag_prior(session, data)))
        log_noise = platform_log if clock is not None else None
        res, std, corr, std_summary = _other_basins(problem, res, log_noise, counts)
    n = len(problem.free)
    fitted = [replace(p, value=float(v)) for p, v in zip(problem.free, res.x)]
    table = [next((f for f in fitted if f.name == p.name), p) for p in table]
    sim = problem.predict(res.x)
    k = n + problem.offset_angles.size
    offsets = {ANGLES[i]: {"value": float(v), "std": float(e), "prior_std": float(prior)}
               for i, v, e, prior in zip(problem.offset_angles, res.x[n:k], std[n:k], problem.offset_prior)}
    lags = {ANGLES[i]: {"value_s": float(v), "std_s": float(e), "prior_std_s": float(prior)}
            for i, v, e, prior in zip(problem.lag_angles, res.x[k:], std[k:], problem.lag_prior)}
    info = {"cost": float(res.cost), **{k: int(v) for k, v in counts.items()}, "status": int(res.status),
            "message": str(res.message), "loss": "soft_l1", "f_scale": F_SCALE, "n_samples": int(problem.mask.sum()),
            "window_s": [t_ref, t_ref + float(data.t[-1])], "excitation": source,
            "excitation_smoothing": smoothing, "std_method": std_summary.pop("method"), "std_detail": std_summary,
            "alignment_offset_s": aligned_offset, "measurement_offsets": offsets, "measurement_lags": lags,
            "wall_s": time.perf_counter() - started}
    log.info("fit: %d free parameters, cost %.4g, %d simulations, %.2f s", len(fitted), res.cost,
             info["n_simulations"], info["wall_s"])
    return _result(table, dict(zip([p.name for p in fitted], std[:n])), corr[:n, :n],
                   FitData(data.t + t_ref, data.y, data.w), sim, info)


def _solve(problem: Problem):
    """Bounded robust least squares, coarse pass first when the window is long.

    Returns the problem, the final least_squares result and the evaluation counts of both passes.
    """
    with progress(desc="fit", unit="iteration") as bar:
        return _solve_passes(problem, bar)


def _counted(jacobian, bar):
    """The Jacobian, ticking the progress bar once per optimizer iteration."""
    def jac(x):
        bar.update()
        return jacobian(x)
    return jac


def _solve_passes(problem: Problem, bar):
    x, d = problem.x0, problem.data
    counts = {"nfev": 0, "njev": 0, "n_simulations": 0}
    if d.t[-1] - d.t[0] > 2 * COARSE_WINDOW_S:
        short = d.t <= d.t[0] + COARSE_WINDOW_S
        coarse = Problem(problem.params, problem.table, problem.motion, FitData(d.t[short], d.y[short], d.w[short]),
                          problem.clock, problem.pool, problem.prior_deg, problem.lag_prior_all)
        first = _robust_solve(coarse, x, _counted(coarse.jacobian, bar), COARSE_FTOL)
        x = first.x
        counts = {"nfev": first.nfev, "njev": first.njev or 0, "n_simulations": coarse.n_simulations}
    res = _robust_solve(problem, x, _counted(problem.jacobian, bar), FTOL)
    counts = {"nfev": counts["nfev"] + res.nfev, "njev": counts["njev"] + (res.njev or 0),
              "n_simulations": counts["n_simulations"] + problem.n_simulations}
    return problem, res, counts


def _robust_solve(problem: Problem, x0: np.ndarray, jac, ftol: float):
    """The fit's one solver call: bounded trf with the soft_l1 loss from x0 (clipped into the bounds)."""
    lower, upper = problem.bounds
    return least_squares(problem.residuals, np.clip(x0, lower, upper), jac=jac, bounds=(lower, upper), method="trf",
                         loss="soft_l1", f_scale=F_SCALE, x_scale=problem.x_scale, ftol=ftol)


def _restart(problem: Problem, x0: np.ndarray, counts: dict, ftol: float):
    """One full-window solve from x0; its evaluations added to counts."""
    before = problem.n_simulations
    res = _robust_solve(problem, x0, problem.jacobian, ftol)
    counts["nfev"] += res.nfev
    counts["njev"] += res.njev or 0
    counts["n_simulations"] += problem.n_simulations - before
    return res


def _other_basins(problem: Problem, res, platform_log: PlatformLog | None, counts: dict):
    """Look for other minima; keep the first unless one is clearly lower; widen the std by their spread.

    A long, weakly damped record can leave the damping in a flat valley with more than one
    minimum (the sea5 sample: three within 3.3 of a cost of 1011, up to 2.5 std apart in ψ1's
    damping), and which one the solver reaches is decided by tiny input differences. So the
    solver restarts from the solution +- RESTART_STD std along the covariance's longest axis
    (in x_scale units). c2, the mean squared std_ratio_to_white, turns a cost difference of
    coloured residuals into a log-likelihood one. The first minimum, the one the descent from
    the session's values reaches, stays the answer unless a restart's cost is lower by more
    than SIGNIFICANT_COST * c2 (a likelihood ratio of e^2): minima the data cannot tell apart
    are decided by the engineer's nominal values, as a prior would. On the sea5 seeds, whose
    sessions start at the truth, the lowest cost moved theta1's damping from z 2.2 to 3.5 and
    k_l's z rms from 0.75 to 1.44 (docs/fit.md). The distinct other minima widen the
    covariance by their spread (fit_residuals.minima_spread). Returns the result, std (n,),
    correlation (n, n) and the std summary, with the restarts under "minima".
    """
    std, corr, summary = _uncertainty(problem, res, platform_log)
    scaled = corr * np.outer(std / problem.x_scale, std / problem.x_scale)
    eigval, eigvec = np.linalg.eigh(scaled)
    axis = problem.x_scale * eigvec[:, -1] * np.sqrt(max(eigval[-1], 0.0)) * RESTART_STD
    # the restarts stop early (COARSE_FTOL): only a clearly better one is used as a value, polished first
    found = [res] + [_restart(problem, res.x + sign * axis, counts, COARSE_FTOL) for sign in (1.0, -1.0)]
    c2 = float(np.mean(np.square(summary["std_ratio_to_white"])))
    best = int(np.argmin([r.cost for r in found]))
    if res.cost - found[best].cost > SIGNIFICANT_COST * c2:
        log.info("fit: a restart found a clearly lower cost (%.6g, was %.6g)", found[best].cost, res.cost)
        res = found[best] = _restart(problem, found[best].x, counts, FTOL)
        std, corr, summary = _uncertainty(problem, res, platform_log)
    minima = [res]
    for other in sorted(found, key=lambda r: r.cost):
        if all(np.any(np.abs(other.x - m.x) > SAME_BASIN_STD * std) for m in minima):
            minima.append(other)
    spread, weights = minima_spread(np.array([m.x - res.x for m in minima]),
                                    np.array([m.cost - res.cost for m in minima]), c2)
    cov = corr * np.outer(std, std) + spread
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(cov / np.outer(std, std))
    summary["minima"] = {"restarts": len(found) - 1, "costs": [float(m.cost) for m in minima],
                         "weights": weights.tolist(), "significant_cost": SIGNIFICANT_COST * c2}
    return res, std, corr, summary


def _uncertainty(problem: Problem, res, platform_log: PlatformLog | None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Std (n,), correlation (n, n) and a summary of the free parameters' uncertainty.

    The data's share allows for coloured residuals (fit_residuals.coloured_covariance):
    the robust-scaled Jacobian and residuals (soft_l1: r sqrt(rho')) at the solution. With a
    platform log driving the model, the log's own noise is added (_input_covariance).
    """
    z = (res.fun / F_SCALE) ** 2
    fun = res.fun * (1.0 + z) ** -0.25
    cov, summary = coloured_covariance(res.jac, fun, problem.series, res.jac.shape[0] - res.jac.shape[1])
    summary["bandwidth_samples"] = {ANGLES[k]: v for k, v in summary["bandwidth_samples"].items() if k < 4}
    summary["std_ratio_to_white"] = summary["std_ratio_to_white"][:len(problem.free)]
    summary["method"] = "newey-west"
    if platform_log is not None:
        cov_input = _input_covariance(problem, res, platform_log)
        summary["input_std"] = np.sqrt(np.diag(cov_input))[:len(problem.free)].tolist()
        summary["input_draws"] = INPUT_DRAWS
        summary["method"] = f"newey-west + platform-log noise ({INPUT_DRAWS} bootstrap draws)"
        cov = cov + cov_input
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    return std, np.nan_to_num(corr), summary


def _input_covariance(problem: Problem, res, platform_log: PlatformLog) -> np.ndarray:
    """Covariance (n, n) of the free parameters from the platform log's noise: a linearised bootstrap.

    The model is driven by the denoised log, so the logger's noise becomes a random forcing
    that the residuals' covariance does not see (errors in the input, not the output). On
    the sea5 sample's true angles, re-noised logs moved theta1's damping by 0.030 N m s
    (its Newey-West std: 0.011) and k_l by 0.0007 (0.0002). Each draw adds fresh noise of
    each channel's estimated std to the log and denoises it as the fit does; the solution's
    shift is one Gauss-Newton step from it, dx = -(J'J)^-1 J' (r_draw - r), with J and the
    robust weights of the solution: one simulation per draw instead of a refit (on the sea5
    sample ten full refits gave 0.033 / 0.062 / 0.012 / 0.017 / 0.0006 for the damping and
    k_l against these 0.042 / 0.043 / 0.008 / 0.014 / 0.0007, within the draws' scatter of
    about 25 %, and cost 5 s more on a 60 s record). The draws' covariance is the input's share.
    """
    rng = np.random.default_rng(INPUT_SEED)
    offset, drift = problem.clock
    scale = (1.0 + (res.fun / F_SCALE) ** 2) ** -0.25  # soft_l1's sqrt(rho') at the solution
    step = -np.linalg.pinv(res.jac.T @ res.jac) @ res.jac.T  # (n, M)

    def shift(noisy: PlatformLog) -> np.ndarray:
        motion, _ = excitation_motion(noisy, offset, drift, problem.data.t[0], problem.data.t[-1])
        redraw = Problem(problem.params, problem.table, motion, problem.data, problem.clock, problem.pool,
                          problem.prior_deg, problem.lag_prior_all)
        return step @ ((redraw.residuals(res.x) - res.fun) * scale)

    # the draws in order from one generator (the same draws on any thread count), denoised and simulated
    # on the fit's threads
    draws = [renoised(platform_log, rng) for _ in range(INPUT_DRAWS)]
    return np.atleast_2d(np.cov(np.array(list(problem.pool.map(shift, draws))), rowvar=False))


def _result(table, std, corr, data: FitData, sim: np.ndarray, info: dict) -> FitResult:
    """Metrics, swing numbers and whiteness per measured angle, and the two output tables."""
    metrics, swing, white = {}, {}, {}
    for i, a in enumerate(ANGLES):
        ok = np.isfinite(data.y[:, i]) & np.isfinite(sim[:, i])
        if ok.sum() < 10:
            metrics[a] = swing[a] = white[a] = None
            continue
        metrics[a] = angle_metrics(data.y[ok, i], sim[ok, i])
        swing[a] = swing_metrics(data.t[ok], data.y[ok, i], sim[ok, i])
        white[a] = whiteness(data.y[ok, i] - sim[ok, i])
    simulation = pd.DataFrame({"t_s": data.t, **{f"{a}_deg": sim[:, i] for i, a in enumerate(ANGLES)}})
    residuals = pd.DataFrame({"t_s": data.t, **{f"{a}_residual_deg": data.y[:, i] - sim[:, i]
                                                 for i, a in enumerate(ANGLES)}})
    return FitResult(table, std, corr, metrics, swing, white, simulation, residuals, info)
