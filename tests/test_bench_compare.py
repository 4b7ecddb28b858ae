"""`fivebar bench`'s side-by-side sections (ssp.bench): the statistics, the C closed-loop driver, the
pythonfmu3 baseline and the table. Smoke tests only: no timing asserts (speed belongs to the benchmark)."""

from __future__ import annotations

import json
import numpy as np
import pytest

from fivebar.ssp.bench import closed_loop, controller_step, reference, steppers, table
from fivebar.ssp.bench import tools as tool_runners


def test_paired_ratio_is_the_median_of_per_pair_ratios_not_the_ratio_of_medians():
    num = [10.0, 10.0, 1000.0]
    den = [1.0, 2.0, 10.0]  # per pair: 10, 5, 100
    r = table.paired_ratio(num, den)
    assert r["median"] == 10.0 and r["n"] == 3
    assert r["median"] != np.median(num) / np.median(den)
    s = table.stats([1e-6, 2e-6, 3e-6], 1e6)
    assert s["median"] == pytest.approx(2.0) and s["p10"] < s["median"] < s["p90"]


def test_table_has_the_issue_columns_and_one_line_per_row():
    rows = [table.row("a", "1 us", met=True), table.row("bb", "2 us", "3 us", "1.5x", ">= 10x", False)]
    text = table.format_table(rows)
    lines = text.splitlines()
    assert lines[0].split(" | ") [:6] == ["figure", "ours", "alternative", "ratio", "target", "met?"]
    assert len(lines) == 2 + len(rows)
    assert lines[2].endswith("yes") and lines[3].endswith("NO")


def test_max_deviation_is_over_every_common_instant_not_the_last_sample():
    ref = np.zeros((5, 2))
    xy = np.zeros((5, 2))
    xy[2] = (3e-6, 4e-6)  # a deviation in the middle of the run, both ends equal
    xy[0] = np.nan  # an instant the tool does not have
    assert tool_runners.max_deviation(xy, ref) == (pytest.approx(5e-6), 4)


def test_closed_loop_section_runs_every_tool_on_the_ssp_and_reports_a_failing_one(fmu_build, monkeypatch):
    def broken(*_):
        raise RuntimeError("error: cannot load this")

    monkeypatch.setitem(tool_runners.TOOLS, "omsimulator", ("a tool that fails", broken))
    out = closed_loop.section_closed_loop(True, fmu_build, t_end=0.3)
    tools = out["tools"]
    assert tools["omsimulator"] == {"skipped": "RuntimeError: error: cannot load this"}
    assert tools["c_engine"]["max_deviation_m"] == 0.0 and tools["c_engine"]["instants_compared"] == 300
    assert tools["libcosim"]["max_deviation_m"] < 1e-9 and tools["libcosim"]["instants_compared"] >= 295
    # fmpy.ssp starts one step late (no initial exchange, tests/test_ssp.py): micrometres, not round-off
    assert 0 < tools["fmpy_ssp"]["max_deviation_m"] < 2e-5
    assert out["pure_python"]["max_deviation_m"] < 1e-9 and out["pure_python"]["instants_compared"] == 300
    assert out["pure_python"]["plant"].startswith("plant.simulation")
    assert out["c_engine_steps"]["plant_step_us"]["median"] > 0
    assert any("skipped: RuntimeError" in r["alternative"] for r in out["rows"])
    assert any(r["target"] == f">= {closed_loop.C_VS_LIBCOSIM_TARGET:g}x faster" and "libcosim" in r["figure"]
               for r in out["rows"])
    ecos = tools["ecos"]
    if "skipped" in ecos:  # ecospy is an optional bench dependency: its row says why it did not run
        assert "ecospy" in ecos["skipped"] or "libtbb" in ecos["skipped"], ecos
    else:  # read once, at the last instant (its steps in one call): our scenario, not merely a run
        assert ecos["instants_compared"] == 1 and ecos["max_deviation_m"] < 1e-9, ecos
        assert any(r["target"] == f">= {closed_loop.C_VS_ECOS_TARGET:g}x faster" for r in out["rows"])


def test_the_ecos_row_says_how_to_install_it_when_ecospy_is_missing(monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "ecospy", None)  # import ecospy raises ImportError
    with pytest.raises(RuntimeError, match=r"not installed: pip install '\.\[bench\]' \(ecospy\)"):
        tool_runners._ecos()


def test_pythonfmu3_controller_gives_the_python_reference_torques(fmu_build, tmp_path):
    import pythonfmu3  # noqa: F401  (a test dependency: fail, do not skip, when it is missing)
    ref = reference.reference_run()
    params = ref["scenario"].parameters()["controller"]
    pfile = tmp_path / "params.json"
    pfile.write_text(json.dumps(params))
    fmu = steppers.pythonfmu_fmu(tmp_path / "pf3")
    a = steppers._PythonFmuStepper(fmu, pfile, reference.CONTROLLER_INPUTS)
    b = steppers._PythonControllerStepper(params, reference.CONTROLLER_INPUTS)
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

    monkeypatch.setattr(controller_step, "pythonfmu_fmu", missing)  # the name the section calls
    out = controller_step.section_controller_step(True, fmu_build)
    assert out["pythonfmu3"] == "not installed: pip install '.[bench]'"
    row = [r for r in out["rows"] if "pythonfmu3" in r["figure"]][0]
    assert row["alternative"] == out["pythonfmu3"] and row["met"] == "-"
    assert out["python_vs_c"]["n"] > 1000 and out["c_fmu_us"]["median"] > 0


def test_bench_cli_quick_plant_step_writes_rows_to_json(fmu_build, tmp_path, capsys):
    from fivebar.ssp.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--section", "plant_step", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    sec = res["plant_step"]
    assert sec["h_max"] == 1e-4 and sec["pinocchio_vs_c"]["n"] == sec["n_steps"] - sec["warmup_steps"]
    text = capsys.readouterr().out
    assert "pinocchio" in text and "met?" in text


def test_the_libcosim_campaign_gives_our_verdicts_run_for_run(fmu_build):
    """The bench's campaign on libcosim (the shipped .ssp, each run's draws as initial values) judges the same
    runs as ours: an importer we did not write agrees with the C engine's chunk, verdict and numbers."""
    from fivebar.ssp import campaign
    from fivebar.ssp.fmus import build_system_ssp
    from fivebar.ssp.scenario import Scenario
    specs = campaign.make_specs(3, 3, ["paper"], ["ekf"], campaign.PERTURBATIONS, Scenario().trajectory)
    try:
        ours = campaign.run_chunk(specs)
    finally:
        campaign.release_engines()
    theirs, wall = tool_runners.libcosim_campaign(specs, build_system_ssp())
    assert wall > 0 and len(theirs) == 3
    for a, m in zip(ours, theirs):
        assert (a["crossed"], a["reason"]) == (m.crossed, m.reason)
        assert abs(a["peak_error_mm"] - m.peak_error * 1e3) < 1e-6  # mm: the two engines' runs, not two copies
    payload_only = campaign.make_specs(1, 3, ["paper"], ["ekf"], ("payload",), Scenario().trajectory)
    with pytest.raises(ValueError, match="Jacobi"):
        tool_runners.libcosim_campaign(payload_only, build_system_ssp())
