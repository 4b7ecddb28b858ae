"""Shared pytest fixtures.

FMU fixtures (owner: the FMU build): the FMUs are built once per session by running `fivebar build`'s function
in-process; ``plant_fmu`` opens instances of the FMI 2 or FMI 3 plant with a logger that records every message.
Other fixture groups may be appended below their own heading.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import pytest

# ---------------------------------------------------------------------------------------------- FMU fixtures


@pytest.fixture(scope="session")
def fmu_build():
    """Build (incrementally) every FMU, the core library and the bench driver; returns the BuildResult."""
    from fivebar.build_scripts.build import build

    return build()


@pytest.fixture(scope="session")
def plant_fmu2(fmu_build) -> Path:
    return fmu_build.fmus["FiveBarPlant"]


@pytest.fixture(scope="session")
def plant_fmu3(fmu_build) -> Path:
    return fmu_build.fmus["fmi3/FiveBarPlant"]


@pytest.fixture(scope="session")
def core_lib(fmu_build) -> Path:
    return fmu_build.core_library


@dataclass
class PlantInstance:
    """One instance of the plant FMU (FMI 2 or 3) driven through fmpy, with its log recorded."""

    version: int
    fmu: object
    vrs: dict[str, int]
    types: dict[str, str]
    messages: list[tuple[int, str, str]] = field(default_factory=list)  # (status, category, message)
    _keep: list = field(default_factory=list)
    t: float = 0.0
    freed: bool = False

    def set(self, **values: float) -> None:
        """Set variables by name (dots in names: pass a dict through set_values)."""
        self.set_values(values)

    def set_values(self, values: dict[str, float]) -> None:
        for name, v in values.items():
            vr, ty = [self.vrs[name]], self.types[name]
            if ty == "Float64":
                (self.fmu.setReal if self.version == 2 else self.fmu.setFloat64)(vr, [float(v)])
            else:
                (self.fmu.setInteger if self.version == 2 else self.fmu.setInt32)(vr, [int(v)])

    def get(self, names: Iterable[str]) -> list[float]:
        out = []
        for name in names:
            vr, ty = [self.vrs[name]], self.types[name]
            if ty == "Float64":
                out.append((self.fmu.getReal if self.version == 2 else self.fmu.getFloat64)(vr)[0])
            else:
                out.append(float((self.fmu.getInteger if self.version == 2 else self.fmu.getInt32)(vr)[0]))
        return out

    def initialize(self, start_values: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        if self.version == 2:
            self.fmu.setupExperiment(startTime=start_time)
            self.set_values(start_values or {})
            self.fmu.enterInitializationMode()
        else:
            self.set_values(start_values or {})
            self.fmu.enterInitializationMode(startTime=start_time)
        self.fmu.exitInitializationMode()
        self.t = start_time

    def step(self, h: float) -> None:
        self.fmu.doStep(self.t, h)
        self.t += h

    def errors(self) -> list[str]:
        return [m for s, _, m in self.messages if s >= 3]

    def free(self) -> None:
        if not self.freed:
            self.freed = True
            self.fmu.freeInstance()


def fmi2_callbacks(log: Callable[[int, str, str], None] | None = None, allocate: Callable | None = None,
                   release: Callable | None = None):
    """The FMI 2 importer's callbacks (``fmi2CallbackFunctions``) for fmpy's ``FMU2Slave.instantiate``: every
    message to ``log(status, category, message)`` (dropped without one), memory from ``allocate(n, size)`` and
    back to ``release(p)`` (fmpy's calloc and free unless given: a test that counts allocations passes its own).
    Keep the returned struct as long as the instance lives: it holds the ctypes callbacks."""
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)

    def logger(env, instance, status, category, message):
        if log is not None:
            log(status, category.decode(), message.decode())

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(allocate or calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(release or free)
    return cb


@pytest.fixture(scope="session")
def fmi2_callbacks_fn():
    """``fmi2_callbacks(log=None, allocate=None, release=None) -> fmi2CallbackFunctions`` (see fmi2_callbacks)."""
    return fmi2_callbacks


class PlantFactory:
    """Opens instances of an extracted plant FMU; closes them at teardown."""

    def __init__(self, unzipdirs: dict[int, Path]):
        from fmpy import read_model_description

        self.unzipdirs = unzipdirs
        self.md = {v: read_model_description(d) for v, d in unzipdirs.items()}
        self.instances: list[PlantInstance] = []

    def __call__(self, version: int = 2, logging_on: bool = False, name: str = "plant") -> PlantInstance:
        md = self.md[version]
        vrs = {v.name: v.valueReference for v in md.modelVariables}
        types = {v.name: ("Float64" if v.type in ("Real", "Float64") else "Int32") for v in md.modelVariables}
        if version == 2:
            from fmpy.fmi2 import FMU2Slave

            fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(self.unzipdirs[2]),
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            inst = PlantInstance(2, fmu, vrs, types)
            cb = fmi2_callbacks(lambda status, category, message: inst.messages.append((status, category, message)))
            inst._keep.append(cb)
            fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        else:
            from fmpy.fmi3 import FMU3Slave

            fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(self.unzipdirs[3]),
                            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            inst = PlantInstance(3, fmu, vrs, types)

            def log3(env, status, category, message):
                inst.messages.append((status, category.decode(), message.decode()))

            inst._keep.append(log3)
            fmu.instantiate(loggingOn=logging_on, logMessage=log3)
        self.instances.append(inst)
        return inst


@pytest.fixture(scope="session")
def plant_unzipdirs(plant_fmu2, plant_fmu3, tmp_path_factory) -> dict[int, Path]:
    from fmpy import extract

    return {2: Path(extract(str(plant_fmu2), str(tmp_path_factory.mktemp("plant2")))),
            3: Path(extract(str(plant_fmu3), str(tmp_path_factory.mktemp("plant3"))))}


@pytest.fixture
def plant_fmu(plant_unzipdirs):
    """Factory: ``plant_fmu(version=2, logging_on=False) -> PlantInstance``; instances are freed at teardown."""
    factory = PlantFactory(plant_unzipdirs)
    yield factory
    for inst in factory.instances:
        inst.free()


PLANT_OUTPUTS = ("q11", "q21", "dq11", "dq21", "x", "y", "vx", "vy", "p1", "p2", "kappa", "assembly_mode",
                 "constraint_error", "energy")


def run_plant(inst: PlantInstance, start_values: dict[str, float], t_end: float, comm_step: float,
              tau_of_t: Callable[[float], tuple[float, float]] | None = None,
              outputs: Iterable[str] = PLANT_OUTPUTS) -> dict[str, np.ndarray]:
    """Initialize, then step to t_end; tau_of_t sampled at each step's start and held (as the reference)."""
    outputs = tuple(outputs)
    inst.initialize(start_values)
    rows = {k: [] for k in ("time",) + outputs}

    def record():
        rows["time"].append(inst.t)
        for k, v in zip(outputs, inst.get(outputs)):
            rows[k].append(v)

    record()
    n = max(0, math.ceil(t_end / comm_step - 1e-9))
    for k in range(n):
        t = k * comm_step
        if tau_of_t is not None:
            inst.set(tau1=tau_of_t(t)[0], tau2=tau_of_t(t)[1])
        inst.fmu.doStep(t, comm_step)
        inst.t = (k + 1) * comm_step
        record()
    return {k: np.asarray(v) for k, v in rows.items()}


@pytest.fixture(scope="session")
def fivebar_core(core_lib):
    """The C core (build/lib/libfivebar_core.so) through ctypes."""
    return ctypes.CDLL(str(core_lib))


@pytest.fixture(scope="session")
def run_plant_fn():
    """``run_plant(inst, start_values, t_end, comm_step, tau_of_t=None, outputs=PLANT_OUTPUTS)``."""
    return run_plant


# The suite's own temp folder and RAM disk (TMPDIR and FIVEBAR_RAM_DIR, inherited by every command a test runs):
# at the end of the session they must be empty, whatever else runs on the machine meanwhile. pytest's tmp_path
# folders stay in the real temp folder (PYTEST_DEBUG_TEMPROOT), where pytest keeps the last three sessions'.
def _remove_those_of_ended_sessions(*bases: Path) -> None:
    """A session killed before its end (SIGKILL, a CI timeout) cannot remove its folders: they carry its pid,
    and the next session removes those whose process is gone."""
    import os
    import re
    import shutil
    for base in bases:
        for p in base.glob("pytest-fivebar-*-*-*"):
            m = re.fullmatch(r"pytest-fivebar-(?:tmp|shm)-(\d+)-.+", p.name)
            if not m:
                continue
            try:
                os.kill(int(m.group(1)), 0)
            except ProcessLookupError:
                shutil.rmtree(p, ignore_errors=True)
            except PermissionError:  # alive, another user's
                pass


def _private_temp_roots() -> tuple[Path, Path]:
    import os
    import tempfile

    real = Path(tempfile.gettempdir())
    os.environ.setdefault("PYTEST_DEBUG_TEMPROOT", str(real))
    shm_base = Path("/dev/shm") if Path("/dev/shm").is_dir() else real
    _remove_those_of_ended_sessions(real, shm_base)
    tmp = Path(tempfile.mkdtemp(prefix=f"pytest-fivebar-tmp-{os.getpid()}-", dir=real))
    ram = Path(tempfile.mkdtemp(prefix=f"pytest-fivebar-shm-{os.getpid()}-", dir=shm_base))
    os.environ["TMPDIR"], os.environ["FIVEBAR_RAM_DIR"] = str(tmp), str(ram)
    tempfile.tempdir = str(tmp)
    return tmp, ram


_SUITE_TMP, _SUITE_RAM = _private_temp_roots()


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    """Fail the session if the suite's temp folder or RAM disk holds anything the project left that nobody owns
    (what an owner still holds goes now, as it would at the end of the process); then remove both."""
    import gc
    import shutil

    from fivebar.controller import tempdirs
    gc.collect()
    tempdirs.release_all()
    left = sorted(str(p) for root in (_SUITE_TMP, _SUITE_RAM) for p in root.iterdir())
    for root in (_SUITE_TMP, _SUITE_RAM):
        shutil.rmtree(root, ignore_errors=True)
    if left:
        msg = f"the suite left {len(left)} file(s) or folder(s) behind: " + ", ".join(left[:10])
        tr = session.config.pluginmanager.get_plugin("terminalreporter")
        (tr.write_line(msg, red=True) if tr is not None else print(msg))
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_report_header(config):
    """Say up front whether the FMUs' Windows binaries are built (and so checked) on this machine."""
    from fivebar.build_scripts.build import MINGW_CC, mingw_available

    if mingw_available():
        lines = [f"FMU Windows binaries: built with {MINGW_CC}"]
    else:
        lines = [f"FMU Windows binaries: not built ({MINGW_CC} not on PATH); tests/test_fmu_windows.py is skipped"]
    for name in FOREIGN_TOOLS:
        path = foreign_tool_path(name)
        lines.append(f"foreign tool {name}: {path}" + ("" if path.is_file() else " MISSING: its tests are skipped"))
    return lines


# ---------------------------------------------------------------------------------------------- controller FMU fixtures
# (owner: the controller FMU) ``controller_fmu`` opens instances of the FMI 2 or 3 FiveBarController; replay helpers.


@pytest.fixture(scope="session")
def controller_fmu2(fmu_build) -> Path:
    return fmu_build.fmus["FiveBarController"]


@pytest.fixture(scope="session")
def controller_fmu3(fmu_build) -> Path:
    return fmu_build.fmus["fmi3/FiveBarController"]


@dataclass
class ControllerInstance(PlantInstance):
    """One FiveBarController instance (FMI 2 or 3) through fmpy: Float64, Int32, Boolean and String by name."""

    def set_values(self, values: dict[str, object]) -> None:
        f, v2 = self.fmu, self.version == 2
        for name, v in values.items():
            vr, ty = [self.vrs[name]], self.types[name]
            if ty == "Float64":
                (f.setReal if v2 else f.setFloat64)(vr, [float(v)])
            elif ty == "Int32":
                (f.setInteger if v2 else f.setInt32)(vr, [int(v)])
            elif ty == "Boolean":
                f.setBoolean(vr, [bool(v)])
            else:
                f.setString(vr, [str(v)])

    def get(self, names: Iterable[str]) -> list:
        f, v2 = self.fmu, self.version == 2
        out = []
        for name in names:
            vr, ty = [self.vrs[name]], self.types[name]
            if ty == "Float64":
                out.append((f.getReal if v2 else f.getFloat64)(vr)[0])
            elif ty == "Int32":
                out.append(float((f.getInteger if v2 else f.getInt32)(vr)[0]))
            elif ty == "Boolean":
                out.append(float(f.getBoolean(vr)[0]))
            else:
                out.append(f.getString(vr)[0])
        return out


_TYPES = {"Real": "Float64", "Float64": "Float64", "Integer": "Int32", "Int32": "Int32", "Boolean": "Boolean",
          "String": "String"}


class ControllerFactory(PlantFactory):
    """Opens instances of an extracted controller FMU (same callbacks as the plant's); closes them at teardown."""

    def __call__(self, version: int = 2, logging_on: bool = False, name: str = "controller") -> ControllerInstance:
        inst = super().__call__(version, logging_on, name)
        md = self.md[version]
        c = ControllerInstance(inst.version, inst.fmu, inst.vrs, {v.name: _TYPES[v.type] for v in md.modelVariables},
                               inst.messages, inst._keep)
        # the plant factory's logger appends to inst.messages, which c shares
        self.instances[-1] = c
        return c


@pytest.fixture(scope="session")
def controller_unzipdirs(controller_fmu2, controller_fmu3, tmp_path_factory) -> dict[int, Path]:
    from fmpy import extract

    return {2: Path(extract(str(controller_fmu2), str(tmp_path_factory.mktemp("controller2")))),
            3: Path(extract(str(controller_fmu3), str(tmp_path_factory.mktemp("controller3"))))}


@pytest.fixture
def controller_fmu(controller_unzipdirs):
    """Factory: ``controller_fmu(version=2, logging_on=False) -> ControllerInstance``; freed at teardown."""
    factory = ControllerFactory(controller_unzipdirs)
    yield factory
    for inst in factory.instances:
        inst.free()


# the controller's inputs and outputs as the Python reference names them (one list)
from fivebar.controller.python_controller import INPUTS as CONTROLLER_INPUTS, OUTPUTS as CONTROLLER_OUTPUTS  # noqa: E402


def replay_fmu(inst: ControllerInstance, params: dict[str, object], t: np.ndarray, inputs: dict[str, np.ndarray],
               H: float) -> dict[str, np.ndarray]:
    """The FMU twin of controller.python_controller.replay: initialize with params, feed the logged inputs
    (arrays by input name, sampled at t), doStep(t_k, H), read every output after each step."""
    inst.initialize(params, start_time=float(t[0]))
    out = {k: np.zeros(len(t)) for k in CONTROLLER_OUTPUTS}
    names = [k for k in CONTROLLER_INPUTS if k in inputs]
    for k, tk in enumerate(t):
        inst.set_values({n: float(inputs[n][k]) for n in names})
        inst.fmu.doStep(float(tk), H)
        for n, v in zip(CONTROLLER_OUTPUTS, inst.get(CONTROLLER_OUTPUTS)):
            out[n][k] = v
    return out


@pytest.fixture(scope="session")
def replay_fmu_fn():
    """``replay_fmu(inst, params, t, inputs, H) -> outputs by name`` (see replay_fmu)."""
    return replay_fmu


# ---------------------------------------------------------------------------------------------- foreign tools
# (owner: foreign-tool conformance, issue 12) FMUChecker, fmusim and OMSimulator, built from their public sources
# (../shared/tools/README.md). Each path: its own environment variable, else $FIVEBAR_TOOLS_BIN/<binary>, else
# <repo>/../shared/tools/bin/<binary>. A missing tool skips its tests with the path and the variables to set
# (.ci/run sets FIVEBAR_TOOLS_BIN, so CI never skips them).

FOREIGN_TOOLS = {  # name -> (environment variable, binary)
    "fmuCheck": ("FIVEBAR_FMUCHECK", "fmuCheck.linux64"),
    "fmusim": ("FIVEBAR_FMUSIM", "fmusim"),
    "OMSimulator": ("FIVEBAR_OMSIMULATOR", "OMSimulator"),
}


def foreign_tool_path(name: str) -> Path:
    """Where the tool is looked for (it may not exist)."""
    import os
    env, binary = FOREIGN_TOOLS[name]
    if os.environ.get(env):
        return Path(os.environ[env])
    root = Path(__file__).resolve().parent.parent
    return Path(os.environ.get("FIVEBAR_TOOLS_BIN") or root.parent / "shared" / "tools" / "bin") / binary


def foreign_tool(name: str) -> Path:
    """The tool's path, or skip the calling test saying where it was looked for."""
    import os
    path = foreign_tool_path(name)
    if not (path.is_file() and os.access(path, os.X_OK)):
        env = FOREIGN_TOOLS[name][0]
        pytest.skip(f"{name} not found at {path} (set {env} or FIVEBAR_TOOLS_BIN; .ci/run does)")
    return path


@pytest.fixture(scope="session")
def foreign_tool_fn():
    """``foreign_tool(name) -> Path`` for name in fmuCheck, fmusim, OMSimulator (skips when absent)."""
    return foreign_tool
