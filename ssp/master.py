"""The project's co-simulation master: the plant and controller FMUs (FMI 2.0 CS) through FMPy.

Timing (design section 7): the controller samples its inputs at t_k and holds tau_k over [t_k, t_k+1).
- ``gauss-seidel`` (default): controller first, then the plant with the tau_k just computed, so tau_k drives the
  plant over the same step, as on the real robot where the drive applies a torque right after it is computed.
- ``jacobi``: both FMUs are stepped on the values exchanged at t_k, so the plant sees tau_(k-1): one step of
  delay, as in libcosim and ``fmpy.ssp.simulate_ssp``.

Values are moved through the FMUs' raw ``fmi2GetReal``/``fmi2SetReal`` with preallocated ctypes arrays: the
FMPy convenience wrappers build new arrays on every call, which would cost more than the models themselves.
"""

from __future__ import annotations

import ctypes
import shutil
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np
from fmpy.fmi1 import FMICallException

from fivebar.controller.fmu_instance import (FmuError, FmuInstance, InitializationRefused, UnknownVariable,  # noqa: F401
                                     UnsupportedFmu, ValueRefused)
from fivebar.ssp import system

MASTERS = ("gauss-seidel", "jacobi")


# The wrapper's errors under the names the master documents: one error type per failure, wherever the FMU runs.
CoSimulationError = FmuError
ParameterRefused = ValueRefused


# A plant step the plant discards is redone as two halves with the same inputs, nested at most this many times
# (step / 64); fmu_src/tools/cosim_driver.h's FBC_MAX_HALVINGS, the C engine's (a test keeps them equal).
MAX_HALVINGS = 6


def _do_step(comp: "Component", t: float, h: float) -> int:
    """fmi2DoStep's status (FMPy raises above fmi2Warning; the master decides what a status means)."""
    try:
        return comp.fmu.fmi2DoStep(comp.fmu.component, t, h, 1)
    except FMICallException as exc:
        return exc.status


class PlantDiscarded(CoSimulationError):
    """The plant discarded a step even at step / 2^MAX_HALVINGS: the controller drove it where its DAE cannot be
    integrated (a singular KKT matrix, a non-finite state). A control failure, not an infrastructure error."""

    def __init__(self, t: float, reason: str):
        super().__init__(f"plant: doStep at t={t:.9g} discarded after {MAX_HALVINGS} halvings of the step: {reason}")
        self.t, self.reason = t, reason


@dataclass
class Component:
    """One FMU instance (``controller.fmu_instance``) with the master's output buffers for its raw calls."""

    name: str
    fmu_path: Path
    debug: bool | None = None  # every log category and message; None: the process's (`fivebar --debug`)

    def __post_init__(self) -> None:
        self.fmu_path = Path(self.fmu_path)
        self.instance = FmuInstance(self.fmu_path, self.name, debug=self.debug, runner="the master")
        self.md, self.variables, self.fmu = self.instance.md, self.instance.variables, self.instance.fmu
        self._unzip = self.instance.unzipdir
        self.outputs = [v.name for v in self.md.modelVariables
                        if v.causality == "output" and v.type == "Real"]
        self._out_vr = (ctypes.c_uint * len(self.outputs))(*[self.variables[n].valueReference for n in self.outputs])
        self._out_val = (ctypes.c_double * len(self.outputs))()
        # Integer outputs (the controller's status, assembly modes) are recorded too: the verdict needs status.
        self.int_outputs = [v.name for v in self.md.modelVariables
                            if v.causality == "output" and v.type in ("Integer", "Enumeration")]
        self._iout_vr = (ctypes.c_uint * len(self.int_outputs))(
            *[self.variables[n].valueReference for n in self.int_outputs])
        self._iout_val = (ctypes.c_int * len(self.int_outputs))()

    @property
    def log(self):
        return self.instance.log

    def last_error(self) -> str:
        return self.log.reason()

    def variable(self, name: str):
        """The model variable called ``name``; UnknownVariable names the closest ones."""
        return self.instance.variable(name)

    def call(self, what: str, fn: Callable, *args):
        return self.instance.call(what, fn, *args)

    def set(self, values: Mapping[str, object]) -> None:
        """Set variables by name, each with the setter of its type."""
        self.instance.set(values)

    def get(self, name: str):
        return self.instance.get(name)

    def initialize(self, parameters: Mapping[str, object], start: float, stop: float | None) -> None:
        self.instance.initialize(start, stop, parameters)

    def read_outputs(self) -> np.ndarray:
        st = self.fmu.fmi2GetReal(self.fmu.component, self._out_vr, len(self.outputs), self._out_val)
        if st > 1:
            raise CoSimulationError(f"{self.name}: fmi2GetReal failed: {self.last_error()}")
        vals = np.frombuffer(self._out_val, dtype=np.float64).copy()
        if self.int_outputs:
            st = self.fmu.fmi2GetInteger(self.fmu.component, self._iout_vr, len(self.int_outputs), self._iout_val)
            if st > 1:
                raise CoSimulationError(f"{self.name}: fmi2GetInteger failed: {self.last_error()}")
            vals = np.concatenate((vals, np.frombuffer(self._iout_val, dtype=np.int32)))
        return vals

    def reset(self) -> None:
        self.instance.reset()

    def close(self) -> None:
        self.instance.close()


