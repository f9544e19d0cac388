"""`python -m pipeline simulate`: the contract's output from a session written by someone else."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.__main__ import main


def test_simulate_writes_the_contract_csv(write_session, example_toml, tmp_path):
    text = example_toml.split("[[camera]]")[0] + "[simulation]\n" + example_toml.split("[simulation]\n")[1]
    text = text.replace("duration_s = 60.0", "duration_s = 3.0")
    out = tmp_path / "sim.csv"
    assert main(["simulate", str(write_session(text)), "--out", str(out)]) == 0
    sim = pd.read_csv(out)
    assert list(sim.columns) == ["t_s", "theta1_deg", "psi1_deg", "theta2_deg", "psi2_deg"]
    np.testing.assert_allclose(sim["t_s"], np.arange(101) * 0.03, atol=1e-9)
    np.testing.assert_allclose(sim.iloc[0, 1:], [10.0, 10.0, 10.0, 10.0])
    assert sim.iloc[:, 1:].abs().max().max() < 30.0 and sim.notna().all().all()


def test_simulate_with_platform_log_needs_the_key(write_session, example_toml, capsys):
    text = example_toml.replace('log = "platform.csv"\n', "")
    assert main(["simulate", str(write_session(text)), "--platform-log"]) == 2
    err = capsys.readouterr().err
    assert "--platform-log" in err and "Traceback" not in err
