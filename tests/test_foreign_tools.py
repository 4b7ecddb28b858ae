"""The FMUs and the .ssp, unchanged, in three importers this project did not write (../shared/tools/README.md):
FMUChecker (FMI Library 2.0.3), the Reference-FMUs' fmusim 0.0.39 and OMSimulator v3.0.0-114.

OMSimulator's FixedStepMaster is a Jacobi master that exchanges the initial outputs before the first step, as
our master with --master jacobi does: the same arithmetic on the same values, so the plant's trajectory must
agree to round-off. Measured: 5e-12 m (x and y over the 4.8 s scenario; its CSV prints 12 significant digits).
We require 1e-9 m, the tolerance libcosim meets in tests/test_ssp.py: far below the 0.1 mm settling tolerance and
the ~3e-5 m tracking error, so any difference in wiring, parameters, initialization or delay (one step of delay
moves the end effector by ~7e-5 m) fails it.
"""

from __future__ import annotations

import csv
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.ssp import system
from fivebar.ssp.scenario import Scenario

SC = Scenario()
T_END = SC.t_end  # 4.8 s
H = SC.step
AGREE_TOL = 1e-9  # m, OMSimulator vs our Jacobi master (module docstring)
Q0 = kin.igm(params.dextar_like(), tuple(SC.meta["start"]), tuple(int(w) for w in SC.meta["working_modes"]))


