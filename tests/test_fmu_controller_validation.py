"""The controller FMUs are well-formed: fmpy.validation finds nothing; the interface is design section 6's with
the Python reference's parameters and defaults; the archives ship sources, documentation and the default
trajectories in resources/; the FMI 2 FMU runs in libcosim (with the plant) and FMI Library has no complaint;
the Windows DLLs export every FMI function; the binary-less source FMU compiles with fmpy and gives the same
outputs."""

from __future__ import annotations

import html
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from fivebar.build_scripts.build import MINGW_CC, mingw_available
from fivebar.build_scripts.variables import FMUS
from fivebar.controller.python_controller import CONTROL_DEFAULTS, INPUTS, OUTPUTS
from fivebar.plant import params


@pytest.mark.parametrize("which", ["controller_fmu2", "controller_fmu3"])
def test_fmpy_validation_reports_no_problem(request, which):
    assert validate_fmu(str(request.getfixturevalue(which))) == []


def test_model_description_declares_the_interface_of_design_section_6(controller_fmu2, controller_fmu3):
    pset = params.load()
    for path, version in ((controller_fmu2, "2.0"), (controller_fmu3, "3.0")):
        md = read_model_description(str(path))
        assert md.fmiVersion == version
        v = {x.name: x for x in md.modelVariables}
        for n in params.MODEL_KEYS:
            assert v[n].causality == "parameter" and float(v[n].start) == pset.model.to_dict()[n], n
        for n, d in CONTROL_DEFAULTS.items():
            assert v[n].causality == "parameter", n
            expect = {**CONTROL_DEFAULTS, **pset.control, **pset.sensors}[n] if n != "ref.file" else ""
            assert (v[n].start or "") == "" if n == "ref.file" else float(v[n].start) == float(expect), n
        ints = {"ctrl.law", "est.method", "est.pose_source", "ref.source", "init.working_mode1",
                "init.working_mode2", "init.assembly_mode", "encoder.counts_per_rev", "assembly_mode_est", "status"}
        for n in ints:
            assert v[n].type in ("Integer", "Int32"), n
        assert v["ref.file"].type == "String"
        for n in ("projecting", "saturated"):
            assert v[n].type == "Boolean" and v[n].causality == "output"
        for n in INPUTS:
            assert v[n].causality == "input" and float(v[n].start) == 0.0, n
        assert {x.variable.name for x in md.outputs} == set(OUTPUTS)
        assert v["tau1"].unit == "N.m" and v["x_est"].unit == "m" and v["criterion"].unit == "N"
        assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


def test_c_table_start_values_equal_the_xml(controller_fmu2, controller_fmu):
    md = read_model_description(str(controller_fmu2))
    inst = controller_fmu(2)
    inst.fmu.setupExperiment()
    inst.fmu.enterInitializationMode()
    for x in md.modelVariables:
        if x.causality in ("parameter", "input"):
            got = inst.get([x.name])[0]
            if x.type == "String":
                assert got in (b"", ""), x.name
            elif x.type == "Boolean":
                assert got == float(str(x.start).lower() in ("true", "1")), x.name
            else:
                assert got == float(x.start), x.name


@pytest.mark.parametrize("which,plat", [("controller_fmu2", "linux64"), ("controller_fmu3", "x86_64-linux")])
def test_archive_has_binary_sources_resources_and_documentation(request, which, plat):
    with zipfile.ZipFile(request.getfixturevalue(which)) as zf:
        names = set(zf.namelist())
        assert f"binaries/{plat}/FiveBarController.so" in names
        for rel in ["sources/controller/controller_step.c", "sources/controller/controller_model.h",
                    "sources/controller/controller_start.c", "sources/controller/estimators.c",
                    "sources/controller/estimator_ekf.c", "sources/controller/estimator_fused.c",
                    "sources/controller/laws.c", "sources/controller/reference.c", "sources/controller/laws.h",
                    "sources/core/fivebar_kinematics.c", "sources/core/fivebar_zmodel.c", "sources/model_variables.c"]:
            assert rel in names, rel
        repo = Path(__file__).resolve().parent.parent / "controller" / "data"
        for f in ("default_crossing.csv", "default_crossing.json", "default_crossing_wd.csv"):
            assert zf.read(f"resources/{f}") == (repo / f).read_bytes(), f
        doc = zf.read("documentation/index.html").decode()
    for x in FMUS["FiveBarController"].variables():
        assert f"<code>{x.name}</code>" in doc and html.escape(x.description) in doc, x.name
    assert "status 6" in doc and "Gauss-Seidel" in doc and "Full coordinates" not in doc  # its own model text


