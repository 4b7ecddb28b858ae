"""The C co-simulation engine: ``libfivebar_cosim`` (fmu_src/tools/cosim_driver.c) called through ctypes.

Same interface and same results as the FMPy master (``ssp.master.CoSimulation``): the plant and controller
FMUs' binaries, their parameters by name, the wiring of ``ssp.system.CONNECTIONS`` (or an SSD's), Gauss-Seidel
or Jacobi, and a ``RunResult`` with every real output of both components at every step. The stepping loop runs
in C (no Python call per step), which is what campaigns use by default.

The FMUs' warning and error messages are collected by the engine and raised in a ``CoSimulationError``.
"""

from __future__ import annotations

import ctypes
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Iterable, Mapping, Sequence

import numpy as np

from fivebar.controller import c_abi
from fivebar.ssp import cengine_cache, system
from fivebar.controller.fmu_instance import Unpacked
from fivebar.controller.fmu_log import debug_setting
from fivebar.ssp.master import (MASTERS, CoSimulation, CoSimulationError, InitializationRefused, ParameterRefused,
                        PlantDiscarded, RunResult, UnknownVariable, UnsupportedFmu, _units, connection_type)

ENGINES = ("c", "fmpy")
LIB_NAME = "libfivebar_cosim.dylib" if sys.platform == "darwin" else "libfivebar_cosim.so"
_ECHO = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p)  # FbcEchoFn
# the engine's last line when an FMU refused its initialization (fmu_src/tools/cosim_driver.c instantiate)
_DISCARDED = re.compile(r"cosim: plant: doStep at t = (\S+) over \S+ s discarded after")  # plant_step
_INIT_FAILED = re.compile(r"^cosim: (\w+): ((?:enter|exit)InitializationMode) failed$")


class _Param(ctypes.Structure):
    _fields_ = [("comp", ctypes.c_int), ("type", ctypes.c_int), ("vr", ctypes.c_uint), ("real", ctypes.c_double),
                ("integer", ctypes.c_int), ("string", ctypes.c_char_p)]


class _Scenario(ctypes.Structure):
    _P = ctypes.POINTER(ctypes.c_uint)
    _fields_ = [("params", ctypes.POINTER(_Param)), ("n_params", ctypes.c_size_t),
                ("p2c_src", _P), ("p2c_dst", _P), ("n_p2c", ctypes.c_size_t),
                ("c2p_src", _P), ("c2p_dst", _P), ("n_c2p", ctypes.c_size_t),
                ("out_p", _P), ("out_c", _P), ("n_out_p", ctypes.c_size_t), ("n_out_c", ctypes.c_size_t),
                ("t0", ctypes.c_double), ("step", ctypes.c_double), ("n_steps", ctypes.c_long),
                ("jacobi", ctypes.c_int), ("out_pi", _P), ("out_ci", _P), ("n_out_pi", ctypes.c_size_t),
                ("n_out_ci", ctypes.c_size_t), ("rec_pi", ctypes.POINTER(ctypes.c_int)),
                ("rec_ci", ctypes.POINTER(ctypes.c_int)),
                ("p2c_isrc", _P), ("p2c_idst", _P), ("n_p2ci", ctypes.c_size_t),
                ("c2p_isrc", _P), ("c2p_idst", _P), ("n_c2pi", ctypes.c_size_t)]


class _Batch(ctypes.Structure):
    _D, _I = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    _fields_ = [("vary", ctypes.POINTER(_Param)), ("n_vary", ctypes.c_size_t), ("n_runs", ctypes.c_long),
                ("values", _D), ("rec_p", _D), ("rec_c", _D), ("final_p", _D), ("rec_pi", _I), ("rec_ci", _I),
                ("status", _I), ("plant_retries", ctypes.POINTER(ctypes.c_long)), ("wall_s", _D)]


# the ctypes mirror of each structure of cosim_driver.h, compared with the library's fbc_layout field by field
MIRRORS = {"FbcParam": _Param, "FbcScenario": _Scenario, "FbcBatch": _Batch}


