"""FiveBarCrossing.ssp: valid SSP 1.0, self-contained, and it runs unchanged in fmpy.ssp.simulate_ssp and in
libcosim with results that agree with the project's master in Jacobi mode.

Tolerance, and why: both tools step the two FMUs on values exchanged at t_k (Jacobi), as our master does with
--master jacobi. fmpy.ssp differs in one documented way: it starts every connector at 0.0 and exchanges no
outputs before the first step, so the controller's first doStep sees q_meas = (0, 0), answers status 6
(waiting, zero torque) and starts one step (1 ms) later. That start-up shift moves the end effector by at most a
few micrometres through the crossings: we require 2e-5 m (the tracking error itself is ~3e-5 m). libcosim does
exchange initial outputs, so it must agree to round-off (1e-9 m).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from fivebar.ssp import system
from fivebar.ssp.master import CoSimulation
from fivebar.ssp.run import judge
from fivebar.ssp.scenario import Scenario

T_END = Scenario().t_end


@pytest.fixture(scope="session")
def ssp_file(fmu_build, tmp_path_factory) -> Path:
    from fivebar.ssp.fmus import build_system_ssp
    return build_system_ssp(tmp_path_factory.mktemp("ssp") / "FiveBarCrossing.ssp")


@pytest.fixture(scope="session")
def jacobi_run(ssp_file):
    sim = CoSimulation.from_ssp(ssp_file, master="jacobi")
    try:
        return sim.run(T_END, 1e-3)
    finally:
        sim.close()


def test_ssd_and_ssv_validate_against_the_ssp_1_0_schemas(ssp_file, tmp_path):
    from fmpy.ssp.ssd import read_ssd, read_ssv
    from fivebar.ssp.ssp_builder import ssv_name
    ssd = read_ssd(str(ssp_file))  # raises on schema violations
    with zipfile.ZipFile(ssp_file) as zf:
        zf.extractall(tmp_path)
        names = set(zf.namelist())
    assert {"SystemStructure.ssd", "resources/FiveBarPlant.fmu", "resources/FiveBarController.fmu",
            "resources/FiveBarPlant.ssv", "resources/FiveBarController.ssv"} <= names
    for comp in (system.PLANT, system.CONTROLLER):
        read_ssv(str(tmp_path / "resources" / ssv_name(comp)), validate=True)
    conns = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert conns == set(system.CONNECTIONS)
    for comp in ssd.system.elements:
        assert [b.source for b in comp.parameterBindings] == [f"resources/{ssv_name(comp.name)}"]


def test_each_parameter_set_holds_only_its_components_parameters_and_together_every_value(ssp_file, tmp_path):
    """OMSimulator applies a set only up to the first name its component lacks: no set may name one."""
    import xml.etree.ElementTree as ET
    from fmpy import read_model_description
    from fivebar.ssp.scenario import Scenario
    from fivebar.ssp.ssp_builder import NS, ssv_name, system_parameters
    zipfile.ZipFile(ssp_file).extractall(tmp_path)
    sc = Scenario()
    expected = system_parameters(sc.set_name, {k: sc.parameters()[system.PLANT][k] for k in (
        "init.x", "init.y", "init.working_mode1", "init.working_mode2")})
    seen: set[str] = set()
    for comp in (system.PLANT, system.CONTROLLER):
        md = read_model_description(str(tmp_path / "resources" / f"{system.COMPONENTS[comp]}.fmu"))
        params = {v.name for v in md.modelVariables if v.causality == "parameter"}
        root = ET.parse(tmp_path / "resources" / ssv_name(comp)).getroot()
        names = [p.get("name") for p in root.iter(f"{{{NS['ssv']}}}Parameter")]
        assert names and set(names) <= params, set(names) - params
        assert set(names) == {k for k in expected if k in params}  # every value the component has
        seen |= set(names)
    assert seen == set(expected)


def test_the_openmodelica_annotation_sits_in_the_system(ssp_file):
    import xml.etree.ElementTree as ET
    from fivebar.ssp.ssp_builder import NS
    root = ET.fromstring(zipfile.ZipFile(ssp_file).read("SystemStructure.ssd"))
    sysel = root.find(f"{{{NS['ssd']}}}System")
    ann = sysel.find(f"{{{NS['ssd']}}}Annotations/{{{NS['ssc']}}}Annotation")
    assert ann.get("type") == "org.openmodelica"
    master = ann.find(f".//{{{NS['oms']}}}SimulationInformation/{{{NS['oms']}}}FixedStepMaster")
    assert float(master.get("stepSize")) == 1e-3


def test_one_parameter_file_feeds_both_components(ssp_file):
    from fivebar.ssp.ssp_builder import read_ssp
    spec = read_ssp(ssp_file)
    try:
        plant, ctrl = spec.parameters[system.PLANT], spec.parameters[system.CONTROLLER]
        from fivebar.plant.params import MODEL_KEYS
        for k in MODEL_KEYS:  # the shared model, identical on both sides
            assert plant[k] == ctrl[k]
        assert plant["encoder.counts_per_rev"] == 2 ** 17 and "init.x" in plant and "ctrl.Kp" in ctrl
        assert "ctrl.Kp" not in plant and "solver.h_max" not in ctrl
        assert spec.step == 1e-3 and spec.stop_time == pytest.approx(T_END)
    finally:
        import shutil
        shutil.rmtree(spec.tmpdir)


def test_read_ssp_refuses_a_set_naming_what_its_component_lacks(ssp_file, tmp_path):
    from fivebar.ssp.ssp_builder import read_ssp, ssv_name
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(ssp_file) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == f"resources/{ssv_name(system.PLANT)}":
                data = data.replace(b"</ssv:Parameters>", b'<ssv:Parameter name="ctrl.Kp"><ssv:Real value="1.0"/>'
                                    b"</ssv:Parameter></ssv:Parameters>")
            zout.writestr(item, data)
    with pytest.raises(ValueError, match="ctrl.Kp.*not a parameter of"):
        read_ssp(bad)


def test_the_ssp_run_by_our_master_crosses(jacobi_run):
    m = judge(jacobi_run, Scenario(master="jacobi"))
    assert m.crossed, m.reason


def test_fmpy_simulate_ssp_runs_it_unchanged_and_agrees_with_our_jacobi_master(ssp_file, jacobi_run):
    from fmpy.ssp.simulation import simulate_ssp
    res = simulate_ssp(str(ssp_file), stop_time=T_END, step_size=1e-3)
    # fmpy row i holds the values after the step from t_i: the plant at t_(i+1); our row k the plant at t_k.
    n = min(len(res) - 1, len(jacobi_run.time) - 1)
    for name in ("x", "y"):
        ours = jacobi_run[f"plant.{name}"][1:n + 1]
        theirs = res[f"plant.{name}"][:n]
        assert np.abs(ours - theirs).max() < 2e-5, name
    from fivebar.plant import kinematics as kin
    from fivebar.plant.params import dextar_like
    p = dextar_like()
    kappa = [kin.kappa(p, np.array([r["plant.q11"], r["plant.q21"]]), np.array([r["plant.x"], r["plant.y"]]))
             for r in res]
    assert np.count_nonzero(np.diff(np.sign(kappa))) == 2  # fmpy's own run crosses twice


def test_libcosim_runs_it_unchanged_and_agrees_with_our_jacobi_master(ssp_file, jacobi_run, capfd):
    from libcosim_run import assert_pose_agrees

    def no_complaint():  # each set names only its component's parameters: nothing to warn about
        out, err = capfd.readouterr()
        assert "[warning]" not in out + err and "[error]" not in out + err, out + err
    assert_pose_agrees(ssp_file, T_END, jacobi_run, on_load=no_complaint)
