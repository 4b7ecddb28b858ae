"""A plant step the plant discards (the controller drove its DAE where a 1 ms step cannot be integrated) is
redone by both engines as two halves with the held torque, nested at most MAX_HALVINGS times; a step still
discarded then is a PlantDiscarded (a control failure the campaign counts as not crossed), not an
infrastructure error. The cases: a controller whose model has 500x the motors' inertia and a stiff gain, 3 mm
off at the start: with (Ia 0.1, Kp 3e6) the plant discards three steps and integrates them in halves; with
(Ia 0.3, Kp 1e6) it still discards at step / 64."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from fivebar.ssp import master
from fivebar.ssp.cengine import CEngine
from fivebar.ssp.master import CoSimulation, PlantDiscarded
from fivebar.ssp.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]


def _stiff(Ia: float, Kp: float) -> Scenario:
    return Scenario(plant_overrides={"init.x": 0.053, "solver.h_max": 1e-4},
                    controller_overrides={"ctrl.tau_max": 1e5, "ctrl.Kp": Kp, "ctrl.Kd": 2 * Kp ** 0.5,
                                          "leg1.Ia": Ia, "leg2.Ia": Ia})


RECOVERS, FAILS = _stiff(0.1, 3e6), _stiff(0.3, 1e6)
T_END = 0.05


def test_the_engines_share_the_bound_on_halvings():
    header = (ROOT / "fmu_src/tools/cosim_driver.h").read_text()
    assert int(re.search(r"#define FBC_MAX_HALVINGS (\d+)", header).group(1)) == master.MAX_HALVINGS


def test_a_discarded_step_is_integrated_in_halves_by_both_engines_alike(fmu_build):
    with CoSimulation(parameters=RECOVERS.parameters()) as f, CEngine(parameters=RECOVERS.parameters()) as c:
        rf, rc = f.run(T_END, RECOVERS.step), c.run(T_END, RECOVERS.step)
    assert rf.plant_retries == rc.plant_retries > 0
    assert len(rc.time) == round(T_END / RECOVERS.step)
    for k in rf.signals:
        assert np.all(np.isfinite(rc.signals[k])), k
        assert float(np.max(np.abs(rf.signals[k] - rc.signals[k]))) <= 1e-12 * max(1.0, float(np.max(np.abs(rf.signals[k])))), k
    assert float(np.max(np.abs(rc["controller.tau1"]))) > 1e3  # the torques that made the plant discard


def test_without_the_halvings_the_same_run_is_discarded(fmu_build, monkeypatch):
    monkeypatch.setattr(master, "MAX_HALVINGS", 0)
    with CoSimulation(parameters=RECOVERS.parameters()) as f:
        with pytest.raises(PlantDiscarded):
            f.run(T_END, RECOVERS.step)


def test_a_step_still_discarded_at_the_smallest_halving_is_a_plant_discard_in_both_engines(fmu_build):
    errors = []
    for engine in (CoSimulation, CEngine):
        with engine(parameters=FAILS.parameters()) as e:
            with pytest.raises(PlantDiscarded) as ex:
                e.run(T_END, FAILS.step)
            errors.append(ex.value)
            # the engine is usable after it: the next run, on a sane scenario, goes to its end
            e.reset(Scenario().parameters())
            assert len(e.run(0.01, FAILS.step).time) == 10
    a, b = errors
    assert a.t == b.t and 0 < a.t < T_END
    for e in errors:
        assert "discarded after 6 halvings" in str(e) and ("KKT" in e.reason or "non-finite" in e.reason)


def test_a_campaign_counts_a_discarded_run_as_not_crossed_and_reports_the_rate_over_all_runs(fmu_build):
    from fivebar.ssp import campaign
    traj = Scenario().trajectory
    fails = FAILS.parameters()
    overrides = {c: {k: fails[c][k] for k in (FAILS.plant_overrides if c == "plant" else FAILS.controller_overrides)}
                 for c in ("plant", "controller")}
    # FAILS is a fixed-step case (RK4 at 1e-4 s; Dormand-Prince's error control integrates it), beside one sane run
    # on the campaign's default step
    specs = campaign.make_specs(1, 3, ["paper"], ["ekf"], (), traj, overrides=overrides, plant_solver="rk4")
    specs += campaign.make_specs(1, 3, ["paper"], ["ekf"], (), traj)
    rows, _ = campaign.run_campaign(specs, serial=True)
    bad, good = rows
    assert bad["crossed"] is False and bad["plant_discarded"] and bad["error"] == ""
    assert "discarded after 6 halvings" in bad["reason"]
    assert good["crossed"] is True and not good["plant_discarded"]
    (s,) = campaign.summarize(rows)
    assert s["runs"] == s["judged"] == 2 and s["errors"] == 0 and s["discarded"] == 1
    assert s["crossed"] == 1 and s["rate"] == s["rate_all"] == 0.5
    assert "all runs" in campaign.format_summary([s], 1.0, 2)


def test_simulate_reports_a_discard_as_not_crossed(fmu_build, tmp_path, capsys):
    from fivebar.plant import exit_codes
    from fivebar.ssp import cli
    sets = [f"--set=plant.{k}={v}" for k, v in FAILS.plant_overrides.items()]
    sets += [f"--set=controller.{k}={v}" for k, v in FAILS.controller_overrides.items()]
    for engine in ("c", "fmpy"):
        rc = cli.main(["simulate", "--engine", engine, "--t-end", str(T_END), "--out", str(tmp_path / engine)] + sets)
        out = capsys.readouterr().out
        assert rc == exit_codes.NOT_CROSSED, out
        assert "did not cross: plant: doStep at t=" in out and "halvings" in out