_LINK_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer"}


def connection_type(src_var, dst_var, where: str) -> str:
    """'Real' or 'Integer': the type a connection carries (both ends must agree; Booleans and Strings are not
    connected in this system)."""
    a, b = _LINK_TYPES.get(src_var.type), _LINK_TYPES.get(dst_var.type)
    if a is None or a != b:
        raise ValueError(f"connection {where}: {src_var.name} is {src_var.type}, {dst_var.name} is {dst_var.type} "
                         "(a connection joins two Reals or two Integers)")
    return a


class _Link:
    """A fixed set of connections from one component's outputs to another's inputs, Reals and Integers each
    moved with their own FMI call."""

    def __init__(self, src: Component, dst: Component, pairs: Iterable[tuple[str, str]]):
        pairs = list(pairs)
        self.src, self.dst = src, dst
        self.names = pairs
        kinds = [connection_type(src.variable(a), dst.variable(b), f"{src.name}.{a} -> {dst.name}.{b}")
                 for a, b in pairs]
        real = [p for p, k in zip(pairs, kinds) if k == "Real"]
        ints = [p for p, k in zip(pairs, kinds) if k == "Integer"]
        self.n_real, self.n_int = len(real), len(ints)
        self.src_vr = (ctypes.c_uint * len(real))(*[src.variables[a].valueReference for a, _ in real])
        self.dst_vr = (ctypes.c_uint * len(real))(*[dst.variables[b].valueReference for _, b in real])
        self.buf = (ctypes.c_double * len(real))()
        self.src_ivr = (ctypes.c_uint * len(ints))(*[src.variables[a].valueReference for a, _ in ints])
        self.dst_ivr = (ctypes.c_uint * len(ints))(*[dst.variables[b].valueReference for _, b in ints])
        self.ibuf = (ctypes.c_int * len(ints))()

    def read(self) -> None:
        f = self.src.fmu
        if self.n_real and f.fmi2GetReal(f.component, self.src_vr, self.n_real, self.buf) > 1:
            raise CoSimulationError(f"{self.src.name}: fmi2GetReal failed: {self.src.last_error()}")
        if self.n_int and f.fmi2GetInteger(f.component, self.src_ivr, self.n_int, self.ibuf) > 1:
            raise CoSimulationError(f"{self.src.name}: fmi2GetInteger failed: {self.src.last_error()}")

    def write(self) -> None:
        f = self.dst.fmu
        if self.n_real and f.fmi2SetReal(f.component, self.dst_vr, self.n_real, self.buf) > 1:
            raise CoSimulationError(f"{self.dst.name}: fmi2SetReal failed: {self.dst.last_error()}")
        if self.n_int and f.fmi2SetInteger(f.component, self.dst_ivr, self.n_int, self.ibuf) > 1:
            raise CoSimulationError(f"{self.dst.name}: fmi2SetInteger failed: {self.dst.last_error()}")


