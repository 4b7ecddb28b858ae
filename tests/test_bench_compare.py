"""`fivebar bench`'s side-by-side sections (ssp.bench_compare): the statistics, the C closed-loop driver, the
pythonfmu3 baseline and the table. Smoke tests only: no timing asserts (speed belongs to the benchmark)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ssp import bench_compare as bc


def test_paired_ratio_is_the_median_of_per_pair_ratios_not_the_ratio_of_medians():
    num = [10.0, 10.0, 1000.0]
    den = [1.0, 2.0, 10.0]  # per pair: 10, 5, 100
    r = bc.paired_ratio(num, den)
    assert r["median"] == 10.0 and r["n"] == 3
    assert r["median"] != np.median(num) / np.median(den)
    s = bc.stats([1e-6, 2e-6, 3e-6], 1e6)
    assert s["median"] == pytest.approx(2.0) and s["p10"] < s["median"] < s["p90"]


def test_table_has_the_issue_columns_and_one_line_per_row():
    rows = [bc.row("a", "1 us", met=True), bc.row("bb", "2 us", "3 us", "1.5x", ">= 10x", False)]
    text = bc.format_table(rows)
    lines = text.splitlines()
    assert lines[0].split(" | ") [:6] == ["figure", "ours", "alternative", "ratio", "target", "met?"]
    assert len(lines) == 2 + len(rows)
    assert lines[2].endswith("yes") and lines[3].endswith("NO")


def test_c_driver_reproduces_the_fmpy_master_bit_for_bit(fmu_build, tmp_path):
    from ssp.master import CoSimulation
    from ssp.scenario import Scenario

    driver = fmu_build.bench_driver.parent / "cosim_driver" if fmu_build.bench_driver else None
    if driver is None or not driver.is_file():
        pytest.skip("cosim_driver is not built on this platform")
    sc = Scenario()
    with CoSimulation(parameters=sc.parameters(), master=sc.master) as sim:
        res = sim.run(1.0, sc.step)
        fin = bc._final_pose(sim, res)
    out = bc.CDriver(driver, fmu_build, sc, tmp_path).run(2, t_end=1.0)
    assert out["n_steps"] == 1000 and len(out["wall_s"]) == 2
    assert math.hypot(fin[0] - 0.05, fin[1] - 0.125) > 1e-6, "the robot must have moved for this to show anything"
    assert (out["final"]["x"], out["final"]["y"], out["final"]["kappa"]) == fin
    assert out["controller_step_us"]["median"] > 0 and out["plant_step_us"]["median"] > 0


def test_pythonfmu3_controller_gives_the_python_reference_torques(fmu_build, tmp_path):
    import pythonfmu3  # noqa: F401  (a test dependency: fail, do not skip, when it is missing)
    ref = bc.reference_run()
    params = ref["scenario"].parameters()["controller"]
    pfile = tmp_path / "params.json"
    pfile.write_text(json.dumps(params))
    fmu = bc.pythonfmu_fmu(tmp_path / "pf3")
    a = bc._PythonFmuStepper(fmu, pfile, bc.CONTROLLER_INPUTS)
    b = bc._PythonControllerStepper(params, bc.CONTROLLER_INPUTS)
    try:
        tau_names = [v.valueReference for v in a.md.modelVariables if v.name in ("tau1", "tau2")]
        outs = [v.valueReference for v in a.md.modelVariables if v.causality == "output"]
        idx = [outs.index(vr) for vr in tau_names]
        worst, peak = 0.0, 0.0
        for k in range(30):
            vals, t = ref["controller_inputs"][k], float(ref["t"][k])
            for s in (a, b):
                s.load(vals)
                assert s.step(t, ref["step"]) <= 1
            tau_a = [a.out_val[i] for i in idx]
            tau_b = [b.c.outputs()["tau1"], b.c.outputs()["tau2"]]
            worst = max(worst, max(abs(x - y) for x, y in zip(tau_a, tau_b)))
            peak = max(peak, max(abs(y) for y in tau_b))
        assert peak > 0 and worst == 0.0
    finally:
        a.close()


def test_bench_without_pythonfmu3_says_how_to_install_it(fmu_build, monkeypatch):
    def missing(*_):
        raise ImportError("No module named 'pythonfmu3'")

    monkeypatch.setattr(bc, "pythonfmu_fmu", missing)
    out = bc.section_controller_step(True, fmu_build)
    assert out["pythonfmu3"] == "not installed: pip install '.[bench]'"
    row = [r for r in out["rows"] if "pythonfmu3" in r["figure"]][0]
    assert row["alternative"] == out["pythonfmu3"] and row["met"] == "-"
    assert out["python_vs_c"]["n"] > 1000 and out["c_fmu_us"]["median"] > 0


def test_bench_cli_quick_plant_step_writes_rows_to_json(fmu_build, tmp_path, capsys):
    from ssp.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--section", "plant_step", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    sec = res["plant_step"]
    assert sec["h_max"] == 1e-4 and sec["pinocchio_vs_c"]["n"] == sec["n_steps"] - sec["warmup_steps"]
    text = capsys.readouterr().out
    assert "pinocchio" in text and "met?" in text
