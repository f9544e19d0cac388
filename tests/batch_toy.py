"""A toy stage graph for the campaign tests, importable by pool and Dask worker processes.

``toy_run_session`` replaces the stage graph in the worker by two fast stages that write a
contract-shaped fit.json and error_budget.json computed from the session's K_l (so each
run's row is predictable), then calls the real ``pipeline.commands.run_session``. A session
whose notes say "crash" makes the fit stage raise a RuntimeError (a bug, not bad input).
"""

from __future__ import annotations

from pathlib import Path

from pipeline import commands, stages
from pipeline.io_utils import write_json_atomic
from pipeline.session import ANGLES


def expected_reduction(k_l: float) -> float:
    """The toy's swing reduction (%) for a given K_l: monotone, like the paper's Fig. 7."""
    return round(100.0 * k_l / (k_l + 0.25), 6)


def _fit(ctx) -> None:
    if "crash" in ctx.session.notes:
        raise RuntimeError("toy fit diverged")
    k_l = ctx.session.antiswing.k_l
    write_json_atomic(ctx.out / "fit.json", {
        "parameters": {"antiswing.k_l": {"value": k_l * 0.97, "std": 0.01, "bounds": [0, 2], "free": True},
                       "rig.main_cable_m": {"value": 1.0, "std": None, "bounds": None, "free": False}},
        "metrics": {a: {"rmse_deg": 0.2 + 0.1 * i, "fit_percent": 90.0 - i, "max_abs_deg": 1.0}
                    for i, a in enumerate(ANGLES)},
        "swing_reduction_percent": {"theta1": expected_reduction(k_l)},
        "settling_time_s": {"measured": {"theta1": 20.0 - 10 * k_l}, "simulated": {"theta1": 19.0 - 10 * k_l}},
    })


def _budget(ctx) -> None:
    write_json_atomic(ctx.out / "error_budget.json",
                      {"angles": {a: {"total_deg": 0.05 * (i + 1), "sources": {}} for i, a in enumerate(ANGLES)}})


TOY_STAGES = (
    stages.Stage("fit", _fit, lambda s: ["fit.json"], lambda s: [], (), ("antiswing", "session"),
                 ("pipeline/stages.py",)),
    stages.Stage("error_budget", _budget, lambda s: ["error_budget.json"], lambda s: [], ("fit",), (),
                 ("pipeline/stages.py",)),
)


def toy_run_session(session_path: Path, out: Path) -> dict:
    """``run_session`` on the toy graph (installed in this process only)."""
    stages.STAGES = TOY_STAGES
    return commands.run_session(session_path, out)


def env_probe_run_session(session_path: Path, out: Path) -> dict:
    """Record the worker's thread settings in OUT/env.json instead of running stages."""
    import os

    import numba

    from pipeline.batch import WORKER_ENV

    seen = {k: os.environ.get(k) for k in WORKER_ENV}
    seen["numba_threads"] = numba.config.NUMBA_NUM_THREADS
    write_json_atomic(Path(out) / "env.json", seen)
    return {"stages": [], "warnings": []}
