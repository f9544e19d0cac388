"""Campaigns: many sessions through ``run_session`` in parallel, one table row per run.

Runs go to a process pool on this machine (``workers`` processes) or to a Dask
distributed cluster (``scheduler``: an address such as ``tcp://head:8786``, or
``"local"`` to start a ``LocalCluster`` of ``workers`` single-threaded processes here).
Each run writes its results to ``OUT/runs/<session name>/`` (never into the
session folder, so read-only campaign data is fine) and resumes there like ``run`` does.
A failed run becomes a row with status "failed" and its one-line error; the others go on.
The table (campaign.csv, campaign.html) is written atomically at the end; see
docs/campaigns.md.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import re
import tomllib
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from pipeline.campaign_table import failed_row, order_columns, run_row, write_table
from pipeline.errors import InputError

log = logging.getLogger(__name__)

# One thread per library in every worker: N workers on a 2-core machine must not each
# start a BLAS/OpenMP/numba/OpenCV pool of 2 threads. These are read when the libraries
# are first imported, so they go into the environment the worker processes start with.
# TQDM_DISABLE: the stages' progress bars would interleave; the campaign has its own bar.
WORKER_ENV = {
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1", "OPENCV_FOR_THREADS_NUM": "1", "TQDM_DISABLE": "1",
}

Runner = Callable[[Path, Path], dict]


def run_campaign(sessions: list[Path], out: Path, workers: int = 2, scheduler: str | None = None,
                 runner: Runner | None = None) -> pd.DataFrame:
    """Run every session and write OUT/campaign.csv and OUT/campaign.html; returns the table.

    sessions: session folders (runs of the same name get suffixes -2, -3, ...).
    workers: pool size (and the LocalCluster size with ``scheduler="local"``).
    scheduler: None for a local process pool, "local" for a Dask LocalCluster, or a
    Dask scheduler address. runner(session, results_dir) -> summary defaults to
    ``pipeline.commands.run_session``; it must be importable by the workers (pickled by name).
    Rows are in the order of ``sessions``, whatever order the runs finish in.
    """
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    sessions = [Path(s) for s in sessions]
    out = Path(out)
    jobs = list(zip(sessions, run_folders(sessions, out)))
    with worker_environment():
        if scheduler is None:
            rows = _run_in_pool(jobs, workers, runner)
        else:
            rows = _run_on_dask(jobs, workers, scheduler, runner)
    table = order_columns(pd.DataFrame([rows[i] for i in range(len(jobs))]))
    write_table(table, out)
    return table


def run_folders(sessions: list[Path], out: Path) -> list[Path]:
    """OUT/runs/<run name>, made unique in input order (two sessions may share a name)."""
    seen: dict[str, int] = {}
    folders = []
    for s in sessions:
        name = run_name(s)
        seen[name] = seen.get(name, 0) + 1
        folders.append(out / "runs" / (name if seen[name] == 1 else f"{name}-{seen[name]}"))
    return folders


def run_name(session: Path) -> str:
    """[session] name from session.toml (sample folders are all called "session"), else the
    folder name; made safe as a folder name. The session is validated later, in its worker."""
    name = None
    try:
        text = (Path(session) / "session.toml").read_text(encoding="utf-8-sig")
        name = tomllib.loads(text).get("session", {}).get("name")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, AttributeError):
        pass  # the run reports the problem in its row
    if not isinstance(name, str) or not name.strip():
        name = Path(session).resolve().name
    return re.sub(r"[^\w.-]+", "_", name.strip())


@contextlib.contextmanager
def worker_environment() -> Iterator[None]:
    """Set WORKER_ENV in os.environ while workers start (they inherit it), then restore."""
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_one(session: Path, results: Path, runner: Runner | None = None) -> dict:
    """One run in a worker: its table row; every failure becomes a "failed" row, never raises.

    KeyboardInterrupt is not caught: a stopped campaign stops (finished stages are kept).
    """
    _configure_worker_logging()
    if runner is None:
        from pipeline.commands import run_session as runner
    try:
        summary = runner(session, results)
    except InputError as exc:
        return failed_row(session, results, str(exc))
    except Exception as exc:  # a bug in a stage must not take the campaign down with it
        log.exception("run of %s failed", session)
        return failed_row(session, results, f"internal error: {type(exc).__name__}: {exc}")
    return run_row(session, results, summary)


def _configure_worker_logging() -> None:
    """INFO from the project's loggers reaches each run's pipeline.log (root stays quiet)."""
    for name in ("pipeline", "calibration"):
        logger = logging.getLogger(name)
        if logger.level == logging.NOTSET or logger.level > logging.INFO:
            logger.setLevel(logging.INFO)


def _run_in_pool(jobs: list[tuple[Path, Path]], workers: int, runner: Runner | None) -> dict[int, dict]:
    """The runs on a spawn-started process pool (fork would copy already-started thread pools)."""
    context = multiprocessing.get_context("spawn")
    rows: dict[int, dict] = {}
    with ProcessPoolExecutor(max_workers=min(workers, max(len(jobs), 1)), mp_context=context) as pool:
        futures = {pool.submit(run_one, s, r, runner): i for i, (s, r) in enumerate(jobs)}
        try:
            for future in _progress(as_completed(futures), len(jobs)):
                rows[futures[future]] = _collect(future, *jobs[futures[future]])
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return rows


def _run_on_dask(jobs: list[tuple[Path, Path]], workers: int, scheduler: str, runner: Runner | None) -> dict[int, dict]:
    """The runs as tasks of a Dask distributed cluster (a LocalCluster for "local")."""
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'dask[distributed]'") from None
    with contextlib.ExitStack() as stack:
        if scheduler == "local":
            cluster = stack.enter_context(LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                                                       dashboard_address=None, silence_logs=logging.WARNING))
            client = stack.enter_context(Client(cluster))
        else:
            client = stack.enter_context(_connect(Client, scheduler))
        log.info("campaign on Dask cluster %s (%d workers)", client.scheduler.address,
                 len(client.scheduler_info().get("workers", {})))
        futures = [client.submit(run_one, s, r, runner, pure=False, key=f"run-{i}-{r.name}")
                   for i, (s, r) in enumerate(jobs)]
        index = {f.key: i for i, f in enumerate(futures)}
        rows = {}
        for future in _progress(dask_completed(futures), len(jobs)):
            i = index[future.key]
            rows[i] = _collect(future, *jobs[i])
    return rows


def _connect(client_class, address: str):
    """A Client on ``address``; an unreachable scheduler is a one-line input error."""
    try:
        return client_class(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect ({exc})") from None


def _collect(future, session: Path, results: Path) -> dict:
    """A finished future's row; a worker that died (killed, out of memory) gives a failed row."""
    try:
        row = future.result()
    except Exception as exc:  # run_one never raises: this is the worker process itself failing
        row = failed_row(session, results, f"worker failed: {type(exc).__name__}: {exc}")
    if row["status"] == "ok":
        log.info("run %s: ok (%s)", row["name"], results)
    else:
        log.warning("run %s failed: %s", row["name"], row["error"])
    return row


def _progress(iterable, total: int):
    return tqdm(iterable, total=total, desc="campaign", unit="run", disable=None)