def test_controller_and_plant_run_together_in_libcosim(controller_fmu2, plant_fmu2):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    from fivebar.ssp import system

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=1_000_000)
    idx = {"plant": ex.add_local_slave(CosimLocalSlave(fmu_path=str(plant_fmu2), instance_name="plant")),
           "controller": ex.add_local_slave(CosimLocalSlave(fmu_path=str(controller_fmu2),
                                                            instance_name="controller"))}
    vrs = {k: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for k, i in idx.items()}
    for s, a, d, b in system.CONNECTIONS:
        ex.connect_real_variables(idx[s], vrs[s][a], idx[d], vrs[d][b])
    for name, val in (("init.x", 0.05), ("init.y", 0.125)):
        ex.real_initial_value(idx["plant"], vrs["plant"][name], val)
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    assert ex.simulate_until(target_time=300_000_000)  # 0.3 s: the robot has started to move
    x, y, x_des, y_des, err = (obs.last_real_values(idx[c], [vrs[c][n]])[0] for c, n in
                               (("plant", "x"), ("plant", "y"), ("controller", "x_des"), ("controller", "y_des"),
                                ("controller", "err")))
    (status,) = obs.last_integer_values(idx["controller"], [vrs["controller"]["status"]])
    # a Jacobi master: the plant at 0.3 s against the reference of the controller's last step (0.299 s)
    assert status == 0 and np.hypot(x - x_des, y - y_des) < 2e-4 and err < 1e-4
    assert np.hypot(x - 0.05, y - 0.125) > 3e-4
    assert ex.status().error_code == 0


def test_fmi_library_accepts_the_controller_model_description_without_complaint(controller_fmu2, capfd):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=1_000_000)
    ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(controller_fmu2), instance_name="c2"))
    out, err = capfd.readouterr()
    assert "[error]" not in out + err and "[warning]" not in out + err, out + err


@pytest.mark.skipif(not mingw_available(), reason=f"{MINGW_CC} not on PATH: no Windows binary to check")
@pytest.mark.parametrize("which,plat,version", [("controller_fmu2", "win64", 2),
                                                ("controller_fmu3", "x86_64-windows", 3)])
def test_windows_dll_exports_every_fmi_function(request, which, plat, version):
    from test_fmu_windows import fmi_function_names, pe_exports_and_imports

    with zipfile.ZipFile(request.getfixturevalue(which)) as zf:
        exports, imports = pe_exports_and_imports(zf.read(f"binaries/{plat}/FiveBarController.dll"))
    expected = fmi_function_names(version)
    assert expected <= exports, sorted(expected - exports)
    assert all(e.startswith(f"fmi{version}") for e in exports), sorted(exports)
    assert imports <= {"kernel32.dll", "msvcrt.dll"}, imports


@pytest.mark.parametrize("which,version", [("controller_fmu2", 2), ("controller_fmu3", 3)])
def test_source_fmu_without_binaries_compiles_with_fmpy_compile_and_gives_the_same_outputs(
        request, which, version, tmp_path, replay_fmu_fn):
    from fmpy import extract

    from fivebar.build_scripts.build import cmake_executable
    from conftest import ControllerFactory

    env = dict(os.environ)
    if shutil.which("cmake") is None:
        env["PATH"] = str(Path(cmake_executable()).parent) + os.pathsep + env.get("PATH", "")
    fmu = request.getfixturevalue(which)
    source_fmu = tmp_path / "FiveBarController.fmu"
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(source_fmu, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
    res = subprocess.run([sys.executable, "-m", "fmpy", "compile", "--all-warnings", "--warning-as-error",
                          str(source_fmu)], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "warning" not in res.stdout.lower() + res.stderr.lower()
    t = np.arange(200) * 1e-3
    from fivebar.plant import kinematics as kin
    q = kin.igm(params.dextar_like(), np.array([0.0505, 0.125]), (-1, 1))
    inputs = {"q11_meas": np.full(200, q[0]), "q21_meas": np.full(200, q[1])}
    outs = []
    for path, sub in ((fmu, "a"), (source_fmu, "b")):
        f = ControllerFactory({version: Path(extract(str(path), str(tmp_path / sub)))})
        try:
            outs.append(replay_fmu_fn(f(version), {}, t, inputs, 1e-3))
        finally:
            for inst in f.instances:
                inst.free()
    assert np.abs(outs[0]["tau1"]).max() > 1e-3  # it pulls the 0.5 mm offset back
    for k in OUTPUTS:
        assert np.array_equal(outs[0][k], outs[1][k]), k


@pytest.mark.parametrize("version", [2, 3])
def test_a_reset_instance_reuses_the_parsed_table_while_the_file_is_unchanged(controller_fmu, version, tmp_path):
    """The trajectory table (parsed at the first initialization: ~60k numbers, most of a campaign run's start)
    is kept across fmi2Reset while ref.file's bytes stay the same; a file rewritten between runs (same size,
    other numbers) is parsed again, and the new numbers are what the controller plays."""
    import shutil
    from fivebar.controller import trajectory as trj
    ref = tmp_path / "traj.csv"
    shutil.copy(trj.default_path("ts"), ref)
    inst = controller_fmu(version, logging_on=True)

    def init_and_x_des() -> tuple[int, float]:
        n0 = len(inst.messages)
        inst.initialize({"ref.file": str(ref)})
        loads = sum("ref.file: " in m and " rows, dt = " in m for _, _, m in inst.messages[n0:])
        return loads, inst.get(["x_des"])[0]

    first = init_and_x_des()
    inst.fmu.reset()
    again = init_and_x_des()
    assert first[0] == 1 and again == (0, first[1])  # not parsed again, the same reference
    text = ref.read_text().splitlines()
    row = text[1].split(",")
    assert row[1] == "0.05"
    row[1] = "0.06"  # the same size, x_d(0) 10 mm over
    ref.write_text("\n".join([text[0], ",".join(row)] + text[2:]) + "\n")
    inst.fmu.reset()
    changed = init_and_x_des()
    assert changed[0] == 1 and changed[1] == pytest.approx(first[1] + 0.01, abs=1e-12)
