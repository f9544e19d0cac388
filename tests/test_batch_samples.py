"""The campaign of issue 7 on the real stages: the shipped samples plus a synthetic run,
processed by ``batch`` with 2 workers and on a local Dask cluster, give the same table as
the runs one by one.

The shipped samples run at full length (a shortened sea5 is too short to align on: the
stage rightly refuses), plus a DURATION_S synthetic free swing. The three sessions run
three times (about 8 minutes on 2 cores), so the test is opt-in: PIPELINE_CAMPAIGN_TEST=1.
scripts/campaign_samples.sh runs the same campaign from the command line.
"""

from __future__ import annotations

import os
import re

import pandas as pd
import pytest
from conftest import REPO

from pipeline import batch
from pipeline.campaign_table import order_columns, run_specific

for _module in ("pipeline.track", "pipeline.align", "pipeline.reconstruct", "pipeline.fit", "pipeline.error_budget"):
    pytest.importorskip(_module, reason=f"needs {_module}")

SAMPLES = ("free_swing", "sea5_antiswing")
DURATION_S = 4.0
pytestmark = pytest.mark.skipif(os.environ.get("PIPELINE_CAMPAIGN_TEST") != "1",
                                reason="slow (minutes): set PIPELINE_CAMPAIGN_TEST=1")


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """The shipped samples (read only: batch writes into its own folder) and one synthetic session."""
    from pipeline.synth import synthesize

    missing = [s for s in SAMPLES if not (REPO / "sample_data" / s / "session" / "session.toml").exists()]
    if missing:
        pytest.skip(f"needs sample_data/{', '.join(missing)}")
    root = tmp_path_factory.mktemp("campaign")
    folders = [REPO / "sample_data" / s / "session" for s in SAMPLES]
    scenario = (REPO / "sample_data" / "free_swing" / "scenario.toml").read_text()
    scenario = re.sub(r"(?m)^seed = \d+", "seed = 101", scenario)
    scenario = re.sub(r"(?m)^duration_s = [\d.]+", f"duration_s = {DURATION_S}", scenario)  # [simulation], [synth]
    scenario = scenario.replace('name = "free_swing"', 'name = "synthetic_free_swing"', 1)
    (root / "synthetic.toml").write_text(scenario)
    folders.append(synthesize(root / "synthetic.toml", root / "synthetic_free_swing"))
    return folders


def _comparable(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=run_specific(table.columns)).reset_index(drop=True)


def _assert_same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Equal tables, numbers to 1e-4 relative: worker processes may sum in another order
    (BLAS, thread pools), which moves an optimum within its tolerance, far inside its std."""
    pd.testing.assert_frame_equal(_comparable(a), _comparable(b), check_exact=False, rtol=1e-4, atol=1e-9)


def test_campaign_pool_dask_and_one_by_one_agree(sessions, tmp_path):
    pool = batch.run_campaign(sessions, tmp_path / "pool", workers=2)
    assert list(pool["status"]) == ["ok"] * len(sessions), pool["error"].tolist()
    assert pool["fit_percent.theta1"].notna().all() and pool["image_error_deg.theta1"].notna().all()
    assert [c for c in pool.columns if "swing_reduction" in c], "fit.json's swing reduction reached the table"
    assert (tmp_path / "pool" / "campaign.html").stat().st_size > 10_000, "figures embedded"
    dask = batch.run_campaign(sessions, tmp_path / "dask", workers=2, scheduler="local")
    _assert_same(dask, pool)
    folders = batch.run_folders(sessions, tmp_path / "serial")
    serial = order_columns(pd.DataFrame([batch.run_one(s, r) for s, r in zip(sessions, folders)]))
    _assert_same(serial, pool)