def _run(cmd: list, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _read_csv(path: Path, prefix: str = "") -> dict[str, np.ndarray]:
    """Columns by name (prefix stripped); rows with a repeated time keep the last one (OMSimulator writes the
    values before and after each step at the same time)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    names = [h.strip().strip('"').removeprefix(prefix) for h in rows[0]]
    data = np.array([[float(x) for x in r] for r in rows[1:] if r])
    t = data[:, 0]
    data = data[np.r_[t[1:] != t[:-1], True]]
    return {n: data[:, i] for i, n in enumerate(names)}


# ---------------------------------------------------------------------------------------------- FMUChecker

@pytest.mark.parametrize("which", ["plant_fmu2", "controller_fmu2"])
def test_fmuchecker_reports_no_warning_and_no_error_over_the_scenario(request, which, foreign_tool_fn, tmp_path):
    exe = foreign_tool_fn("fmuCheck")
    fmu = request.getfixturevalue(which)
    r = _run([exe, "-k", "cs", "-s", T_END, "-h", H, "-o", tmp_path / "out.csv", fmu], tmp_path)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-2000:]
    assert re.search(r"^\s*0 Warning\(s\)", log, re.M) and re.search(r"^\s*0 Error\(s\)", log, re.M), log[-2000:]
    assert "0 warning(s) and error(s)" in log, [ln for ln in log.splitlines() if "Warning" in ln or "Error" in ln]
    out = _read_csv(tmp_path / "out.csv")
    assert out["time"][-1] == pytest.approx(T_END)  # it simulated the whole scenario


# ---------------------------------------------------------------------------------------------- fmusim

# The plant: a free motion under a small constant torque. The controller: a consistent but frozen measurement
# while the reference moves, so its EKF diverges at 0.344 s (status 4, a fault): ctrl.warn_on_fault = false lets
# fmusim, which stops at any Warning, run on (test_fmusim_stops_at_a_fault_unless_told_otherwise).
FMUSIM_START = {"FiveBarPlant": {"tau1": 0.02, "tau2": -0.01},
                "FiveBarController": {"q11_meas": Q0[0], "q21_meas": Q0[1], "ctrl.warn_on_fault": "false"}}


def _fmusim(exe: Path, fmu: Path, out: Path, model: str, **override) -> subprocess.CompletedProcess:
    cmd = [exe, "--interface-type", "cs", "--stop-time", T_END, "--output-interval", H, "--output-file", out]
    for name, value in {**FMUSIM_START[model], **override}.items():
        cmd += ["--start-value", name, value if isinstance(value, str) else repr(float(value))]
    return _run(cmd + [fmu], out.parent)


@pytest.mark.parametrize("model", ["FiveBarPlant", "FiveBarController"])
def test_fmusim_runs_each_fmu_standalone_and_fmi2_and_fmi3_agree(model, fmu_build, foreign_tool_fn, tmp_path):
    exe = foreign_tool_fn("fmusim")
    res = {}
    for key in (model, f"fmi3/{model}"):
        out = tmp_path / f"{key.replace('/', '_')}.csv"
        r = _fmusim(exe, fmu_build.fmus[key], out, model)
        assert r.returncode == 0, (key, (r.stdout + r.stderr)[-2000:])
        res[key] = _read_csv(out)
        assert res[key]["time"][-1] == pytest.approx(T_END), key
    a, b = res[model], res[f"fmi3/{model}"]
    common = sorted(set(a) & set(b) - {"time"})
    assert len(common) >= 10 and len(a["time"]) == len(b["time"])
    for name in common:  # one C model behind both FMI layers: identical numbers
        assert np.array_equal(a[name], b[name]), name
    moving = "x" if model == "FiveBarPlant" else "tau1"
    assert np.ptp(a[moving]) > 1e-4  # not a trivial constant run
    if model == "FiveBarController":  # controls from the first step, then the frozen measurement is a fault
        assert a["status"][1] == 0 and a["status"][-1] == 4


def test_fmusim_stops_at_a_fault_unless_told_otherwise(fmu_build, foreign_tool_fn, tmp_path):
    """fmusim ends a run at the first doStep that returns Warning (rc 1): with the default
    ctrl.warn_on_fault = true a fault stops it there, with false it runs to the end."""
    exe = foreign_tool_fn("fmusim")
    for key in ("FiveBarController", "fmi3/FiveBarController"):
        stop = _fmusim(exe, fmu_build.fmus[key], tmp_path / "warn.csv", "FiveBarController",
                       **{"ctrl.warn_on_fault": "true"})
        assert stop.returncode == 1, key
        run = _fmusim(exe, fmu_build.fmus[key], tmp_path / "ok.csv", "FiveBarController")
        assert run.returncode == 0, key


def test_fmusim_runs_the_waiting_controller_to_the_end(fmu_build, foreign_tool_fn, tmp_path):
    """No input at all (q_meas = 0): the controller waits for a consistent measurement, which is no reason to
    stop (it used to return Warning, and fmusim stopped at the first step with rc 1)."""
    exe = foreign_tool_fn("fmusim")
    out = tmp_path / "wait.csv"
    r = _run([exe, "--interface-type", "cs", "--stop-time", 0.1, "--output-interval", H, "--output-file", out,
              fmu_build.fmus["FiveBarController"]], tmp_path)
    assert r.returncode == 0, (r.stdout + r.stderr)[-2000:]
    c = _read_csv(out)
    assert c["time"][-1] == pytest.approx(0.1) and (c["status"][1:] == 6).all() and (c["tau1"] == 0).all()


# ---------------------------------------------------------------------------------------------- OMSimulator

@pytest.fixture(scope="module")
def shipped_ssp(fmu_build) -> Path:
    """build/ssp/FiveBarCrossing.ssp, as `fivebar build` ships it."""
    from fivebar.ssp.fmus import build_system_ssp
    return build_system_ssp()


def _omsimulator(exe: Path, ssp: Path, out: Path, stop: float, *extra: str) -> subprocess.CompletedProcess:
    r = _run([exe, f"--stopTime={stop!r}", f"--resultFile={out}", *extra, ssp], out.parent)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-3000:]
    errors = [ln for ln in log.splitlines() if ln.lstrip().lower().startswith(("error", "warning"))]
    assert errors == [], errors
    assert "Alg. loop" not in log  # the InitialUnknowns dependencies leave no loop at initialization
    return r


def _oms_prefix() -> str:
    return "FiveBarCrossing.FiveBarCrossing."


def _oms_result(got: dict[str, np.ndarray], step: float):
    """OMSimulator's CSV columns (``_read_csv``) as a RunResult on our time base: it writes at t_k+1 the
    controller's outputs of doStep(t_k), which are of time t_k (design section 7), so the controller's columns go
    one row back and the last row goes (read as written, x_des lags the plant by one step: +0.1 mm at 0.1 m/s)."""
    from fivebar.ssp.master import RunResult
    n = len(got["time"]) - 1
    rows = {k: (v[1:] if k.startswith("controller.") else v[:n]) for k, v in got.items() if k != "time"}
    return RunResult(got["time"][:n], rows, {}, 0.0, "OMSimulator", step)


@pytest.fixture(scope="module")
def oms_run(shipped_ssp, tmp_path_factory):
    from conftest import foreign_tool
    exe = foreign_tool("OMSimulator")
    d = tmp_path_factory.mktemp("oms")
    before = shipped_ssp.read_bytes()
    _omsimulator(exe, shipped_ssp, d / "run.csv", T_END)
    assert shipped_ssp.read_bytes() == before  # run unchanged
    return _read_csv(d / "run.csv", _oms_prefix())


def test_omsimulator_runs_the_shipped_ssp_and_crosses_as_planned(oms_run):
    from fivebar.ssp.run import judge
    t = oms_run["time"]
    assert t[-1] == pytest.approx(T_END) and np.allclose(np.diff(t), H)
    result = _oms_result(oms_run, H)
    m = judge(result, SC.with_(master="jacobi"))
    assert m.crossed, m.reason
    assert m.mode_sequence == SC.planned_modes and len(m.flip_times) == len(SC.meta["crossings"])
    assert m.peak_error < 2e-4  # the reference is the start pose from t = 0 (outputs after initialization)


def test_omsimulator_agrees_with_our_jacobi_master(oms_run, shipped_ssp):
    from fivebar.ssp.master import CoSimulation
    sim = CoSimulation.from_ssp(shipped_ssp, master="jacobi")
    try:
        ours = sim.run(T_END, H)
    finally:
        sim.close()
    k = np.rint(oms_run["time"] / H).astype(int)
    sel = k < len(ours.time)
    assert sel.sum() == len(ours.time)
    for name in ("x", "y", "kappa", "q11", "q21"):
        diff = np.abs(oms_run[f"plant.{name}"][sel] - ours[f"plant.{name}"][k[sel]]).max()
        assert diff < AGREE_TOL, (name, diff)


def test_an_edited_parameter_set_reaches_both_components_in_omsimulator(shipped_ssp, foreign_tool_fn, tmp_path):
    """Edit ee.m (a shared model parameter: it is in both components' sets) and one parameter of each side only;
    every value of both sets must reach its component (OMSimulator used to stop applying a set at the first
    name its component lacked)."""
    from fivebar.ssp.ssp_builder import read_ssp, ssv_name
    exe = foreign_tool_fn("OMSimulator")
    edits = {system.PLANT: {"ee.m": 0.08, "solver.h_max": 5e-5}, system.CONTROLLER: {"ee.m": 0.08, "ctrl.Kp": 800.0}}
    edited = tmp_path / "edited.ssp"
    with zipfile.ZipFile(shipped_ssp) as zin, zipfile.ZipFile(edited, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item)
            for comp, vals in edits.items():
                if item.filename == f"resources/{ssv_name(comp)}":
                    text = data.decode()
                    for name, value in vals.items():
                        text, n = re.subn(rf'(name="{re.escape(name)}"><ssv:Real value=")[^"]*"',
                                          rf'\g<1>{value!r}"', text)
                        assert n == 1, (comp, name)
                    data = text.encode()
            zout.writestr(item, data)
    spec = read_ssp(edited)
    try:
        expected = spec.parameters
    finally:
        shutil.rmtree(spec.tmpdir, ignore_errors=True)
    for comp, vals in edits.items():
        for name, value in vals.items():
            assert expected[comp][name] == value
    _omsimulator(exe, edited, tmp_path / "p.csv", 0.01, "--addParametersToCSV=true")
    got = _read_csv(tmp_path / "p.csv", _oms_prefix())
    checked = 0
    for comp, values in expected.items():
        for name, value in values.items():
            if isinstance(value, str):
                continue  # OMSimulator does not store String parameters in the CSV
            assert got[f"{comp}.{name}"][0] == pytest.approx(float(value), rel=1e-11, abs=0.0), (comp, name)
            checked += 1
    assert checked == sum(len(v) for v in expected.values()) and checked > 40
    assert got["plant.ee.m"][0] == got["controller.ee.m"][0] == 0.08


def test_a_missing_tool_skips_with_its_path_and_the_variable_to_set(monkeypatch, tmp_path):
    from conftest import foreign_tool, foreign_tool_path
    monkeypatch.setenv("FIVEBAR_TOOLS_BIN", str(tmp_path))
    assert foreign_tool_path("fmusim") == tmp_path / "fmusim"
    monkeypatch.setenv("FIVEBAR_FMUSIM", str(tmp_path / "nowhere" / "fmusim"))
    with pytest.raises(pytest.skip.Exception, match=r"fmusim not found at .*nowhere/fmusim \(set FIVEBAR_FMUSIM"):
        foreign_tool("fmusim")


@pytest.mark.parametrize("key", ["FiveBarPlant", "FiveBarController", "fmi3/FiveBarPlant", "fmi3/FiveBarController"])
def test_omsimulator_runs_each_fmu_alone_to_the_end(key, fmu_build, foreign_tool_fn, tmp_path):
    """Alone, the controller has no measurement: it waits (status 6) the whole run, which does not stop
    OMSimulator (it used to: the waiting doStep returned Warning, "fmi2_doStep failed")."""
    exe = foreign_tool_fn("OMSimulator")
    fmu = fmu_build.fmus[key]
    _omsimulator(exe, fmu, tmp_path / "alone.csv", T_END)
    got = _read_csv(tmp_path / "alone.csv")
    assert got["time"][-1] == pytest.approx(T_END)
    status = [v for k, v in got.items() if k.split(".")[-1] == "status"]
    if "Controller" in key:
        assert len(status) == 1 and (status[0][1:] == 6).all()
