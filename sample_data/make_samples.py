"""Regenerate the shipped sample sessions from their scenario files.

    /work/venv/bin/python sample_data/make_samples.py [NAME ...]

Each sample_data/<name>/scenario.toml is rendered into sample_data/<name>/session/
(replacing an earlier generated session). Deterministic: the same scenario and code
give the same bytes.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from pipeline.synth import synthesize  # noqa: E402

log = logging.getLogger("make_samples")


def main(names: list[str]) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    scenarios = sorted(HERE.glob("*/scenario.toml"))
    for scenario in scenarios:
        if names and scenario.parent.name not in names:
            continue
        log.info("generating %s", scenario.parent.name)
        synthesize(scenario, scenario.parent / "session")


if __name__ == "__main__":
    main(sys.argv[1:])
