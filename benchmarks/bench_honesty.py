"""Honesty of the reported angle std and the error budget, over many synthetic sessions.

    python benchmarks/bench_honesty.py [--scenario sample_data/free_swing/scenario.toml] [--seeds 8]
        [--first-seed 100] [--duration 12] [--out DIR] [--jobs 1] [--vary-setup]

One session cannot tell whether the reported uncertainty is honest: its calibration error
is one random draw. So the scenario is rendered with N seeds (`python -m pipeline synth`),
each run through the pipeline (`python -m pipeline run`) and scored against its truth by
benchmarks/score_truth.py. Per angle the summary gives the spread of std/RMSE over seeds,
the pooled share of frames within 2 std, the budget/RMSE ratio, and the ensemble ratio
z = sqrt(mean RMSE^2) / sqrt(mean std^2) (about 1 for an honest std); plus the fit's
damping z-scores and the alignment errors in their std when present. DIR keeps every
session, its results, the logs, scores.json and summary.json; run again into the same DIR
(after a pipeline change), a seed whose scenario is unchanged keeps its session and the
pipeline re-runs only the stages whose inputs changed.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from pipeline.synth.toml_out import dumps  # noqa: E402
from score_truth import ANGLES, score  # noqa: E402

log = logging.getLogger("bench_honesty")
SETUP_CAMERA_M, SETUP_AIM_M, SETUP_BOARD_M = 0.15, 0.03, 0.03  # --vary-setup draws (std per axis)


def seed_scenario(src: Path, seed: int, duration: float, dest: Path, vary_setup: bool = False) -> Path:
    """Write a copy of scenario src with [synth] seed and both durations replaced; returns its path.

    vary_setup: also move every camera (position by SETUP_CAMERA_M, aim by SETUP_AIM_M per
    axis, Gaussian) and the world board (in its plane, SETUP_BOARD_M) by draws of the seed.
    Without it every seed shares one world-board view, and so its corner detector's
    systematic error and the pose bias that follows (docs/benchmarks.md): the seeds then
    sample the noise only, not the calibration error.
    """
    raw = tomllib.loads(src.read_text())
    raw["synth"]["seed"] = seed
    raw["synth"]["duration_s"] = duration
    raw["simulation"]["duration_s"] = duration
    if vary_setup:
        rng = np.random.default_rng([seed, 7])
        for cam in raw["synth"]["camera"]:
            cam["position_m"] = (np.asarray(cam["position_m"]) + rng.normal(0.0, SETUP_CAMERA_M, 3)).round(4).tolist()
            cam["look_at_m"] = (np.asarray(cam["look_at_m"]) + rng.normal(0.0, SETUP_AIM_M, 3)).round(4).tolist()
        board = raw["synth"]["world_board"]
        shift = rng.normal(0.0, SETUP_BOARD_M, 2)
        board["origin_m"] = (np.asarray(board["origin_m"]) + shift[0] * np.asarray(board["x_axis"])
                             + shift[1] * np.asarray(board["y_axis"])).round(4).tolist()
    dest.mkdir(parents=True, exist_ok=True)
    path = dest / "scenario.toml"
    path.write_text(dumps(raw, header=f"{src} with seed {seed}, duration {duration} s (bench_honesty)"))
    return path


def _pipeline(args: list, logfile: Path) -> None:
    """Run `python -m pipeline ARGS` in the project folder, output to logfile; raises on failure."""
    with logfile.open("w") as fh:
        rc = subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)], cwd=ROOT, stdout=fh,
                            stderr=subprocess.STDOUT).returncode
    if rc:
        tail = logfile.read_text().strip().splitlines()[-5:]
        raise RuntimeError(f"pipeline {args[0]} exited {rc}: " + " | ".join(tail))


def run_seed(scenario: Path, seed: int, duration: float, out: Path, vary_setup: bool = False) -> dict:
    """Synthesize, run and score one seed; returns {seed, seconds, scores} or {seed, seconds, error}."""
    folder = out / f"seed_{seed}"
    started = time.perf_counter()
    try:
        previous = (folder / "scenario.toml").read_text() if (folder / "scenario.toml").exists() else None
        path = seed_scenario(scenario, seed, duration, folder, vary_setup)
        if previous != path.read_text() or not (folder / "session" / "session.toml").exists():
            _pipeline(["synth", path, folder / "session"], folder / "synth.log")  # else: the same session, kept
        _pipeline(["run", folder / "session", "--out", folder / "results"], folder / "run.log")
        result = {"seed": seed, "scores": score(folder / "session", folder / "results")}
    except Exception as exc:  # a failed seed is reported, the others still count
        result = {"seed": seed, "error": f"{type(exc).__name__}: {exc}"}
    result["seconds"] = time.perf_counter() - started
    return result


def angle_summary(scores: list) -> dict:
    """Per angle: median and 10-90 % of std_ratio, share in [0.5, 2], pooled within_2std, budget and z stats."""
    out = {}
    for a in ANGLES:
        s = [sc["angles"][a] for sc in scores]
        ratio = np.array([v["std_ratio"] for v in s])
        rmse, std = np.array([v["rmse_deg"] for v in s]), np.array([v["std_deg"] for v in s])
        frames = np.array([v["estimated"] for v in s])
        budget = np.array([v.get("budget_ratio", np.nan) for v in s])
        out[a] = {"rmse_median_deg": float(np.median(rmse)), "std_ratio_median": float(np.median(ratio)),
                  "std_ratio_p10": float(np.percentile(ratio, 10)), "std_ratio_p90": float(np.percentile(ratio, 90)),
                  "std_ratio_ok": float(np.mean((ratio >= 0.5) & (ratio <= 2))),
                  "within_2std_pooled": float(np.sum(frames * [v["within_2std"] for v in s]) / np.sum(frames)),
                  "budget_ratio_median": float(np.nanmedian(budget)) if np.isfinite(budget).any() else float("nan"),
                  "budget_ratio_ok": float(np.mean((budget >= 1 / 1.5) & (budget <= 1.5))),
                  "z_ensemble": float(np.sqrt(np.mean(rmse ** 2)) / np.sqrt(np.mean(std ** 2)))}
    return out


def z_summary(scores: list) -> dict:
    """Per fit parameter and alignment quantity: the per-seed z-scores, their rms and median |z|."""
    zs: dict = {}
    for sc in scores:
        for name, p in sc.get("fit", {}).items():
            zs.setdefault(name, []).append(p["z"])
        if "alignment" in sc:
            al = sc["alignment"]
            zs.setdefault("align.offset", []).append(al["offset_error_ms"] / al["offset_std_ms"])
            zs.setdefault("align.drift", []).append(al["drift_error_ppm"] / al["drift_std_ppm"])
    return {k: {"z": v, "rms_z": float(np.sqrt(np.mean(np.square(v)))), "median_abs_z": float(np.median(np.abs(v)))}
            for k, v in zs.items()}


def table(summary: dict) -> str:
    """The summary as a text table."""
    lines = [f"{'angle':7s} {'rmse med':>9s} {'std/rmse med':>12s} {'p10-p90':>11s} {'in[.5,2]':>8s} "
             f"{'within2std':>10s} {'budget med':>10s} {'in[/1.5,1.5]':>12s} {'z ens':>6s}"]
    for a, v in summary["angles"].items():
        lines.append(f"{a:7s} {v['rmse_median_deg']:9.4f} {v['std_ratio_median']:12.2f} "
                     f"{v['std_ratio_p10']:5.2f}-{v['std_ratio_p90']:<5.2f} {v['std_ratio_ok']:8.2f} "
                     f"{v['within_2std_pooled']:10.3f} {v['budget_ratio_median']:10.2f} {v['budget_ratio_ok']:12.2f} "
                     f"{v['z_ensemble']:6.2f}")
    for name, v in summary["z"].items():
        lines.append(f"{name:36s} rms z {v['rms_z']:5.2f}  median |z| {v['median_abs_z']:5.2f}  "
                     f"z per seed " + " ".join(f"{z:+.2f}" for z in v["z"]))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "sample_data/free_swing/scenario.toml")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--duration", type=float, default=12.0, help="overrides [synth] and [simulation] duration_s")
    ap.add_argument("--out", type=Path, help="kept output folder (default a new temp folder)")
    ap.add_argument("--jobs", type=int, default=1, help="seeds run at once")
    ap.add_argument("--vary-setup", action="store_true", help="move the cameras and the world board per seed")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    out = (args.out or Path(tempfile.mkdtemp(prefix="bench_honesty_"))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    scenario = args.scenario.resolve()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    log.info("%d seeds of %s (%.1f s) into %s, %d at once", len(seeds), scenario, args.duration, out, args.jobs)
    started, runs = time.perf_counter(), []
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        futures = [pool.submit(run_seed, scenario, s, args.duration, out, args.vary_setup) for s in seeds]
        for k, fut in enumerate(futures, 1):
            runs.append(fut.result())
            r = runs[-1]
            log.info("seed %d (%d of %d): %s in %.0f s, %.0f s elapsed", r["seed"], k, len(seeds),
                     r.get("error", "ok"), r["seconds"], time.perf_counter() - started)
    (out / "scores.json").write_text(json.dumps(runs, indent=2))
    good = [r["scores"] for r in runs if "scores" in r]
    if not good:
        log.error("every seed failed")
        sys.exit(1)
    summary = {"scenario": str(scenario), "duration_s": args.duration, "seeds": seeds, "vary_setup": args.vary_setup,
               "failed": {r["seed"]: r["error"] for r in runs if "error" in r},
               "seconds_per_seed": float(np.mean([r["seconds"] for r in runs])),
               "angles": angle_summary(good), "z": z_summary(good)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"{len(good)} of {len(seeds)} seeds scored, {summary['seconds_per_seed']:.0f} s per seed; {out}")
    print(table(summary))


if __name__ == "__main__":
    main()
