"""Command line: parse the arguments, set up logging, dispatch. Nothing else lives here.

Exit codes (docs/cli.md): 0 done, 1 internal error (a bug: the traceback goes to the log
file), 2 bad usage or input, 3 session.toml problem, 4 unusable data file, 5 a stage
could not produce a result, 6 some runs of a batch failed, 7 a run done but a non-essential
stage failed (its output missing), 130 interrupted.
"""

from __future__ import annotations

import argparse
import functools
import logging
import sys
import traceback
from pathlib import Path

from pipeline.errors import InputError

log = logging.getLogger("pipeline")

STAGE_COMMANDS = {"calibrate": "calibrate", "track": "track", "refine": "refine", "align": "align", "reconstruct": "reconstruct",
                  "fit": "fit", "error-budget": "error_budget", "recording": "recording"}


def _parser() -> argparse.ArgumentParser:
    from pipeline.stages import STAGE_NAMES

    p = argparse.ArgumentParser(prog="python -m pipeline", description="Crane-rig measurement pipeline.")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    # -v after the command too ("run with -v", as the error messages say): SUPPRESS keeps the top-level one
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="debug logging")
    sub = p.add_subparsers(dest="command", required=True)
    command_parser = functools.partial(sub.add_parser, parents=[verbose])
    run = command_parser("run", help="run every stage on a session (re-runs only what changed)")
    run.add_argument("session", type=Path)
    run.add_argument("--out", type=Path, help="results folder (default SESSION/results)")
    run.add_argument("--from", dest="from_stage", choices=STAGE_NAMES, help="force this stage and the ones after it")
    for command in STAGE_COMMANDS:
        sp = command_parser(command, help=f"run the {command} stage alone (earlier stages only if out of date)")
        sp.add_argument("session", type=Path)
        sp.add_argument("--out", type=Path)
    for command in ("report", "view"):
        sp = command_parser(command, help=f"{command} a results folder (or a session's default one)")
        sp.add_argument("results", type=Path)
    sim = command_parser("simulate", help="integrate the model from [simulation]")
    sim.add_argument("session", type=Path)
    sim.add_argument("--out", type=Path, help="CSV file (default SESSION/results/simulation.csv)")
    sim.add_argument("--platform-log", action="store_true", help="drive the model with the platform log")
    st = command_parser("studies", help="re-run the paper's simulation studies (Figs. 5-9)")
    st.add_argument("--out", type=Path, default=Path("studies"))
    sy = command_parser("synth", help="write a synthetic session from a scenario file")
    sy.add_argument("scenario", type=Path)
    sy.add_argument("out", type=Path)
    b = command_parser("batch", help="process a campaign of sessions")
    b.add_argument("sessions", type=Path, nargs="+")
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--scheduler", help="Dask distributed scheduler address (default: local processes)")
    b.add_argument("--out", type=Path, default=Path("campaign"), help="campaign table folder")
    return p


def _setup_logging(verbose: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    for noisy in ("numba", "matplotlib", "PIL"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def _dispatch(args) -> int:
    from pipeline import commands

    if args.command == "run":
        return commands.run(args.session, args.out, from_stage=args.from_stage)
    if args.command in STAGE_COMMANDS:
        return commands.run(args.session, args.out, only=STAGE_COMMANDS[args.command])
    if args.command == "report":
        return commands.report(args.results)
    if args.command == "view":
        return commands.view(args.results)
    if args.command == "simulate":
        return commands.simulate(args.session, args.out, args.platform_log)
    if args.command == "studies":
        return commands.studies(args.out)
    if args.command == "synth":
        return commands.synth(args.scenario, args.out)
    return commands.batch(args.sessions, args.workers, args.scheduler, args.out)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _setup_logging(args.verbose)
    try:
        return _dispatch(args)
    except InputError as exc:
        log.error("%s", exc)
        return exc.exit_code
    except KeyboardInterrupt:
        log.error("interrupted: finished stages are kept, the next run resumes where this one stopped")
        return 130
    except Exception as exc:  # a bug, not bad input: one line here, the traceback in the log file
        log.debug("%s", traceback.format_exc())
        log.error("internal error: %s: %s (run with -v for the traceback)", type(exc).__name__, exc)
        return 1


if __name__ == "__main__":
    sys.exit(main())
