"""The command line of the ensemble diagnostics: the seed folders of bench_honesty.py runs."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path


def seed_folders(description: str) -> list[Path]:
    """The seed_* folders (sorted) of the bench_honesty.py --out folders named on the command line;
    logging set to errors only (the reconstructions' warnings are the runs' own, seen there)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("folders", type=Path, nargs="+", help="bench_honesty.py --out folders")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    return sorted(s for folder in args.folders for s in folder.glob("seed_*"))