def library_path() -> Path:
    return system.BUILD / "lib" / LIB_NAME


_LIB = None


def _library() -> ctypes.CDLL:
    global _LIB
    if _LIB is None:
        path = library_path()
        if not path.is_file():
            raise CoSimulationError(f"the C engine {path} is not built (run `fivebar build`; POSIX only), "
                                    "or use the FMPy master (--engine fmpy)")
        lib = ctypes.CDLL(str(path))
        lib.fbc_open.restype = ctypes.c_void_p
        lib.fbc_open.argtypes = [ctypes.c_char_p] * 6 + [ctypes.c_char_p, ctypes.c_size_t]
        dp = ctypes.POINTER(ctypes.c_double)
        lib.fbc_run.restype = ctypes.c_int
        lib.fbc_run.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Scenario), dp, dp, dp, dp, dp]
        lib.fbc_run_batch.restype = ctypes.c_long
        lib.fbc_run_batch.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Scenario), ctypes.POINTER(_Batch)]
        lib.fbc_log.restype = ctypes.c_char_p
        lib.fbc_log.argtypes = [ctypes.c_void_p]
        lib.fbc_failed_param.restype = ctypes.c_long
        lib.fbc_failed_param.argtypes = [ctypes.c_void_p]
        lib.fbc_set_debug.restype = None
        lib.fbc_set_debug.argtypes = [ctypes.c_void_p, ctypes.c_int, _ECHO, ctypes.c_void_p]
        lib.fbc_plant_retries.restype = ctypes.c_long
        lib.fbc_plant_retries.argtypes = [ctypes.c_void_p]
        cp, lp = ctypes.POINTER(ctypes.c_char_p), ctypes.POINTER(ctypes.c_long)
        lib.fbc_layout.argtypes = [ctypes.c_int, cp, cp, lp, lp]
        lib.fbc_layout.restype = ctypes.c_int
        bad = c_abi.layout_mismatches(c_abi.read_layout(lib.fbc_layout), MIRRORS)
        if bad:
            raise CoSimulationError(f"{path} does not match ssp/cengine.py ({'; '.join(bad[:4])}): rebuild "
                                    "(`fivebar build`) or update the mirror")
        lib.fbc_close.restype = None
        lib.fbc_close.argtypes = [ctypes.c_void_p]
        _LIB = lib
    return _LIB


def _uints(values: Iterable[int]) -> ctypes.Array:
    values = list(values)
    return (ctypes.c_uint * max(1, len(values)))(*values)


def _dptr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class _Fmu:
    """One FMU unzipped, with its model description and variables by name: in the cache (ssp.cengine_cache,
    `unpacked` when the caller has it already), else unpacked for this engine alone."""

    def __init__(self, name: str, fmu_path: Path, unpacked=None):
        self.name, self.fmu_path = name, Path(fmu_path)
        if unpacked is None:
            if not self.fmu_path.is_file():
                raise FileNotFoundError(f"{name}: FMU {self.fmu_path} not found (run `fivebar build`)")
            # unpacked as FmuInstance unpacks (controller.fmu_instance), only what running it needs: once into the
            # cache, or (the cache off) on a RAM disk for this engine
            unpacked = cengine_cache.unpacked(self.fmu_path) or Unpacked(self.fmu_path, "cengine", minimal=True)
        self.unpacked = unpacked
        try:
            self.unpacked.require_cs(("2.0",), "the C engine")
        except Exception:
            self.unpacked.close()
            raise
        self.unzip, self.md, self.binary = self.unpacked.dir, self.unpacked.md, self.unpacked.binary
        self.variables = self.unpacked.variables
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.int_outputs = [v.name for v in self.md.modelVariables
                            if v.causality == "output" and v.type in ("Integer", "Enumeration")]
        self.resources = self.unpacked.resources  # as FMPy's FMU2Slave passes it

    def param(self, comp: int, name: str, value: object, keep: list) -> _Param:
        """The parameter for the C side; the errors of ssp.master.Component.set (same names, same messages)."""
        v = self.variables.get(name)
        if v is None:
            from fivebar.ssp.cli_args import closest
            raise UnknownVariable(f"{self.name} ({self.fmu_path.name}) has no variable '{name}'"
                                  f"{closest(name, self.variables)}")
        p = _Param(comp=comp, vr=v.valueReference)
        try:
            if v.type == "Real":
                p.type, p.real = ord("R"), float(value)
            elif v.type in ("Integer", "Enumeration"):
                p.type, p.integer = ord("I"), int(value)
            elif v.type == "Boolean":
                p.type, p.integer = ord("B"), int(bool(value))
            else:
                s = str(value).encode()
                keep.append(s)
                p.type, p.string = ord("S"), s
        except (TypeError, ValueError):
            raise ParameterRefused(self.name, name, value, f"not a {v.type} value", by_fmu=False) from None
        return p


