"""The C co-simulation engine (ssp/cengine.py over libfivebar_cosim): every recorded signal equals the FMPy
master's over the whole run (Gauss-Seidel and Jacobi, perturbed parameters, encoder noise), the FMUs' own
messages come back in the error when a run fails, and `fivebar simulate` / campaigns select it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fivebar.ssp import campaign, system
from fivebar.ssp.cengine import CEngine, open_engine
from fivebar.ssp.master import CoSimulation, CoSimulationError
from fivebar.ssp.scenario import Scenario

TOL = 0.0  # the two engines call the same binaries with the same inputs in the same order: equal to the last bit


def _max_diff(a, b) -> float:
    assert a.signals.keys() == b.signals.keys()
    assert np.array_equal(a.time, b.time)
    return max(float(np.max(np.abs(a.signals[k] - b.signals[k]))) for k in a.signals)


def _both(sc: Scenario, t_end: float):
    with CoSimulation(parameters=sc.parameters(), master=sc.master) as f, \
            CEngine(parameters=sc.parameters(), master=sc.master) as c:
        rf, rc = f.run(t_end, sc.step), c.run(t_end, sc.step)
        fin_f, fin_c = f.final_plant_outputs, c.final_plant_outputs
    return rf, rc, fin_f, fin_c


def test_gauss_seidel_whole_default_scenario_equals_the_fmpy_master(fmu_build):
    sc = Scenario()
    rf, rc, fin_f, fin_c = _both(sc, sc.t_end)
    assert len(rc.time) == round(sc.t_end / sc.step)
    # both crossings happened in the run being compared (kappa changes sign twice)
    kappa = rc["plant.kappa"]
    assert np.count_nonzero(np.diff(np.sign(kappa)) != 0) >= 2
    assert _max_diff(rf, rc) <= TOL
    assert max(abs(fin_f[k] - fin_c[k]) for k in fin_f) <= TOL
    assert rc.units["plant.x"] == rf.units["plant.x"] == "m"
    assert rc.master == "gauss-seidel" and rc.wall_time > 0


def test_jacobi_with_every_campaign_perturbation_equals_the_fmpy_master(fmu_build):
    base = Scenario()
    _, plant, ctrl, master = campaign.draw(5, 2, campaign.PERTURBATIONS, base)
    assert master == "jacobi" and plant["encoder.noise_std"] > 0
    sc = base.with_(plant_overrides=plant, controller_overrides=ctrl, master=master)
    rf, rc, _, _ = _both(sc, sc.t_end)
    assert _max_diff(rf, rc) <= TOL
    # the noise reached the records (the seed is a parameter the engine passed)
    q = rc["plant.q11"]
    assert len(np.unique(np.round(np.diff(q) / (2 * np.pi / 2 ** 17), 6) % 1)) > 2


def test_engine_reuse_gives_the_same_run_and_reset_changes_parameters(fmu_build):
    sc = Scenario()
    with CEngine(parameters=sc.parameters()) as c:
        a = c.run(0.5, sc.step)
        b = c.run(0.5, sc.step)
        assert _max_diff(a, b) == 0.0
        heavy = sc.with_(plant_overrides={"ee.m": 0.2})
        c.reset(heavy.parameters())
        d = c.run(0.5, sc.step)
    assert _max_diff(a, d) > 1e-9


def test_a_failing_initialization_raises_the_plants_own_message(fmu_build):
    sc = Scenario(plant_overrides={"init.x": 5.0})
    with CEngine(parameters=sc.parameters()) as c:
        with pytest.raises(CoSimulationError) as ex:
            c.run(0.1, sc.step)
        assert "out of reach" in str(ex.value) and "init.x = 5" in str(ex.value)
        assert str(ex.value).startswith("plant: exitInitializationMode failed: fmi2ExitInitializationMode: init.x = 5")
        # the engine is still usable after a failed run
        c.reset(Scenario().parameters())
        assert len(c.run(0.01, sc.step).time) == 10


def test_a_failing_step_raises_the_fmus_message_and_the_time(fmu_build):
    sc = Scenario(plant_overrides={"solver.h_max": 1e-11})  # 1e8 substeps per step: refused by the plant
    with CEngine(parameters=sc.parameters()) as c:
        with pytest.raises(CoSimulationError) as ex:
            c.run(0.01, sc.step)
    msg = str(ex.value)
    assert "would need more than" in msg and "doStep at t = 0 failed" in msg


def test_unknown_parameter_and_bad_arguments_are_clear_errors(fmu_build):
    sc = Scenario()
    with CEngine(parameters={**sc.parameters(), "plant": {"no.such": 1.0}}) as c:
        with pytest.raises(KeyError, match="no.such"):
            c.run(0.01, 1e-3)
        with pytest.raises(ValueError, match="step > 0"):
            c.run(0.01, 0.0)
    with pytest.raises(ValueError, match="engine"):
        open_engine("matlab")
    with pytest.raises(ValueError, match="master"):
        CEngine(master="newton")


def test_engine_from_the_shipped_ssp_equals_the_fmpy_master_from_it(fmu_build):
    from fivebar.ssp.fmus import build_system_ssp
    ssp = build_system_ssp()
    with open_engine("c", ssp=ssp, master="jacobi") as c, open_engine("fmpy", ssp=ssp, master="jacobi") as f:
        assert isinstance(c, CEngine) and isinstance(f, CoSimulation)
        assert _max_diff(f.run(1.0, 1e-3), c.run(1.0, 1e-3)) <= TOL


def test_campaign_rows_are_the_same_on_both_engines(fmu_build):
    traj = Scenario().trajectory
    rows = {e: campaign.run_campaign(campaign.make_specs(2, 7, ["paper"], ["ekf"], campaign.PERTURBATIONS,
                                                         traj, engine=e), serial=True)[0]
            for e in ("c", "fmpy")}
    assert campaign.make_specs(1, 1, ["paper"], ["ekf"], (), traj)[0].engine == "c"  # the default
    for a, b in zip(rows["c"], rows["fmpy"]):
        assert not a["error"] and not b["error"]
        for k in ("crossed", "peak_error_mm", "rms_error_mm", "final_error_mm", "peak_tau"):
            assert a[k] == b[k], k


def test_simulate_engine_option_gives_the_same_files(fmu_build, tmp_path, capsys):
    from fivebar.ssp import cli
    out = {}
    for engine in ("c", "fmpy"):
        stem = tmp_path / engine
        cli.main(["simulate", "--json", "--engine", engine, "--out", str(stem), "--t-end", "1.0"])
        out[engine] = json.loads(capsys.readouterr().out)
        assert out[engine]["engine"] == engine
    a = np.load(tmp_path / "c.npz")
    b = np.load(tmp_path / "fmpy.npz")
    assert max(float(np.max(np.abs(a[k] - b[k]))) for k in (f"{system.PLANT}.x", f"{system.PLANT}.y")) <= TOL
    assert out["c"]["peak_error"] == out["fmpy"]["peak_error"]


def test_campaign_set_overrides_reach_every_run_before_its_draws(fmu_build):
    traj = Scenario().trajectory
    bad = campaign.make_specs(1, 7, ["paper"], ["ekf"], ("payload",), traj,
                              overrides={"plant": {"solver.tol": 1e-20}, "controller": {}})
    assert dict(((c, k), v) for c, k, v in bad[0].overrides)[("plant", "solver.tol")] == 1e-20  # on the default
    row = campaign.run_campaign(bad, serial=True)[0][0]
    assert "solver.tol = 1e-20" in row["error"] and row["crossed"] is None  # an error, not judged (issue 14)
    # a valid override (Dormand-Prince) runs, the draws still apply (payload), and the result is close to RK4's
    specs = {k: campaign.make_specs(1, 7, ["paper"], ["ekf"], ("payload",), traj, overrides=o, plant_solver="rk4")
             for k, o in (("rk4", None), ("dp54", {"plant": {"solver.tol": 1e-8, "solver.h_max": 1e-3}}))}
    rows = {k: campaign.run_campaign(v, serial=True)[0][0] for k, v in specs.items()}
    assert rows["rk4"]["payload"] == rows["dp54"]["payload"] > 0
    assert rows["dp54"]["crossed"] and abs(rows["dp54"]["peak_error_mm"] - rows["rk4"]["peak_error_mm"]) < 1e-2


def test_a_refused_parameter_is_parameter_refused_in_the_fmus_words_as_in_the_fmpy_master(fmu_build):
    from fivebar.ssp.master import ParameterRefused
    sc = Scenario(plant_overrides={"ee.m": -1.0})
    msgs = {}
    for cls in (CEngine, CoSimulation):
        with cls(parameters=sc.parameters()) as e:
            with pytest.raises(ParameterRefused) as ex:
                e.run(0.01, 1e-3)
        assert ex.value.component == "plant" and ex.value.name == "ee.m"
        msgs[cls] = ex.value.reason
    assert "ee.m = -1 must be >= 0" in msgs[CEngine] and "ee.m = -1 must be >= 0" in msgs[CoSimulation]