@dataclass
class RunResult:
    """Time series of every Real and Integer output of both components (integers as floats), with units."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    units: dict[str, str]
    wall_time: float
    master: str
    step: float
    plant_retries: int = 0  # plant steps the plant discarded and the master redid as two halves

    @property
    def real_time_factor(self) -> float:
        """Simulated time per wall-clock time (> 1: faster than real time)."""
        return float(self.time[-1] - self.time[0]) / self.wall_time if self.wall_time > 0 else float("inf")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def save_csv(self, path: str | Path) -> Path:
        """CSV with a header 'name [unit]'."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = list(self.signals)
        header = ",".join(["time [s]"] + [f"{n} [{self.units.get(n, '')}]" for n in names])
        data = np.column_stack([self.time] + [self.signals[n] for n in names])
        np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.12g")
        return path

    def save_npz(self, path: str | Path) -> Path:
        """NPZ with one array per signal plus 'time' and a 'units' table."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        units = np.array([[n, self.units.get(n, "")] for n in self.signals], dtype=str)
        np.savez_compressed(path, time=self.time, units=units, **self.signals)
        return path


def _units(comp: Component) -> dict[str, str]:
    out = {}
    for v in comp.md.modelVariables:
        declared = getattr(v, "declaredType", None)
        out[v.name] = getattr(v, "unit", None) or (getattr(declared, "unit", None) if declared else None) or ""
    return out


class CoSimulation:
    """Plant + controller, wired as in `ssp.system.CONNECTIONS` (or as an SSD says), stepped by this master."""

    def __init__(self, plant_fmu: str | Path | None = None, controller_fmu: str | Path | None = None,
                 parameters: Mapping[str, Mapping[str, object]] | None = None,
                 connections: Iterable[tuple[str, str, str, str]] = system.CONNECTIONS,
                 master: str = "gauss-seidel", debug: bool | None = None):
        if master not in MASTERS:
            raise ValueError(f"master '{master}' must be one of {', '.join(MASTERS)}")
        self.master = master
        self.parameters = {k: dict(v) for k, v in (parameters or {}).items()}
        self.plant = Component(system.PLANT, Path(plant_fmu or system.fmu_path(system.PLANT)), debug)
        try:
            self.controller = Component(system.CONTROLLER, Path(controller_fmu or system.fmu_path(system.CONTROLLER)),
                                        debug)
        except Exception:
            self.plant.close()
            raise
        comps = {system.PLANT: self.plant, system.CONTROLLER: self.controller}
        conns = list(connections)
        self.to_controller = _Link(self.plant, self.controller,
                                   [(a, b) for s, a, d, b in conns if s == system.PLANT and d == system.CONTROLLER])
        self.to_plant = _Link(self.controller, self.plant,
                              [(a, b) for s, a, d, b in conns if s == system.CONTROLLER and d == system.PLANT])
        if len(self.to_controller.names) + len(self.to_plant.names) != len(conns):
            raise ValueError("connections must join the plant and the controller")
        self._comps = comps
        self._initialized = False

    @classmethod
    def from_ssp(cls, ssp_path: str | Path = system.SSP_PATH, master: str = "gauss-seidel",
                 overrides: Mapping[str, object] | None = None) -> "CoSimulation":
        """Load the FMUs, connections and the bound parameter set from an .ssp.

        FMPy does not apply SSD parameter bindings; this reads the SSV each component binds and applies it.
        """
        from fivebar.ssp.ssp_builder import read_ssp
        spec = read_ssp(ssp_path)
        params = spec.parameters
        if overrides:
            for comp, vals in system.split_overrides(dict(overrides)).items():
                params.setdefault(comp, {}).update(vals)
        sim = cls(spec.fmus[system.PLANT], spec.fmus[system.CONTROLLER], params, spec.connections, master)
        sim._tmp, sim._spec = spec.tmpdir, spec  # the spec owns the folder: it lives as long as the simulation
        return sim

    def _plant_step(self, t: float, h: float, depth: int) -> None:
        """One plant step with its inputs set; a Discard (the plant keeps its state at t) is redone as two halves
        with the same inputs, as the C engine does (the torque is held over the communication step either way)."""
        P = self.plant
        st = _do_step(P, t, h)
        if st <= 1:
            return
        if st != 2:
            raise CoSimulationError(f"plant: doStep at t={t:g} failed: {P.last_error()}")
        if depth >= MAX_HALVINGS:
            raise PlantDiscarded(t, P.last_error())
        self._retries += 1
        self._plant_step(t, 0.5 * h, depth + 1)
        self._plant_step(t + 0.5 * h, 0.5 * h, depth + 1)

    def _initialize(self, t0: float, t_end: float) -> None:
        for name, comp in self._comps.items():
            comp.initialize(self.parameters.get(name, {}), t0, t_end)
        self._initialized = True

    def reset(self, parameters: Mapping[str, Mapping[str, object]] | None = None) -> None:
        """fmi2Reset both FMUs (the instances are kept) and optionally replace the parameters."""
        for comp in self._comps.values():
            comp.reset()
        if parameters is not None:
            self.parameters = {k: dict(v) for k, v in parameters.items()}
        self._initialized = False

    def run(self, t_end: float, step: float = 1e-3, t0: float = 0.0, progress: bool = False) -> RunResult:
        """Co-simulate from t0 to t_end with a fixed communication step; record every Real and Integer output."""
        if not (step > 0 and t_end > t0):
            raise ValueError(f"need step > 0 and t_end > t0 (got step={step}, t0={t0}, t_end={t_end})")
        if self._initialized:
            self.reset()
        n = int(round((t_end - t0) / step))
        if n < 1:
            raise ValueError(f"t_end - t0 = {t_end - t0:g} s is shorter than one step of {step:g} s")
        self._initialize(t0, t0 + n * step)
        P, C = self.plant, self.controller
        # Row k holds the plant's outputs at t_k and the controller's outputs computed at t_k from them (the
        # torque it holds over [t_k, t_k+1)), so tracking errors compare quantities of the same instant.
        rec_p = np.empty((n, len(P.outputs) + len(P.int_outputs)))
        rec_c = np.empty((n, len(C.outputs) + len(C.int_outputs)))
        # Before the first step the controller sees the plant's initial outputs (both masters).
        self.to_controller.read()
        self.to_controller.write()
        self.to_plant.read()
        self.to_plant.write()
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=n, unit="step", desc="co-simulation", leave=False, disable=None)  # only on a terminal
        self._retries = 0
        gauss = self.master == "gauss-seidel"
        start = _time.perf_counter()
        for k in range(n):
            t = t0 + k * step
            rec_p[k] = P.read_outputs()
            if _do_step(C, t, step) > 1:
                raise CoSimulationError(f"controller: doStep at t={t:g} failed: {C.last_error()}")
            rec_c[k] = C.read_outputs()
            if gauss:
                self.to_plant.read()
                self.to_plant.write()
                self._plant_step(t, step, 0)
                self.to_controller.read()
                self.to_controller.write()
            else:
                self._plant_step(t, step, 0)
                self.to_plant.read()
                self.to_controller.read()
                self.to_plant.write()
                self.to_controller.write()
            if bar is not None and k % 100 == 0:
                bar.update(min(100, n - k))
        wall = _time.perf_counter() - start
        if bar is not None:
            bar.close()
        self.final_plant_outputs = dict(zip(P.outputs, P.read_outputs()))  # the state at t_n (Real outputs)
        signals = {f"{system.PLANT}.{name}": rec_p[:, i] for i, name in enumerate(P.outputs + P.int_outputs)}
        signals.update({f"{system.CONTROLLER}.{name}": rec_c[:, i]
                        for i, name in enumerate(C.outputs + C.int_outputs)})
        units = {f"{system.PLANT}.{k}": v for k, v in _units(P).items()}
        units.update({f"{system.CONTROLLER}.{k}": v for k, v in _units(C).items()})
        return RunResult(t0 + step * np.arange(n), signals, units, wall, self.master, step, self._retries)

    def close(self) -> None:
        for comp in self._comps.values():
            comp.close()
        tmp = getattr(self, "_tmp", None)
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    def __enter__(self) -> "CoSimulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["connection_type", "CoSimulation", "CoSimulationError", "InitializationRefused", "ParameterRefused", "UnknownVariable", "RunResult", "MASTERS"]
