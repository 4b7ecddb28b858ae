"""`fivebar demo` and `fivebar simulate`: the table is computed from the run, the files are written."""

from __future__ import annotations

import json

import numpy as np

from fivebar.ssp import cli, demo
from fivebar.ssp.run import run_scenario
from fivebar.ssp.scenario import Scenario


def test_demo_table_changes_when_a_parameter_changes(fmu_build):
    base = run_scenario(Scenario())
    # a 50 g payload the controller does not know about: the model mismatch shows in the tracking error
    heavy = run_scenario(Scenario(plant_overrides={"ee.m": 0.10}))
    t0, t1 = demo.format_table([base]), demo.format_table([heavy])
    assert t0 != t1
    assert heavy.metrics.peak_error > 3 * base.metrics.peak_error
    row = [line for line in t0.splitlines() if line.startswith("paper / ekf")][0]
    assert f"{base.metrics.peak_error * 1e3:.3f}" in row and f"{base.metrics.peak_tau:.3f}" in row


def test_demo_writes_table_plots_and_page(fmu_build, tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path), "--set", "plant.ee.m=0.06"]) == 0
    out = capsys.readouterr().out
    assert "paper / ekf / t_s traj" in out and "multimodel / ekf / w_d=0 traj" in out
    for name in ("workspace.png", "paths.png", "fig4_all_laws.png", "fig4_estimator_and_wd.png", "crossing.gif",
                 "index.html", "demo_table.txt"):
        assert (tmp_path / name).stat().st_size > 1000 or name == "demo_table.txt"
    page = (tmp_path / "index.html").read_text()
    assert "fig4_all_laws.png" in page and "paper / ekf" in page


def test_simulate_writes_csv_and_npz_with_units_and_applies_overrides(fmu_build, tmp_path, capsys):
    stem = tmp_path / "run"
    rc = cli.main(["simulate", "--json", "--out", str(stem), "--set", "plant.ee.m=0.08", "--t-end", "1.5"])
    res = json.loads(capsys.readouterr().out)
    from fivebar.plant import exit_codes
    assert rc == exit_codes.NOT_CROSSED and res["crossed"] is False  # 1.5 s does not reach the goal: run, judged
    data = np.load(stem.with_suffix(".npz"))
    units = dict(data["units"])
    assert units["plant.x"] == "m" and units["controller.tau1"] == "N.m"
    header = stem.with_suffix(".csv").read_text().splitlines()[0]
    assert header.startswith("time [s],") and "plant.x [m]" in header
    assert len(data["time"]) == 1500 and res["peak_tau"] > 0


def test_simulate_rejects_an_override_without_a_component():
    import pytest
    from fivebar.ssp.cli_args import parse_sets
    with pytest.raises(KeyError, match="prefix"):
        parse_sets(["ctrl.Kp=3"])