@dataclass
class BatchResult:
    """The runs of one ``CEngine.run_batch``: each recorded output as a (runs x steps) array (a failed run's
    Reals NaN from its failure on), the exception of each run that failed (None: it ran to its end)."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    errors: list
    plant_retries: np.ndarray  # per run
    wall_s: np.ndarray  # per run: from its parameters to its last step, in C
    master: str
    step: float


class CEngine:
    """Plant + controller stepped by the C engine; the interface of ``ssp.master.CoSimulation``."""

    def __init__(self, plant_fmu: str | Path | None = None, controller_fmu: str | Path | None = None,
                 parameters: Mapping[str, Mapping[str, object]] | None = None,
                 connections: Iterable[tuple[str, str, str, str]] = system.CONNECTIONS,
                 master: str = "gauss-seidel", debug: bool | None = None, unpacked: Mapping[str, object] | None = None):
        """unpacked: the components' FMUs already unpacked (from_ssp's, from the cache), by component name."""
        if master not in MASTERS:
            raise ValueError(f"master '{master}' must be one of {', '.join(MASTERS)}")
        unpacked = unpacked or {}
        self.master = master
        self.parameters = {k: dict(v) for k, v in (parameters or {}).items()}
        self.debug, echo = debug_setting(debug)  # None: the process's (`fivebar --debug`), as controller.fmu_log
        self._lib = lib = _library()
        self._handle = None
        self.plant = _Fmu(system.PLANT, Path(plant_fmu or system.fmu_path(system.PLANT)), unpacked.get(system.PLANT))
        try:
            self.controller = _Fmu(system.CONTROLLER, Path(controller_fmu or system.fmu_path(system.CONTROLLER)),
                                   unpacked.get(system.CONTROLLER))
        except Exception:
            self.plant.unpacked.close()
            raise
        try:
            conns = list(connections)
            P, C = self.plant, self.controller
            p2c = [(a, b) for s, a, d, b in conns if s == system.PLANT and d == system.CONTROLLER]
            c2p = [(a, b) for s, a, d, b in conns if s == system.CONTROLLER and d == system.PLANT]
            if len(p2c) + len(c2p) != len(conns):
                raise ValueError("connections must join the plant and the controller")
            def typed(src: _Fmu, dst: _Fmu, pairs: list, kind: str) -> list:
                for a, b in pairs:
                    for f, n in ((src, a), (dst, b)):
                        if n not in f.variables:
                            raise UnknownVariable(f"connection {src.name}.{a} -> {dst.name}.{b}: {f.name} has no "
                                                  f"variable '{n}'")
                return [(a, b) for a, b in pairs if connection_type(src.variables[a], dst.variables[b],
                                                                    f"{src.name}.{a} -> {dst.name}.{b}") == kind]
            links = {}
            for key, src, dst, pairs in (("p2c", P, C, p2c), ("c2p", C, P, c2p)):
                for kind in ("Real", "Integer"):
                    sel = typed(src, dst, pairs, kind)
                    links[key, kind] = (_uints(src.variables[a].valueReference for a, _ in sel),
                                        _uints(dst.variables[b].valueReference for _, b in sel), len(sel))
            self._links = links
            self._out = (_uints(P.variables[n].valueReference for n in P.outputs),
                         _uints(C.variables[n].valueReference for n in C.outputs))
            err = ctypes.create_string_buffer(4096)
            h = lib.fbc_open(str(P.binary).encode(), P.md.guid.encode(), P.resources.encode(),
                             str(C.binary).encode(), C.md.guid.encode(), C.resources.encode(), err, len(err))
            if not h:
                raise CoSimulationError(err.value.decode(errors="replace").strip())
            self._handle = h
            if self.debug:  # every category, every message echoed (print when no echo is set)
                out = echo or (lambda line: print(line, file=sys.stderr))
                self._echo = _ECHO(lambda _ctx, line: out((line or b"").decode(errors="replace")))
                lib.fbc_set_debug(h, 1, self._echo, None)
        except Exception:
            self.close()
            raise
        self.last_log = ""
        self.step_times: np.ndarray | None = None

    @classmethod
    def from_ssp(cls, ssp_path: str | Path = system.SSP_PATH, master: str = "gauss-seidel",
                 overrides: Mapping[str, object] | None = None) -> "CEngine":
        """The FMUs, connections and bound parameter set of an .ssp (as ``CoSimulation.from_ssp``): read once
        into the cache (ssp.cengine_cache) and opened from there, or (the cache off) extracted for this engine."""
        cached = cengine_cache.read_ssp(ssp_path)
        if cached is not None:
            params = cached.parameters
            if overrides:
                for comp, vals in system.split_overrides(dict(overrides)).items():
                    params.setdefault(comp, {}).update(vals)
            fmus = cached.fmus
            return cls(fmus[system.PLANT].fmu_path, fmus[system.CONTROLLER].fmu_path, params, cached.connections,
                       master, unpacked=fmus)
        from fivebar.ssp.ssp_builder import read_ssp
        spec = read_ssp(ssp_path)
        params = spec.parameters
        if overrides:
            for comp, vals in system.split_overrides(dict(overrides)).items():
                params.setdefault(comp, {}).update(vals)
        try:
            eng = cls(spec.fmus[system.PLANT], spec.fmus[system.CONTROLLER], params, spec.connections, master)
        except Exception:
            shutil.rmtree(spec.tmpdir, ignore_errors=True)
            raise
        eng._tmp, eng._spec = spec.tmpdir, spec  # the spec owns the folder: it lives as long as the engine
        return eng

    def reset(self, parameters: Mapping[str, Mapping[str, object]] | None = None) -> None:
        """Replace the parameters (each run instantiates the FMUs afresh)."""
        if parameters is not None:
            self.parameters = {k: dict(v) for k, v in parameters.items()}

    def _params(self, keep: list) -> tuple[ctypes.Array, list[tuple[str, str, object]]]:
        items, names = [], []
        for comp, fmu in ((0, self.plant), (1, self.controller)):
            for name, value in self.parameters.get(fmu.name, {}).items():
                items.append(fmu.param(comp, name, value, keep))
                names.append((fmu.name, name, value))
        return (_Param * max(1, len(items)))(*items), names

    def _grid(self, t_end: float, step: float, t0: float) -> int:
        if self._handle is None:
            raise CoSimulationError("the C engine is closed")
        for f in (self.plant, self.controller):  # in use: the cache keeps the entries (ssp.cengine_cache.prune)
            if isinstance(f.unpacked, cengine_cache.CachedFmu):
                cengine_cache.touch(f.unpacked.dir)
        if not (step > 0 and t_end > t0):
            raise ValueError(f"need step > 0 and t_end > t0 (got step={step}, t0={t0}, t_end={t_end})")
        n = int(round((t_end - t0) / step))
        if n < 1:
            raise ValueError(f"t_end - t0 = {t_end - t0:g} s is shorter than one step of {step:g} s")
        return n

    def _scenario(self, n: int, step: float, t0: float, params: ctypes.Array, n_params: int,
                  record: tuple[list[str], list[str], list[str], list[str]]) -> tuple[_Scenario, list]:
        """The FbcScenario of a run recording `record` (plant Reals, controller Reals, plant Integers, controller
        Integers); the second item holds what the structure points to."""
        P, C = self.plant, self.controller
        L = self._links
        rp, rc, rpi, rci = record
        arrays = [_uints(P.variables[x].valueReference for x in rp), _uints(C.variables[x].valueReference for x in rc),
                  _uints(P.variables[x].valueReference for x in rpi),
                  _uints(C.variables[x].valueReference for x in rci)]
        sc = _Scenario(params=params, n_params=n_params, p2c_src=L["p2c", "Real"][0], p2c_dst=L["p2c", "Real"][1],
                       n_p2c=L["p2c", "Real"][2], c2p_src=L["c2p", "Real"][0], c2p_dst=L["c2p", "Real"][1],
                       n_c2p=L["c2p", "Real"][2], p2c_isrc=L["p2c", "Integer"][0], p2c_idst=L["p2c", "Integer"][1],
                       n_p2ci=L["p2c", "Integer"][2], c2p_isrc=L["c2p", "Integer"][0],
                       c2p_idst=L["c2p", "Integer"][1], n_c2pi=L["c2p", "Integer"][2],
                       out_p=arrays[0], out_c=arrays[1], n_out_p=len(rp), n_out_c=len(rc), t0=float(t0),
                       step=float(step), n_steps=n, jacobi=int(self.master == "jacobi"),
                       out_pi=arrays[2], n_out_pi=len(rpi), out_ci=arrays[3], n_out_ci=len(rci))
        return sc, arrays

    def _failure(self, rc: int, names: list[tuple[str, str, object]]) -> Exception:
        """The exception of a run that returned rc != 0 (the FMPy master's kinds and messages)."""
        if rc == 2:  # the plant discarded a step even at its smallest halving: a control failure
            t_bad = _DISCARDED.search(self.last_log)
            return PlantDiscarded(float(t_bad.group(1)) if t_bad else float("nan"), self._reason(system.PLANT))
        bad = self._lib.fbc_failed_param(self._handle)
        if 0 <= bad < len(names):  # as the FMPy master: the FMU's own reason for the value it refused
            comp, name, value = names[bad]
            return ParameterRefused(comp, name, value, self._reason(comp))
        lines = self.last_log.strip().splitlines()
        init = _INIT_FAILED.match(lines[-1]) if lines else None
        if init:  # as the FMPy master: the component, the call and the FMU's own reason
            comp, call = init.groups()
            return InitializationRefused(comp, call, self._reason(comp))
        return CoSimulationError(self.last_log.strip() or "the C engine failed (no message)")

    def _units(self) -> dict[str, str]:
        units = {f"{system.PLANT}.{k}": v for k, v in _units(SimpleNamespace(md=self.plant.md)).items()}
        units.update({f"{system.CONTROLLER}.{k}": v for k, v in _units(SimpleNamespace(md=self.controller.md)).items()})
        return units

    def run(self, t_end: float, step: float = 1e-3, t0: float = 0.0, progress: bool = False,
            timing: bool = False) -> RunResult:
        """Co-simulate from t0 to t_end with a fixed communication step; record every real output.

        timing: also record each FMU's doStep wall time per step in ``self.step_times`` (n x 2, s)."""
        del progress  # the C loop takes milliseconds; nothing to show
        n = self._grid(t_end, step, t0)
        P, C = self.plant, self.controller
        keep: list = []
        params, names = self._params(keep)
        # the Integer outputs too (the controller's status, the assembly modes, the sensor's cam_valid)
        sc, _arrays = self._scenario(n, step, t0, params, len(names), (P.outputs, C.outputs, P.int_outputs,
                                                                         C.int_outputs))
        rec_pi = np.zeros((n, len(P.int_outputs)), dtype=np.int32)
        rec_ci = np.zeros((n, len(C.int_outputs)), dtype=np.int32)
        as_int = lambda a: a.ctypes.data_as(ctypes.POINTER(ctypes.c_int)) if a.shape[1] else None  # noqa: E731
        sc.rec_pi, sc.rec_ci = as_int(rec_pi), as_int(rec_ci)
        rec_p = np.empty((n, len(P.outputs)))
        rec_c = np.empty((n, len(C.outputs)))
        final = np.empty(len(P.outputs))
        steps = np.empty((n, 2)) if timing else None
        wall = ctypes.c_double(0.0)
        rc = self._lib.fbc_run(self._handle, ctypes.byref(sc), _dptr(rec_p), _dptr(rec_c), _dptr(final),
                               _dptr(steps), ctypes.byref(wall))
        self.last_log = (self._lib.fbc_log(self._handle) or b"").decode(errors="replace")
        if rc != 0:
            raise self._failure(rc, names)
        self.step_times = steps
        self.final_plant_outputs = dict(zip(P.outputs, final.tolist()))  # the state at t_n
        signals = {f"{system.PLANT}.{name}": rec_p[:, i] for i, name in enumerate(P.outputs)}
        signals.update({f"{system.PLANT}.{name}": rec_pi[:, i].astype(float) for i, name in enumerate(P.int_outputs)})
        signals.update({f"{system.CONTROLLER}.{name}": rec_c[:, i] for i, name in enumerate(C.outputs)})
        signals.update({f"{system.CONTROLLER}.{name}": rec_ci[:, i].astype(float)
                        for i, name in enumerate(C.int_outputs)})
        return RunResult(t0 + step * np.arange(n), signals, self._units(), wall.value, self.master, step,
                         int(self._lib.fbc_plant_retries(self._handle)))

    def run_batch(self, t_end: float, vary: Sequence[tuple[str, str]], values: np.ndarray,
                  record: Iterable[str], step: float = 1e-3, t0: float = 0.0) -> "BatchResult":
        """Many runs in one call of the C engine (campaigns): run r sets the engine's parameters, then each
        (component, name) of ``vary`` to ``values[r]``; only the ``record`` outputs ("plant.x", ...) are kept, as
        (runs x steps) arrays. A run that fails is reported in ``BatchResult.errors`` (the exception ``run``
        would raise) and the batch goes on with the next."""
        n = self._grid(t_end, step, t0)
        values = np.ascontiguousarray(values, dtype=float)
        vary = [tuple(v) for v in vary]
        if values.ndim != 2 or values.shape[1] != len(vary):
            raise ValueError(f"values must be runs x {len(vary)} (one column per varying parameter), "
                             f"got shape {values.shape}")
        by_comp = {0: self.plant, 1: self.controller}
        comp_of = {system.PLANT: 0, system.CONTROLLER: 1}
        keep: list = []
        params, names = self._params(keep)
        vparams = []
        for comp, name in vary:
            if comp not in comp_of:
                raise ValueError(f"varying parameter {comp}.{name}: the component must be {system.PLANT} or "
                                 f"{system.CONTROLLER}")
            f = by_comp[comp_of[comp]]
            p = f.param(comp_of[comp], name, 0, keep)
            if chr(p.type) == "S":
                raise ParameterRefused(comp, name, "", "a String parameter cannot vary per run (only numbers do)")
            vparams.append(p)
        split: dict[str, tuple[list[str], list[str]]] = {system.PLANT: ([], []), system.CONTROLLER: ([], [])}
        record = list(record)
        for key in record:
            comp, _, name = key.partition(".")
            f = {system.PLANT: self.plant, system.CONTROLLER: self.controller}.get(comp)
            if f is None or (name not in f.outputs and name not in f.int_outputs):
                raise UnknownVariable(f"record: '{key}' is not a Real or Integer output of the plant or the "
                                      "controller")
            split[comp][0 if name in f.outputs else 1].append(name)
        (rp, rpi), (rc_, rci) = split[system.PLANT], split[system.CONTROLLER]
        runs = len(values)
        vp = (_Param * max(1, len(vparams)))(*vparams)
        sc, _arrays = self._scenario(n, step, t0, params, len(names), (rp, rc_, rpi, rci))
        # a failed run's rows not recorded: NaN, written by the engine (fbc_run)
        rec_p, rec_c = np.empty((runs, n, len(rp))), np.empty((runs, n, len(rc_)))
        rec_pi = np.zeros((runs, n, len(rpi)), dtype=np.int32)
        rec_ci = np.zeros((runs, n, len(rci)), dtype=np.int32)
        final = np.empty((runs, len(rp)))
        status = np.zeros(runs, dtype=np.int32)
        retries = np.zeros(runs, dtype=np.int_)
        walls = np.zeros(runs)
        errors: list[Exception | None] = [None] * runs
        ip = lambda a, r: a[r:].ctypes.data_as(ctypes.POINTER(ctypes.c_int)) if a.shape[2] else None  # noqa: E731
        r = 0
        while r < runs:  # the engine stops after a failed run: its messages are read, then the rest is run
            b = _Batch(vary=vp, n_vary=len(vparams), n_runs=runs - r,
                       values=_dptr(values[r:]) if len(vparams) else None,
                       rec_p=_dptr(rec_p[r:]), rec_c=_dptr(rec_c[r:]), final_p=_dptr(final[r:]),
                       rec_pi=ip(rec_pi, r), rec_ci=ip(rec_ci, r),
                       status=status[r:].ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                       plant_retries=retries[r:].ctypes.data_as(ctypes.POINTER(ctypes.c_long)),
                       wall_s=_dptr(walls[r:]))
            done = self._lib.fbc_run_batch(self._handle, ctypes.byref(sc), ctypes.byref(b))
            self.last_log = (self._lib.fbc_log(self._handle) or b"").decode(errors="replace")
            if done < 1:
                raise CoSimulationError(self.last_log.strip() or "the C engine's batch failed (no message)")
            r += int(done)
            if status[r - 1] != 0:
                row_names = names + [(c, nm, float(values[r - 1, j])) for j, (c, nm) in enumerate(vary)]
                errors[r - 1] = self._failure(int(status[r - 1]), row_names)
        signals = {f"{system.PLANT}.{x}": rec_p[:, :, i] for i, x in enumerate(rp)}
        signals.update({f"{system.PLANT}.{x}": rec_pi[:, :, i] for i, x in enumerate(rpi)})
        signals.update({f"{system.CONTROLLER}.{x}": rec_c[:, :, i] for i, x in enumerate(rc_)})
        signals.update({f"{system.CONTROLLER}.{x}": rec_ci[:, :, i] for i, x in enumerate(rci)})
        return BatchResult(t0 + step * np.arange(n), {k: signals[k] for k in record}, errors, retries, walls,
                           self.master, step)

    def _reason(self, comp: str) -> str:
        """The last warning or error message component ``comp`` logged in the last run (controller.fmu_log's reason)."""
        fmu_lines = [ln for ln in self.last_log.splitlines() if ln.startswith(f"[{comp}]")]
        return fmu_lines[-1].split(": ", 1)[-1] if fmu_lines else "(the FMU logged nothing)"

    def close(self) -> None:
        if getattr(self, "_handle", None):
            self._lib.fbc_close(self._handle)
            self._handle = None
        for f in (getattr(self, "plant", None), getattr(self, "controller", None)):
            if f is not None:
                f.unpacked.close()
        tmp = getattr(self, "_tmp", None)
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    def __enter__(self) -> "CEngine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_engine(engine: str = "c", plant_fmu: str | Path | None = None, controller_fmu: str | Path | None = None,
                parameters: Mapping[str, Mapping[str, object]] | None = None, master: str = "gauss-seidel",
                ssp: str | Path | None = None):
    """A CEngine ("c") or the FMPy master ("fmpy"), from the two FMUs or an .ssp."""
    if engine not in ENGINES:
        raise ValueError(f"engine '{engine}' must be one of {', '.join(ENGINES)}")
    cls = CEngine if engine == "c" else CoSimulation
    if ssp is not None:
        return cls.from_ssp(ssp, master=master)
    return cls(plant_fmu, controller_fmu, parameters, master=master)


__all__ = ["BatchResult", "CEngine", "ENGINES", "open_engine", "library_path"]
