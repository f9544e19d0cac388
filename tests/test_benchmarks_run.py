"""The benchmarks still run (on tiny inputs): the figures of docs/benchmarks.md come from them.

That they finish and print their result line is checked here, and where a benchmark states
its truth (the fits' k_l) that it still finds it; their speed figures are measured on a quiet
machine, never in tests.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNS = {
    "bench_fit.py": (["--duration", "5"], "speed-up"),
    "bench_fit.py --log": (["--duration", "5", "--log"], "log-driven fit"),
    "bench_model.py": (["--repeat", "1"], "ratio baseline / simulate"),
    "bench_reconstruct.py": (["--duration", "3"], "RMSE"),
    "bench_render.py": (["--frames", "2"], "frames/s"),
    "bench_tracking.py": (["--frames", "12", "--repeats", "1"], "ratio"),
}


@pytest.mark.parametrize("name", list(RUNS))
def test_benchmark_runs(name):
    args, expected = RUNS[name]
    script = ROOT / "benchmarks" / name.split()[0]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}  # as docs/benchmarks.md runs them
    done = subprocess.run([sys.executable, str(script), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env=env)
    output = done.stdout + done.stderr
    assert done.returncode == 0, output[-2000:]
    assert expected in output, output[-2000:]
    for found in re.findall(r"k_l (\d\.\d+) \(truth 0\.5\)", output):  # a fit that still converges
        assert abs(float(found) - 0.5) < 0.025, output[-2000:]
