"""The plant FMUs are well-formed: fmpy.validation finds nothing, they simulate with fmpy.simulate_fmu, the
archives hold what an importer needs, and XML, C and the parameter data file agree."""

from __future__ import annotations

import html
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from fivebar.build_scripts.variables import FMUS
from fivebar.plant import params


@pytest.mark.parametrize("which", ["plant_fmu2", "plant_fmu3"])
def test_fmpy_validation_reports_no_problem(request, which):
    assert validate_fmu(str(request.getfixturevalue(which))) == []


@pytest.mark.parametrize("which", ["plant_fmu2", "plant_fmu3"])
def test_simulates_with_fmpy_simulate_fmu_and_holds_the_constraint(request, which):
    res = simulate_fmu(str(request.getfixturevalue(which)), stop_time=0.3, output_interval=1e-3,
                       start_values={"tau1": 0.2, "tau2": -0.1},
                       output=["x", "y", "kappa", "constraint_error", "q11"])
    assert len(res) == 301
    assert np.all(np.isfinite(res["x"]))
    assert np.hypot(res["x"][-1] - res["x"][0], res["y"][-1] - res["y"][0]) > 1e-3
    assert res["constraint_error"].max() < 1e-9


def test_model_description_declares_the_interface_of_design_section_6(plant_fmu2, plant_fmu3):
    for path, version in ((plant_fmu2, "2.0"), (plant_fmu3, "3.0")):
        md = read_model_description(str(path))
        assert md.fmiVersion == version
        names = {v.name: v for v in md.modelVariables}
        for n in params.MODEL_KEYS + ("encoder.counts_per_rev", "encoder.noise_std", "seed", "init.x", "init.y",
                                      "init.vx", "init.vy", "init.working_mode1", "init.working_mode2",
                                      "solver.h_max", "cam.enabled", "cam.rate", "cam.latency", "cam.noise_std",
                                      "cam.dropout", "cam.seed"):
            assert names[n].causality == "parameter", n
            assert names[n].start is not None, n
        for n in ("tau1", "tau2"):
            assert names[n].causality == "input" and names[n].unit == "N.m"
        outputs = ["q11", "q21", "dq11", "dq21", "x", "y", "vx", "vy", "p1", "p2", "kappa", "assembly_mode",
                   "constraint_error", "energy", "x_cam", "y_cam", "cam_valid", "cam_age"]  # + the external sensor
        for n in outputs:
            assert names[n].causality == "output", n
        assert names["constraint_error"].unit == "m" and names["energy"].unit == "J"
        assert names["leg1.lp"].unit == "m" and names["q11"].unit == "rad"
        assert names["cam.rate"].unit == "Hz" and names["x_cam"].unit == "m" and names["cam_age"].unit == "s"
        assert {v.variable.name for v in md.outputs} == set(outputs)
        assert {v.variable.name for v in md.initialUnknowns} >= set(outputs)
        de = md.defaultExperiment
        assert de.stopTime is not None and de.stepSize is not None
        assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


def test_start_values_come_from_the_parameter_data_file(plant_fmu2, plant_fmu3, plant_fmu):
    pset = params.load()
    flat = pset.flat()
    for path in (plant_fmu2, plant_fmu3):
        md = read_model_description(str(path))
        starts = {v.name: v.start for v in md.modelVariables}
        for key in params.MODEL_KEYS + ("encoder.counts_per_rev", "encoder.noise_std", "solver.h_max"):
            assert float(starts[key]) == pytest.approx(flat[key], rel=1e-15), key
    # and the C table agrees with the XML: the binary's values right after instantiation are the start values
    md = read_model_description(str(plant_fmu2))
    inst = plant_fmu(2)
    inst.fmu.setupExperiment()
    inst.fmu.enterInitializationMode()
    for v in md.modelVariables:
        if v.causality in ("parameter", "input"):
            assert inst.get([v.name])[0] == float(v.start), v.name


@pytest.mark.parametrize("which,plat,extra", [("plant_fmu2", "linux64", []),
                                              ("plant_fmu3", "x86_64-linux", ["sources/buildDescription.xml"])])
def test_archive_has_binary_sources_and_documentation_of_every_variable(request, which, plat, extra):
    path = request.getfixturevalue(which)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert f"binaries/{plat}/FiveBarPlant.so" in names
        for rel in ["sources/model_variables.c", "sources/model_variables.h", "sources/core/fivebar_kinematics.c",
                    "sources/core/fivebar_dynamics.c", "sources/core/fivebar_zmodel.c",
                    "sources/plant/plant_model.c", "sources/fmi/instance.c", *extra]:
            assert rel in names, rel
        doc = zf.read("documentation/index.html").decode()
    for v in FMUS["FiveBarPlant"].variables():
        assert f"<code>{v.name}</code>" in doc, v.name
        assert html.escape(v.description) in doc, v.name


def test_second_build_rewrites_nothing(fmu_build):
    from fivebar.build_scripts.build import build

    before = {k: (p.stat().st_mtime_ns, p.read_bytes()) for k, p in fmu_build.fmus.items()}
    again = build()
    for k, p in again.fmus.items():
        assert p.stat().st_mtime_ns == before[k][0], k
        assert p.read_bytes() == before[k][1]


def test_fivebar_build_command_reports_both_fmus(fmu_build, capsys):
    from fivebar.ssp.cli import main

    assert main(["build"]) == 0
    out = capsys.readouterr().out
    assert "build/fmu/FiveBarPlant.fmu" in out and "build/fmu/fmi3/FiveBarPlant.fmu" in out


def test_build_is_reproducible_in_another_directory(fmu_build, tmp_path):
    """Same sources, another build tree: byte-identical archives (stripped binaries, no timestamps)."""
    from fivebar.build_scripts.build import build

    other = build(build_dir=tmp_path / "build", windows=fmu_build.windows)
    for key, path in fmu_build.fmus.items():
        assert other.fmus[key].read_bytes() == path.read_bytes(), key
