"""`fivebar bench`, side by side: what our C FMUs cost against what a user would pick instead (issue 8).

Sections (registered in ``ssp.bench.SECTIONS``, signature ``section(quick, build) -> dict``); each returns its
numbers and ``rows`` for the table (figure, ours, alternative, ratio, target, met?):

- ``controller_step``: one controller communication step (set the 6 connected inputs, doStep, read every
  output) for our C FMU through FMPy, the Python reference ``PythonController`` called directly, and the same
  Python controller packaged as an FMI 3 FMU with pythonfmu3 (built here into build/bench/, benchmark only).
  All three replay the measurements the controller saw in one FMPy run of the demo scenario, alternated step by
  step (order rotated), so each step k gives one paired ratio.
- ``plant_step``: one 1 ms plant step (h_max = 1e-4 s) for the plant FMU through FMPy and for
  ``plant.pinocchio_sim.PinocchioPlant`` (pinocchio's forward dynamics), replaying that run's torques.
- ``closed_loop``: the shipped .ssp (one scenario, Jacobi) in every tool a user would pick: our C engine
  (``ssp.cengine``), our FMPy master, libcosim, ``fmpy.ssp.simulate_ssp`` and OMSimulator (when
  ``../shared/tools/bin/OMSimulator`` runs it; otherwise a row with its reason), each timed from the file to the
  results, with the largest deviation from our FMPy master over the whole run; the pure-Python loop on the
  project's fastest Python plant (``plant.simulation.Plant``, numpy) with the Python controller, judged the
  same way; each FMU's doStep cost inside the C engine's loop.
- ``campaign``: ``ssp.campaign`` throughput (runs/s) on a dask LocalCluster with 1 and 2 workers (C engine) and
  with 2 workers on the FMPy master.
- ``gateway``: the CAN gateway's lock-step cycle (``controller.gateway.bench.lockstep_cost``) with our FMUs and
  with the Python reference backends, when the gateway is importable.

Statistics: warm-up excluded; ``median`` with ``p10``/``p90`` over the samples; a ratio is the median of the
per-pair ratios (A and B alternated in one loop), with that ratio's p10/p90.
"""

from __future__ import annotations

import ctypes
import json
import logging
import math
import os
import subprocess
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Sequence

import numpy as np

from ssp import system

BENCH_EXTRA = "pip install '.[bench]'"
CONTROLLER_C_TARGET_US = 1.0  # issue 27: the controller's doStep in C, paper law + EKF ...
CONTROLLER_FUSED_TARGET_US = 1.5  # ... and with the fused estimator
PLANT_C_TARGET_US = 20.0
LOOP_VS_PYTHON_TARGET = 10.0  # our FMPy closed loop at least 10x faster than the pure-Python (numpy plant) loop
LOOP_RTF_TARGET = 20.0  # ... and at least 20x faster than real time
C_DRIVER_RTF_TARGET = 500.0
# the plant setting of the work-precision study (ssp/bench_accuracy.py): <= 1e-9 m over the scenario
DP54_SETTINGS = {"solver.tol": 1e-8, "solver.h_max": 1e-3}
C_VS_LIBCOSIM_TARGET = 10.0  # one scenario on the shipped .ssp: our C engine at least 10x faster than libcosim
C_VS_ECOS_TARGET = 2.0  # ... and at least 2x Ecos: our whole run (file to results) against Ecos's stepping alone
PYTHONFMU_TARGET = 10.0  # the pythonfmu3 controller step at least 10x slower than ours
# the Real inputs (the steppers move Float64 values; the Integer cam_valid stays at its start, 0: sensor off)
CONTROLLER_LINKS = tuple((a, b) for _, a, d, b in system.CONNECTIONS if d == system.CONTROLLER and b != "cam_valid")
CONTROLLER_INPUTS = tuple(b for _, b in CONTROLLER_LINKS)
PLANT_INPUTS = tuple(b for s, _, d, b in system.CONNECTIONS if d == system.PLANT)


# ----------------------------------------------------------------------------------------------- statistics
def stats(samples: Sequence[float], scale: float = 1.0) -> dict[str, float]:
    """median, p10, p90 (and n) of the samples, times scale."""
    a = np.asarray(samples, dtype=float) * scale
    if a.size == 0:
        return {"median": float("nan"), "p10": float("nan"), "p90": float("nan"), "n": 0}
    p10, p50, p90 = np.percentile(a, [10, 50, 90])
    return {"median": float(p50), "p10": float(p10), "p90": float(p90), "n": int(a.size)}


def paired_ratio(num: Sequence[float], den: Sequence[float]) -> dict[str, float]:
    """Median (p10, p90) of num[i] / den[i]: the ratio of two alternatives measured pair by pair."""
    n, d = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    return stats(n / d)


def _fmt(s: dict[str, float] | None, unit: str = "", digits: int = 3) -> str:
    if not s or not math.isfinite(s.get("median", float("nan"))):
        return "-"
    g = lambda v: f"{v:.{digits}g}"
    return f"{g(s['median'])}{unit} [{g(s['p10'])}, {g(s['p90'])}]"


def row(figure: str, ours: str, alternative: str = "-", ratio: str = "-", target: str = "-",
        met: bool | None = None) -> dict[str, str]:
    """One line of the table."""
    return {"figure": figure, "ours": ours, "alternative": alternative, "ratio": ratio, "target": target,
            "met": "-" if met is None else ("yes" if met else "NO")}


def format_table(rows: list[dict[str, str]]) -> str:
    """The rows as a fixed-width text table."""
    cols = ("figure", "ours", "alternative", "ratio", "target", "met")
    head = {"figure": "figure", "ours": "ours", "alternative": "alternative", "ratio": "ratio", "target": "target",
            "met": "met?"}
    w = {c: max(len(head[c]), *(len(r[c]) for r in rows)) if rows else len(head[c]) for c in cols}
    line = lambda r: " | ".join(r[c].ljust(w[c]) for c in cols).rstrip()
    return "\n".join([line(head), "-+-".join("-" * w[c] for c in cols)] + [line(r) for r in rows])


# ----------------------------------------------------------------------------------------------- the reference run
def _final_pose(sim, res) -> tuple[float, float, float]:
    """The plant's (x, y, kappa) after the last step."""
    fin = getattr(sim, "final_plant_outputs", None)
    if fin is None:  # a master that records the state after each step
        return (float(res["plant.x"][-1]), float(res["plant.y"][-1]), float(res["plant.kappa"][-1]))
    return (float(fin["x"]), float(fin["y"]), float(fin["kappa"]))


def reference_run(scenario=None) -> dict[str, Any]:
    """One FMPy run of the demo scenario (or `scenario`: `fivebar bench --params/--trajectory`): the controller's
    inputs and the plant's torques at each step."""
    from ssp.scenario import Scenario
    sc = scenario or Scenario()
    key = repr(sc)  # a Scenario holds dicts (not hashable): its repr names every field
    if not _REFERENCE or _REFERENCE[0][0] != key:
        _REFERENCE[:] = [(key, _reference_run(sc))]
    return _REFERENCE[0][1]


_REFERENCE: list = []  # [(key, reference run)]: the last one, as lru_cache(maxsize=1) kept it


def _reference_run(sc) -> dict[str, Any]:
    from ssp.master import CoSimulation

    with CoSimulation(parameters=sc.parameters(), master=sc.master) as sim:
        res = sim.run(sc.t_end, sc.step)
        final = _final_pose(sim, res)
    s = res.signals
    # row k: the plant's outputs at t_k (what the controller sees at step k) and the controller's tau_k (what
    # drives the plant over [t_k, t_k+1), Gauss-Seidel)
    ctrl_in = np.column_stack([s[f"{system.PLANT}.{a}"] for a, _ in CONTROLLER_LINKS])
    tau = np.column_stack([s[f"{system.CONTROLLER}.{a}"] for _, a, d, _ in system.CONNECTIONS
                           if d == system.PLANT])
    return {"scenario": sc, "t": res.time.copy(), "controller_inputs": ctrl_in, "tau": tau, "final": final,
            "step": sc.step, "t_end": sc.t_end}


# ----------------------------------------------------------------------------------------------- raw FMU steppers
class _Fmi2Stepper:
    """One FMI 2 instance through FMPy, values moved with raw fmi2SetReal/fmi2GetReal (as ssp.master does)."""

    def __init__(self, name: str, fmu: Path, parameters: dict, inputs: Sequence[str], t_end: float):
        from ssp.master import Component

        self.comp = Component(name, fmu)
        self.comp.initialize(parameters, 0.0, t_end)
        v = self.comp.variables
        self.in_vr = (ctypes.c_uint * len(inputs))(*[v[n].valueReference for n in inputs])
        self.in_val = (ctypes.c_double * len(inputs))()
        self.n_in = len(inputs)
        f = self.comp.fmu
        self._set, self._do, self._c = f.fmi2SetReal, f.fmi2DoStep, f.component
        self._get, self.out_vr, self.out_val = f.fmi2GetReal, self.comp._out_vr, self.comp._out_val
        self.n_out = len(self.comp.outputs)

    def step(self, t: float, h: float) -> int:
        """The loaded inputs, doStep, every real output: one step as the master sees it (timed by the caller)."""
        st = self._set(self._c, self.in_vr, self.n_in, self.in_val)
        st = max(st, self._do(self._c, t, h, 1))
        return max(st, self._get(self._c, self.out_vr, self.n_out, self.out_val))

    def load(self, values: Sequence[float]) -> None:
        for i, v in enumerate(values):
            self.in_val[i] = v

    def close(self) -> None:
        self.comp.close()


def pythonfmu_fmu(out_dir: Path) -> Path:
    """Build (when the script changed) the pythonfmu3 FMU of the Python controller; ImportError without it."""
    from pythonfmu3 import FmuBuilder

    script = Path(__file__).with_name("bench_pythonfmu_slave.py")
    fmu = out_dir / "FiveBarControllerPy.fmu"
    if not fmu.is_file() or fmu.stat().st_mtime < script.stat().st_mtime:
        out_dir.mkdir(parents=True, exist_ok=True)
        FmuBuilder.build_FMU(script, dest=out_dir)
    return fmu


class _PythonFmuStepper:
    """The pythonfmu3 FMU (FMI 3) through the wrapper's FMU3Slave, values moved with raw fmi3SetFloat64/GetFloat64."""

    def __init__(self, fmu: Path, params_file: Path, inputs: Sequence[str]):
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        from controller.fmu_instance import FmuInstance

        self.inst = FmuInstance(fmu, "pythonfmu3", versions=("3.0",), runner="the bench")
        self.md, self.fmu = self.inst.md, self.inst.fmu
        v = self.inst.variables
        self.inst.set({"params_file": str(params_file)})
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        outs = [x.valueReference for x in self.md.modelVariables if x.causality == "output"]
        self.in_vr = (ctypes.c_uint * len(inputs))(*[v[n].valueReference for n in inputs])
        self.in_val = (ctypes.c_double * len(inputs))()
        self.out_vr = (ctypes.c_uint * len(outs))(*outs)
        self.out_val = (ctypes.c_double * len(outs))()
        self.n_in, self.n_out = len(inputs), len(outs)
        self._flags = [fmi3Boolean() for _ in range(3)]
        self._last = fmi3Float64()
        self._refs = [ctypes.byref(b) for b in self._flags] + [ctypes.byref(self._last)]
        f = self.fmu
        self._set, self._do, self._get, self._c = f.fmi3SetFloat64, f.fmi3DoStep, f.fmi3GetFloat64, f.component
        self._true = fmi3Boolean(True)

    def load(self, values: Sequence[float]) -> None:
        for i, v in enumerate(values):
            self.in_val[i] = v

    def step(self, t: float, h: float) -> int:
        st = self._set(self._c, self.in_vr, self.n_in, self.in_val, self.n_in)
        st = max(st, self._do(self._c, t, h, self._true, *self._refs))
        return max(st, self._get(self._c, self.out_vr, self.n_out, self.out_val, self.n_out))

    def close(self) -> None:
        self.inst.close()


class _PythonControllerStepper:
    """The Python reference controller called directly: set_inputs, do_step, outputs()."""

    def __init__(self, parameters: dict, inputs: Sequence[str]):
        from controller.python_controller import PythonController

        self.c = PythonController(parameters)
        self.c.initialize()
        self.names = tuple(inputs)
        self.values: dict[str, float] = {}

    def load(self, values: Sequence[float]) -> None:
        self.values = dict(zip(self.names, (float(v) for v in values)))

    def step(self, t: float, h: float) -> int:
        self.c.set_inputs(**self.values)
        st = self.c.do_step(t, h)
        self.c.outputs()
        return 0 if st in (0, 6) else st

    def close(self) -> None:
        pass


def _alternate(steppers: dict[str, Any], inputs: np.ndarray, times: np.ndarray, h: float,
               warmup: int) -> dict[str, list[float]]:
    """Step every stepper through the same inputs, alternated step by step (order rotated); seconds per step."""
    names = list(steppers)
    dts: dict[str, list[float]] = {n: [] for n in names}
    clock = time.perf_counter_ns
    for k in range(len(times)):
        t, vals = float(times[k]), inputs[k]
        for j in range(len(names)):
            name = names[(k + j) % len(names)]
            s = steppers[name]
            s.load(vals)
            t0 = clock()
            st = s.step(t, h)
            dt = clock() - t0
            if st > 1:
                raise RuntimeError(f"{name}: step at t = {t:g} failed (status {st})")
            if k >= warmup:
                dts[name].append(dt * 1e-9)
    return dts


# ----------------------------------------------------------------------------------------------- sections
def section_controller_step(quick: bool, build, scenario=None) -> dict:
    """One controller step: our C FMU (FMPy), the Python reference direct, the pythonfmu3 FMU (FMPy)."""
    ref = reference_run(scenario)
    sc = ref["scenario"]
    params = sc.parameters()[system.CONTROLLER]
    n = min(len(ref["t"]), 1500 if quick else len(ref["t"]))
    repeats, warmup = (1, 50) if quick else (3, 50)
    out: dict[str, Any] = {"n_steps": n, "repeats": repeats, "warmup_steps": warmup,
                           "what": "set 6 inputs + doStep + read every output, demo scenario's measurements"}
    pf_fmu: Path | None = None
    try:
        pf_fmu = pythonfmu_fmu(build.build_dir / "bench" / "pythonfmu3")
    except ImportError:
        out["pythonfmu3"] = f"not installed: {BENCH_EXTRA}"
    samples: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="fivebar-bench-") as tmp:
        pfile = Path(tmp) / "controller_params.json"
        pfile.write_text(json.dumps(params))
        for _ in range(repeats):
            steppers: dict[str, Any] = {}
            try:
                steppers["c_fmu"] = _Fmi2Stepper("controller", build.fmus["FiveBarController"], params,
                                                 CONTROLLER_INPUTS, ref["t_end"])
                steppers["python"] = _PythonControllerStepper(params, CONTROLLER_INPUTS)
                if pf_fmu is not None:
                    steppers["pythonfmu3"] = _PythonFmuStepper(pf_fmu, pfile, CONTROLLER_INPUTS)
                dts = _alternate(steppers, ref["controller_inputs"][:n], ref["t"][:n], ref["step"], warmup)
            finally:
                for s in steppers.values():
                    s.close()
            for k, v in dts.items():
                samples.setdefault(k, []).extend(v)
    # ours alone (no Python steps in between to evict its caches): not paired, for the reader's reference
    alone = _Fmi2Stepper("controller", build.fmus["FiveBarController"], params, CONTROLLER_INPUTS, ref["t_end"])
    try:
        dts = _alternate({"c_fmu": alone}, ref["controller_inputs"][:n], ref["t"][:n], ref["step"], warmup)
    finally:
        alone.close()
    out["c_fmu_alone_us"] = stats(dts["c_fmu"], 1e6)
    c = samples["c_fmu"]
    out["c_fmu_us"] = stats(c, 1e6)
    out["python_us"] = stats(samples["python"], 1e6)
    out["python_vs_c"] = paired_ratio(samples["python"], c)
    rows = [row("controller step, Python reference direct [us]", _fmt(out["c_fmu_us"], " us"),
                _fmt(out["python_us"], " us"), _fmt(out["python_vs_c"], "x"))]
    if "pythonfmu3" in samples:
        out["pythonfmu3_us"] = stats(samples["pythonfmu3"], 1e6)
        out["pythonfmu3_vs_c"] = paired_ratio(samples["pythonfmu3"], c)
        out["pythonfmu3_vs_c"]["target"] = PYTHONFMU_TARGET
        rows.append(row("controller step, pythonfmu3 FMU (FMI 3) [us]", _fmt(out["c_fmu_us"], " us"),
                        _fmt(out["pythonfmu3_us"], " us"), _fmt(out["pythonfmu3_vs_c"], "x"),
                        f">= {PYTHONFMU_TARGET:g}x slower", out["pythonfmu3_vs_c"]["median"] >= PYTHONFMU_TARGET))
    else:
        rows.append(row("controller step, pythonfmu3 FMU (FMI 3) [us]", _fmt(out["c_fmu_us"], " us"),
                        out["pythonfmu3"], "-", f">= {PYTHONFMU_TARGET:g}x slower"))
    rows.append(row("controller step, our C FMU via FMPy alone (no Python between) [us]",
                    _fmt(out["c_fmu_alone_us"], " us")))
    out["rows"] = rows
    return out


class _PinocchioStepper:
    def __init__(self, plant_params: dict):
        from plant.params import FiveBarParams, MODEL_KEYS
        from plant.pinocchio_sim import PinocchioPlant

        model = FiveBarParams.from_dict({k: float(plant_params[k]) for k in MODEL_KEYS}, "plant")
        self.p = PinocchioPlant(model, float(plant_params["init.x"]), float(plant_params["init.y"]),
                                (int(plant_params["init.working_mode1"]), int(plant_params["init.working_mode2"])),
                                h_max=float(plant_params["solver.h_max"]),
                                counts_per_rev=float(plant_params["encoder.counts_per_rev"]))
        self.tau = (0.0, 0.0)

    def load(self, values: Sequence[float]) -> None:
        self.tau = (float(values[0]), float(values[1]))

    def step(self, t: float, h: float) -> int:
        self.p.step(self.tau, h)
        self.p.outputs()
        return 0

    def close(self) -> None:
        pass


def section_plant_step(quick: bool, build, scenario=None) -> dict:
    """One 1 ms plant step (h_max = 1e-4 s): the plant FMU through FMPy and the pinocchio plant in Python."""
    ref = reference_run(scenario)
    params = dict(ref["scenario"].parameters()[system.PLANT])
    h_max = float(params["solver.h_max"])
    n, warmup = (250, 20) if quick else (1500, 20)
    steppers: dict[str, Any] = {}
    try:
        steppers["c_fmu"] = _Fmi2Stepper("plant", build.fmus["FiveBarPlant"], params, PLANT_INPUTS, ref["t_end"])
        steppers["pinocchio"] = _PinocchioStepper(params)
        dts = _alternate(steppers, ref["tau"][:n], ref["t"][:n], ref["step"], warmup)
    finally:
        for s in steppers.values():
            s.close()
    out = {"n_steps": n, "warmup_steps": warmup, "h_max": h_max, "step": ref["step"],
           "what": "set tau + doStep + read every output, demo scenario's torques",
           "c_fmu_us": stats(dts["c_fmu"], 1e6), "pinocchio_us": stats(dts["pinocchio"], 1e6),
           "pinocchio_vs_c": paired_ratio(dts["pinocchio"], dts["c_fmu"])}
    out["rows"] = [row(f"plant step 1 ms, h_max {h_max:g} s, pinocchio Python [us]", _fmt(out["c_fmu_us"], " us"),
                       _fmt(out["pinocchio_us"], " us"), _fmt(out["pinocchio_vs_c"], "x"))]
    return out


# ----------------------------------------------------------------------------------- one scenario, every tool
def _tools_bin() -> Path:
    """../shared/tools/bin relative to the repository, or $FIVEBAR_TOOLS_BIN (tests/conftest.py's convention)."""
    return Path(os.environ.get("FIVEBAR_TOOLS_BIN", system.ROOT.parent / "shared" / "tools" / "bin"))


def _xy_grid(n: int) -> np.ndarray:
    return np.full((n, 2), np.nan)


def _run_engine(cls, ssp: Path, t_end: float, step: float, master: str,
                overrides: dict | None = None) -> tuple[float, float, np.ndarray]:
    """Our C engine or FMPy master on the .ssp: (wall s from the file to the arrays, stepping-loop s, x/y at t_k)."""
    t0 = time.perf_counter()
    with cls.from_ssp(ssp, master=master, overrides=overrides) as sim:
        r = sim.run(t_end, step)
    wall = time.perf_counter() - t0
    return wall, r.wall_time, np.column_stack((r["plant.x"], r["plant.y"]))


def _run_libcosim(ssp: Path, t_end: float, step: float) -> tuple[float, float, np.ndarray]:
    """libcosim (libcosimpy) on the unzipped .ssp, x and y observed at every step (Jacobi, as it steps)."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    import zipfile

    log_output_level(CosimLogLevel.ERROR)  # it warns, as SSP allows, about the other component's parameters
    n = int(round(t_end / step))
    with tempfile.TemporaryDirectory(prefix="fivebar-libcosim-") as d:
        t0 = time.perf_counter()
        zipfile.ZipFile(ssp).extractall(d)
        ex = CosimExecution.from_ssp_file(ssp_path=d)
        idx = {i.name.decode(): i.index for i in ex.slave_infos()}
        vrs = {v.name.decode(): v.reference for v in ex.slave_variables(idx[system.PLANT])}
        obs = CosimObserver.create_time_series()
        ex.add_observer(observer=obs)
        for name in ("x", "y"):
            obs.start_time_series(idx[system.PLANT], vrs[name], CosimVariableType.REAL)
        t1 = time.perf_counter()
        if not ex.simulate_until(target_time=int(round(n * step * 1e9))):
            raise RuntimeError("libcosim: simulate_until failed")
        run = time.perf_counter() - t1
        xy = _xy_grid(n)
        for j, name in enumerate(("x", "y")):
            times, _, values = obs.time_series_real_samples(idx[system.PLANT], vrs[name], from_step=0,
                                                            sample_count=n + 1)
            k = np.rint(np.asarray(times) * 1e-9 / step).astype(int)
            sel = (k >= 0) & (k < n)
            xy[k[sel], j] = np.asarray(values)[sel]
        wall = time.perf_counter() - t0
    return wall, run, xy


def _ecos():
    """ecospy (the bench extra), or RuntimeError saying what is missing."""
    try:
        import ecospy
    except ImportError:
        raise RuntimeError("not installed: pip install '.[bench]' (ecospy)") from None
    except OSError as exc:  # its native library is there, one it needs is not
        need = " (apt install libtbb12)" if "tbb" in str(exc) else ""
        raise RuntimeError(f"ecospy cannot load its native library{need}: {exc}") from None
    return ecospy


def _run_ecos(ssp: Path, t_end: float, step: float) -> tuple[float, float, np.ndarray]:
    """Ecos (ecospy) on the .ssp unchanged: (wall from the file to the last step, its stepping alone, x/y). Its
    steps are taken in one call (no observer per step), so the pose is read once, at t_(n-1): the deviation
    is that instant's, and the stepping covers n - 1 of the n steps."""
    ecospy = _ecos()
    n = int(round(t_end / step))
    old = os.environ.get("TMPDIR")
    with tempfile.TemporaryDirectory(prefix="fivebar-ecos-") as d:
        os.environ["TMPDIR"] = d  # Ecos unzips the .ssp into the temp folder and leaves it there: ours goes
        try:
            t0 = time.perf_counter()
            sim = ecospy.EcosSimulation(step_size=step, ssp_path=str(ssp))
            try:
                sim.init()
                t1 = time.perf_counter()
                sim.step(n - 1)
                run = time.perf_counter() - t1
                xy = _xy_grid(n)
                xy[n - 1] = (sim.get_real(f"{system.PLANT}::x"), sim.get_real(f"{system.PLANT}::y"))
                sim.terminate()
            finally:
                sim.free()
            wall = time.perf_counter() - t0
        finally:
            if old is None:
                os.environ.pop("TMPDIR", None)
            else:
                os.environ["TMPDIR"] = old
    return wall, run, xy


def _run_fmpy_ssp(ssp: Path, t_end: float, step: float) -> tuple[float, float, np.ndarray]:
    """fmpy.ssp.simulate_ssp on the .ssp; its row i holds the plant after the step from t_i, i.e. at t_(i+1)."""
    from fmpy.ssp.simulation import simulate_ssp

    n = int(round(t_end / step))
    t0 = time.perf_counter()
    res = simulate_ssp(str(ssp), stop_time=n * step, step_size=step)
    wall = time.perf_counter() - t0
    xy = _xy_grid(n)
    m = min(len(res), n - 1)
    xy[1:m + 1, 0], xy[1:m + 1, 1] = res["plant.x"][:m], res["plant.y"][:m]
    return wall, wall, xy


def _run_omsimulator(ssp: Path, t_end: float, step: float) -> tuple[float, float, np.ndarray]:
    """OMSimulator's command line on the .ssp, results read back from its CSV; RuntimeError with its first error."""
    exe = _tools_bin() / "OMSimulator"
    if not exe.is_file():
        raise FileNotFoundError(f"{exe} not found")
    n = int(round(t_end / step))
    with tempfile.TemporaryDirectory(prefix="fivebar-oms-") as d:
        out = Path(d) / "result.csv"
        t0 = time.perf_counter()
        res = subprocess.run([str(exe), f"--stopTime={n * step!r}", f"--stepSize={step!r}", f"--intervals={n}",
                              f"--resultFile={out}", f"--tempDir={d}", "--stripRoot=true", str(ssp)],
                             capture_output=True, text=True, cwd=d, timeout=600)
        wall = time.perf_counter() - t0
        text = res.stdout + res.stderr
        errors = [ln.strip() for ln in text.splitlines() if ln.lower().startswith(("error", "terminate"))]
        if res.returncode != 0 or errors or not out.is_file():
            raise RuntimeError(errors[0] if errors else f"exit {res.returncode}, no result file")
        import csv
        with out.open() as f:
            rows = list(csv.DictReader(f))
    t = np.array([float(r["time"]) for r in rows])
    cols = {name: next((c for c in rows[0] if c.endswith(f"plant.{name}")), None) for name in ("x", "y")}
    xy = _xy_grid(n)
    k = np.rint(t / step).astype(int)
    sel = (k >= 0) & (k < n)
    for j, name in enumerate(("x", "y")):
        if cols[name] is None:
            raise RuntimeError(f"OMSimulator's result has no plant.{name}")
        xy[k[sel], j] = np.array([float(r[cols[name]]) for r in rows])[sel]
    return wall, wall, xy


def _pure_python_loop(sc, t_end: float, delay: int) -> tuple[float, np.ndarray]:
    """The scenario as a pure Python loop on the project's fastest Python plant (plant.simulation.Plant, numpy)
    and the Python controller; (wall s, x/y at t_k)."""
    from controller import closed_loop

    ctrl = dict(sc.parameters()[system.CONTROLLER])
    plant = sc.parameters()[system.PLANT]
    cl = closed_loop.Scenario(ref_file=str(sc.trajectory), counts_per_rev=float(plant["encoder.counts_per_rev"]),
                              h_max=float(plant["solver.h_max"]), H=sc.step, t_end=t_end, controller_params=ctrl,
                              parameter_set=sc.set_name, delay=delay)
    t0 = time.perf_counter()
    res = closed_loop.run(cl)  # plant_factory default: closed_loop.python_plant_factory
    wall = time.perf_counter() - t0
    return wall, np.column_stack((res.series["x"], res.series["y"]))


def max_deviation(xy: np.ndarray, ref: np.ndarray) -> tuple[float, int]:
    """Largest |x - x_ref| (Euclidean, m) over every instant both have, and how many instants that is."""
    n = min(len(xy), len(ref))
    d = np.hypot(xy[:n, 0] - ref[:n, 0], xy[:n, 1] - ref[:n, 1])
    ok = np.isfinite(d)
    return (float(d[ok].max()) if ok.any() else float("nan")), int(ok.sum())


TOOLS: dict[str, tuple[str, Callable]] = {
    "libcosim": ("libcosim (libcosimpy, from the unzipped .ssp)", _run_libcosim),
    "fmpy_ssp": ("fmpy.ssp.simulate_ssp", _run_fmpy_ssp),
    "omsimulator": ("OMSimulator (../shared/tools/bin)", _run_omsimulator),
    "ecos": ("Ecos (ecospy, NTNU)", _run_ecos),
}


def c_engine_step_costs(sc, repeats: int) -> dict:
    """Each FMU's doStep inside the C engine's loop (median/p10/p90 over `repeats` runs of the scenario)."""
    from ssp.cengine import CEngine

    ctrl, plant = [], []
    with CEngine(parameters=sc.parameters(), master=sc.master) as e:
        for _ in range(repeats):
            e.run(sc.t_end, sc.step, timing=True)
            ctrl.append(e.step_times[:, 0])
            plant.append(e.step_times[:, 1])
    return {"controller_step_us": stats(np.concatenate(ctrl), 1e6), "plant_step_us": stats(np.concatenate(plant), 1e6),
            "repeats": repeats}


def section_closed_loop(quick: bool, build, t_end: float | None = None) -> dict:
    """The shipped .ssp, one scenario, every tool side by side: wall time from the file to the results, the
    stepping loop's real-time factor, and the largest deviation over the whole run from our FMPy master.
    t_end: a shorter horizon than the scenario's (tests)."""
    from ssp.cengine import CEngine
    from ssp.fmus import build_system_ssp
    from ssp.master import CoSimulation
    from ssp.scenario import Scenario

    ssp = build_system_ssp()
    sc = Scenario(master="jacobi")  # the .ssp's scenario; every tool steps it Jacobi (as libcosim and fmpy.ssp)
    t_end, step = t_end or sc.t_end, sc.step
    n = int(round(t_end / step))
    sim_t = n * step
    reps = 2 if quick else 7
    out: dict[str, Any] = {"ssp": str(ssp), "scenario": {"t_end": sim_t, "step": step, "master": "jacobi"},
                           "repetitions": reps, "tools": {}}
    walls: dict[str, list[float]] = {"c_engine": [], "fmpy_master": [], "c_engine_dp54": []}
    loops: dict[str, list[float]] = {"c_engine": [], "fmpy_master": [], "c_engine_dp54": []}
    dp54 = {f"{system.PLANT}.{k}": v for k, v in DP54_SETTINGS.items()}
    xy: dict[str, np.ndarray] = {}
    skipped: dict[str, str] = {}
    _run_engine(CEngine, ssp, t_end, step, "jacobi")  # warm-up (imports, page cache)
    _run_engine(CoSimulation, ssp, t_end, step, "jacobi")
    for name in TOOLS:
        walls[name], loops[name] = [], []
    for _ in range(reps):  # every tool once per repetition, alternated
        for name, cls, over in (("c_engine", CEngine, None), ("fmpy_master", CoSimulation, None),
                                ("c_engine_dp54", CEngine, dp54)):
            w, lp, xy[name] = _run_engine(cls, ssp, t_end, step, "jacobi", over)
            walls[name].append(w)
            loops[name].append(lp)
        for name, (_, fn) in TOOLS.items():
            if name in skipped:
                continue
            try:
                w, lp, xy[name] = fn(ssp, t_end, step)
            except Exception as exc:  # a tool that cannot run this .ssp is a row with the reason, not a crash
                skipped[name] = f"{type(exc).__name__}: {str(exc).strip()[:160]}"
                continue
            walls[name].append(w)
            loops[name].append(lp)
    ref = xy["fmpy_master"]
    rows = []
    labels = {"c_engine": "our C engine (ssp.cengine)", "fmpy_master": "our FMPy master (ssp.master)",
              "c_engine_dp54": "our C engine, plant " + ", ".join(f"{k} {v:g}" for k, v in DP54_SETTINGS.items()),
              **{k: v[0] for k, v in TOOLS.items()}}
    for name in ("c_engine", "fmpy_master", "c_engine_dp54", *TOOLS):
        if name in skipped:
            out["tools"][name] = {"skipped": skipped[name]}
            print(f"closed_loop: {labels[name]} skipped: {skipped[name]}")
            rows.append(row(f".ssp {sim_t:g} s, {labels[name]}: wall [s]", "-", f"skipped: {skipped[name]}"))
            continue
        dev, m = max_deviation(xy[name], ref)
        out["tools"][name] = {"wall_s": stats(walls[name]), "loop_rtf": stats([sim_t / w for w in loops[name]]),
                              "max_deviation_m": dev, "instants_compared": m}
        if name != "c_engine":
            out["tools"][name]["vs_c_engine"] = paired_ratio(walls[name], walls["c_engine"])
        rows.append(row(f".ssp {sim_t:g} s, {labels[name]}: wall file->results [s], max dev vs FMPy master",
                        _fmt(stats(walls["c_engine"]), " s"),
                        f"{_fmt(stats(walls[name]), ' s')}; dev {dev:.2g} m ({m} instants)",
                        _fmt(out["tools"][name].get("vs_c_engine"), "x")))
    lib = out["tools"].get("libcosim", {})
    if "vs_c_engine" in lib:
        rows.append(row("one .ssp scenario: C engine vs libcosim (wall, paired)", _fmt(stats(walls["c_engine"]), " s"),
                        _fmt(lib["wall_s"], " s"), _fmt(lib["vs_c_engine"], "x"),
                        f">= {C_VS_LIBCOSIM_TARGET:g}x faster",
                        lib["vs_c_engine"]["median"] >= C_VS_LIBCOSIM_TARGET))
        lib_dp = paired_ratio(walls["libcosim"], walls["c_engine_dp54"])
        out["tools"]["libcosim"]["vs_c_engine_dp54"] = lib_dp
        rows.append(row("one .ssp scenario: C engine with the plant's Dormand-Prince setting vs libcosim (as shipped)",
                        _fmt(stats(walls["c_engine_dp54"]), " s"), _fmt(lib["wall_s"], " s"), _fmt(lib_dp, "x"),
                        f">= {C_VS_LIBCOSIM_TARGET:g}x faster", lib_dp["median"] >= C_VS_LIBCOSIM_TARGET))
    ecos = out["tools"].get("ecos", {})
    if "wall_s" in ecos:
        ratio = paired_ratio(loops["ecos"], walls["c_engine"])
        ecos["stepping_s"] = stats(loops["ecos"])
        ecos["stepping_vs_c_engine_wall"] = ratio
        rows.append(row("one .ssp scenario: C engine, whole run (alt: Ecos, its stepping alone)",
                        _fmt(stats(walls["c_engine"]), " s"), _fmt(ecos["stepping_s"], " s"), _fmt(ratio, "x"),
                        f">= {C_VS_ECOS_TARGET:g}x faster", ratio["median"] >= C_VS_ECOS_TARGET))
    c_rtf = out["tools"]["c_engine"]["loop_rtf"]
    rows.append(row("closed loop RTF, C engine stepping loop (alt: FMPy master)", _fmt(c_rtf, "x"),
                    _fmt(out["tools"]["fmpy_master"]["loop_rtf"], "x"),
                    _fmt(paired_ratio(loops["fmpy_master"], loops["c_engine"]), "x"),
                    f">= {C_DRIVER_RTF_TARGET:g}x real time", c_rtf["median"] >= C_DRIVER_RTF_TARGET))
    f_rtf = out["tools"]["fmpy_master"]["loop_rtf"]
    rows.append(row("closed loop RTF, FMPy master stepping loop", _fmt(f_rtf, "x"), "-", "-",
                    f">= {LOOP_RTF_TARGET:g}x real time", f_rtf["median"] >= LOOP_RTF_TARGET))
    # the pure-Python loop: the fastest Python plant (numpy) + the Python controller, same scenario
    py_t = min(1.0, sim_t) if quick else sim_t
    py_n = int(round(py_t / step))
    py_walls, fm_walls = [], []
    py_xy = None
    with CoSimulation.from_ssp(ssp, master="jacobi") as sim:
        for _ in range(1 if quick else 2):
            r = sim.run(py_n * step, step)
            fm_walls.append(r.wall_time)
            w, py_xy = _pure_python_loop(sc, py_n * step, delay=1)
            py_walls.append(w)
    py_dev, py_m = max_deviation(py_xy, ref[:py_n])
    out["pure_python"] = {"plant": "plant.simulation.Plant (numpy)", "horizon_s": py_n * step,
                          "rtf": stats([py_n * step / w for w in py_walls]),
                          "fmpy_master_rtf": stats([py_n * step / w for w in fm_walls]),
                          "fmpy_vs_python": paired_ratio(py_walls, fm_walls), "max_deviation_m": py_dev,
                          "instants_compared": py_m}
    rows.append(row(f"closed loop RTF vs pure Python (numpy plant + Python ctrl), {py_n * step:g} s",
                    _fmt(out["pure_python"]["fmpy_master_rtf"], "x"), _fmt(out["pure_python"]["rtf"], "x"),
                    _fmt(out["pure_python"]["fmpy_vs_python"], "x"), f">= {LOOP_VS_PYTHON_TARGET:g}x faster",
                    out["pure_python"]["fmpy_vs_python"]["median"] >= LOOP_VS_PYTHON_TARGET))
    rows.append(row("pure Python loop vs FMPy master, max deviation over the run [m]", f"{py_dev:.2g}",
                    f"{py_m} instants", "-", "same scenario (< 1e-6 m)", py_dev < 1e-6))
    steps = c_engine_step_costs(Scenario(), 2 if quick else 5)  # the default (Gauss-Seidel) scenario
    out["c_engine_steps"] = steps
    fused = c_engine_step_costs(Scenario(estimator="fused"), 2 if quick else 5)
    out["c_engine_steps_fused"] = fused
    cs, ps, fs = steps["controller_step_us"], steps["plant_step_us"], fused["controller_step_us"]
    rows.append(row("controller doStep in C, ekf (in the C engine's loop) [us]", _fmt(cs, " us"), "-", "-",
                    f"<= {CONTROLLER_C_TARGET_US:g} us", cs["median"] <= CONTROLLER_C_TARGET_US))
    rows.append(row("controller doStep in C, fused (in the C engine's loop) [us]", _fmt(fs, " us"), "-", "-",
                    f"<= {CONTROLLER_FUSED_TARGET_US:g} us", fs["median"] <= CONTROLLER_FUSED_TARGET_US))
    rows.append(row("plant doStep 1 ms in C (in the C engine's loop) [us]", _fmt(ps, " us"), "-", "-",
                    f"<= {PLANT_C_TARGET_US:g} us", ps["median"] <= PLANT_C_TARGET_US))
    out["rows"] = rows
    return out


CAMPAIGN_RUNS_TARGET = 80.0  # issue 27: campaign runs/s on 2 workers, every perturbation, ekf and fused


def section_campaign(quick: bool, build, scenario=None) -> dict:
    """ssp.campaign throughput (every perturbation) on warm dask LocalClusters: the C engine in chunks (the
    default) with ekf and fused, with the shipped RK4 plant and the Dormand-Prince setting of the accuracy study,
    on 1 and 2 workers, against the FMPy master on 2: runs/s, alternated campaign by campaign."""
    from dask.distributed import LocalCluster

    from ssp.campaign import PERTURBATIONS, make_specs, run_campaign

    sc = reference_run(scenario)["scenario"]
    runs, reps = (8, 2) if quick else (24, 3)
    fmpy_runs = 2 if quick else 4  # per worker: the FMPy master is several times slower
    dp54 = {"plant": dict(DP54_SETTINGS)}
    # key: (workers, engine, runs per worker, overrides, estimator)
    plan = {"c1": (1, "c", runs, None, "ekf"), "c2": (2, "c", runs, None, "ekf"),
            "c2_fused": (2, "c", runs, None, "fused"), "c2_dp54": (2, "c", runs, dp54, "ekf"),
            "c2_dp54_fused": (2, "c", runs, dp54, "fused"), "fmpy2": (2, "fmpy", fmpy_runs, None, "ekf")}
    tput: dict[str, list[float]] = {k: [] for k in plan}
    run_walls: dict[str, list[float]] = {k: [] for k in plan}
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.WARNING)  # the scheduler's and nannies' INFO lines would bury the table
    clusters = {w: LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=":0",
                                silence_logs=logging.WARNING) for w in (1, 2)}
    specs_of = lambda seed, w, engine, per, over, est: make_specs(  # noqa: E731
        per * w, seed, ["paper"], [est], PERTURBATIONS, sc.trajectory, engine, over, params=sc.params,
        allow_other_robot=sc.allow_other_robot)
    try:
        for w, engine, _, over, est in plan.values():  # warm-up: imports and each worker's engine
            run_campaign(specs_of(99, w, engine, 2, over, est), scheduler=clusters[w].scheduler_address)
        for rep in range(reps):  # alternated, the same draws (seed) in each
            for key, (w, engine, per, over, est) in plan.items():
                rows, wall = run_campaign(specs_of(1 + rep, w, engine, per, over, est),
                                          scheduler=clusters[w].scheduler_address)
                bad = [r["error"] for r in rows if r["error"]]
                if bad:
                    raise RuntimeError(f"campaign ({engine}) run failed: {bad[0]}")
                tput[key].append(len(rows) / wall)
                run_walls[key] += [r["wall_s"] for r in rows]
    finally:
        for cl in clusters.values():
            cl.close()
        quiet.setLevel(level)
    out = {"runs_per_worker": runs, "fmpy_runs_per_worker": fmpy_runs, "repetitions": reps,
           "perturb": list(PERTURBATIONS), "dp54_settings": dict(DP54_SETTINGS), "cores": os.cpu_count(),
           "what": "demo scenario with every perturbation, workers warm, cluster start-up excluded"}
    for key in plan:
        out[f"runs_per_s_{key}"] = stats(tput[key])
        out[f"run_wall_s_{key}"] = stats(run_walls[key])
    out["speedup_2_vs_1"] = paired_ratio(tput["c2"], tput["c1"])
    out["c_vs_fmpy_2"] = paired_ratio(tput["c2"], tput["fmpy2"])
    out["c_dp54_vs_fmpy_2"] = paired_ratio(tput["c2_dp54"], tput["fmpy2"])
    out["per_run_vs_chunk"] = _per_run_vs_chunk(sc, 4 if quick else 12, reps)
    out["c_vs_libcosim"] = _c_vs_libcosim(sc, 4 if quick else 12, reps)
    out["cpu_parallel_speedup"] = cpu_parallel_speedup(3 if quick else 5)
    rk4 = f"plant RK4 h_max {sc.parameters()[system.PLANT].get('solver.h_max', 1e-4):g} s"
    dp = "plant DP54 " + ", ".join(f"{k.split('.')[1]} {v:g}" for k, v in DP54_SETTINGS.items())
    rows = [row("campaign throughput, C engine, ekf, 2 workers (alt: 1) [runs/s]", _fmt(out["runs_per_s_c2"], "/s"),
                _fmt(out["runs_per_s_c1"], "/s"), _fmt(out["speedup_2_vs_1"], "x"))]
    for key, est, solver in (("c2", "ekf", rk4), ("c2_fused", "fused", rk4), ("c2_dp54", "ekf", dp),
                             ("c2_dp54_fused", "fused", dp)):
        alt, ratio = ("-", "-")
        if key in ("c2", "c2_dp54"):
            alt = _fmt(out["runs_per_s_fmpy2"], "/s")
            ratio = _fmt(out["c_vs_fmpy_2" if key == "c2" else "c_dp54_vs_fmpy_2"], "x")
        rows.append(row(f"campaign, 2 workers, {est}, {solver} (alt: FMPy master, ekf, RK4) [runs/s]",
                        _fmt(out[f"runs_per_s_{key}"], "/s"), alt, ratio, f">= {CAMPAIGN_RUNS_TARGET:g} runs/s",
                        out[f"runs_per_s_{key}"]["median"] >= CAMPAIGN_RUNS_TARGET))
    pc = out["per_run_vs_chunk"]
    rows.append(row("campaign, one process, fused: a chunk (alt: run by run, as before) [ms per run]",
                    _fmt(pc["chunk_ms"], " ms"), _fmt(pc["per_run_ms"], " ms"), _fmt(pc["per_run_vs_chunk"], "x")))
    lc = out["c_vs_libcosim"]
    if "skipped" in lc:
        rows.append(row("campaign, one process, ekf: C engine chunk (alt: libcosim, same runs) [ms per run]", "-",
                        f"skipped: {lc['skipped']}"))
    else:
        rows.append(row(f"campaign, one process, ekf: C engine chunk (alt: libcosim, same runs; verdicts equal "
                        f"{lc['same_verdicts']}/{lc['runs']}) [ms per run]", _fmt(lc["c_ms"], " ms"),
                        _fmt(lc["libcosim_ms"], " ms"), _fmt(lc["libcosim_vs_c"], "x")))
    rows.append(row("machine: 2 CPU-bound processes vs 1 (what 2 workers can give)", "-", "-",
                    _fmt(out["cpu_parallel_speedup"], "x")))
    out["rows"] = rows
    return out


def _c_vs_libcosim(sc, n: int, reps: int) -> dict:
    """The same campaign runs (ekf, every perturbation: Jacobi) in one process: our C engine in a chunk against
    libcosim (libcosim_campaign, the shipped .ssp), ms per run, alternated, and how many verdicts agree."""
    from ssp import campaign
    from ssp.fmus import build_system_ssp
    from ssp.scenario import Scenario
    if sc.params is not None or Path(sc.trajectory) != Path(Scenario().trajectory):
        return {"skipped": "the shipped .ssp is the default robot and trajectory's"}
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        return {"skipped": "libcosimpy not installed: pip install '.[test]'"}
    ssp = build_system_ssp()
    c_ms, lib_ms, same, total = [], [], 0, 0
    try:
        for rep in range(reps):
            specs = campaign.make_specs(n, 1 + rep, ["paper"], ["ekf"], campaign.PERTURBATIONS, sc.trajectory)
            t0 = time.perf_counter()
            ours = campaign.run_chunk(specs)
            c_ms.append((time.perf_counter() - t0) / n * 1e3)
            theirs, wall = libcosim_campaign(specs, ssp)
            lib_ms.append(wall / n * 1e3)
            same += sum(a["crossed"] == m.crossed and a["reason"] == m.reason for a, m in zip(ours, theirs))
            total += n
    finally:
        campaign.release_engines()
    return {"runs": total, "same_verdicts": same, "c_ms": stats(c_ms), "libcosim_ms": stats(lib_ms),
            "libcosim_vs_c": paired_ratio(lib_ms, c_ms)}


def _per_run_vs_chunk(sc, n: int, reps: int) -> dict:
    """One process, the fused estimator, every perturbation: ms per run of ssp.campaign.run_chunk (one engine call
    for the chunk, the verdict at once) against run_one (each run its own engine call and verdict: the campaign
    before chunks), alternated on the same draws."""
    from ssp import campaign
    specs = lambda seed: campaign.make_specs(n, seed, ["paper"], ["fused"], campaign.PERTURBATIONS,  # noqa: E731
                                             sc.trajectory, params=sc.params, allow_other_robot=sc.allow_other_robot)
    per_run, chunk = [], []
    try:
        campaign.run_chunk(specs(99)[:2])  # warm-up: this process's engine
        for rep in range(reps):
            s = specs(1 + rep)
            t0 = time.perf_counter()
            campaign.run_chunk(s)
            chunk.append((time.perf_counter() - t0) / n * 1e3)
            t0 = time.perf_counter()
            for x in s:
                campaign.run_one(x)
            per_run.append((time.perf_counter() - t0) / n * 1e3)
    finally:
        campaign.release_engines()
    return {"runs": n, "chunk_ms": stats(chunk), "per_run_ms": stats(per_run),
            "per_run_vs_chunk": paired_ratio(per_run, chunk)}


_SPIN = "import time\nt=time.perf_counter()\ns=0\nfor i in range(3_000_000): s+=i*i\nprint(time.perf_counter()-t)"


def cpu_parallel_speedup(pairs: int) -> dict[str, float]:
    """Throughput of 2 concurrent CPU-bound Python processes over 1 (2.0 on two free cores), paired."""
    import sys

    def spin(k: int) -> list[float]:
        procs = [subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE, text=True)
                 for _ in range(k)]
        return [float(p.communicate()[0]) for p in procs]

    ratios = []
    for _ in range(pairs):
        one = spin(1)[0]
        two = max(spin(2))
        ratios.append(2.0 * one / two)
    return stats(ratios)


def section_gateway(quick: bool, build) -> dict:
    """The CAN gateway's lock-step cycle (simulated drives, virtual bus): our FMUs vs the Python backends."""
    try:
        from controller.gateway import bench as gw
    except Exception as exc:  # the gateway is optional for the benchmark
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}",
                "rows": [row("gateway lock-step cycle", "not available")]}
    cycles, reps = (400, 2) if quick else (2000, 3)
    fmu, py = [], []
    try:
        for _ in range(reps):
            a = gw.lockstep_cost("cia402", cycles, controller="fmu", plant="fmu")
            b = gw.lockstep_cost("cia402", cycles, controller="python", plant="python")
            fmu.append(a["median_cycle_us"])
            py.append(b["median_cycle_us"])
    except Exception as exc:
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}",
                "rows": [row("gateway lock-step cycle", "not available")]}
    out = {"available": True, "protocol": "cia402", "cycles": cycles, "repetitions": reps,
           "fmu_cycle_us": stats(fmu), "python_cycle_us": stats(py), "python_vs_fmu": paired_ratio(py, fmu),
           "last_fmu_split": a, "target_us": gw.TARGET_US}
    out["rows"] = [row("gateway lock-step cycle, CiA 402 (alt: Python backends) [us]",
                       _fmt(out["fmu_cycle_us"], " us"), _fmt(out["python_cycle_us"], " us"),
                       _fmt(out["python_vs_fmu"], "x"), f"<= {gw.TARGET_US:g} us",
                       out["fmu_cycle_us"]["median"] <= gw.TARGET_US)]
    # Against the wall clock (1 kHz), the drives in their own process (drive_sim over udp_loopback): the gateway's
    # own work per cycle, and N real-time 4.8 s crossings. The machine is shared: the load average is reported.
    seconds, runs = (0.5, 2) if quick else (2.0, 10)
    out["realtime"], out["crossings"] = {}, {}
    for proto in ("cia402", "odrive"):
        try:
            rt = gw.realtime_run(proto, seconds)
            cr = gw.realtime_crossings(proto, runs)
        except Exception as exc:
            out["rows"].append(row(f"gateway real-time 1 kHz, {proto}", f"not available: {exc}"))
            continue
        out["realtime"][proto], out["crossings"][proto] = rt, cr
        load = cr["load_average"][0][0]
        out["rows"].append(row(f"gateway work per real-time cycle, drives out of process, {proto}: median / p99",
                               f"{rt['work_median_us']:.0f} / {rt['work_p99_us']:.0f} us",
                               f"controller {rt['controller_median_us']:.0f} us, load {load:g}",
                               target=f"<= {gw.WORK_TARGET_US:g} us median",
                               met=rt["work_median_us"] <= gw.WORK_TARGET_US))
        out["rows"].append(row(f"gateway real-time 4.8 s crossings, {proto}: crossed of {runs}; lateness p50/p99/max",
                               f"{cr['crossed']} of {runs}",
                               f"{cr['lateness_p50_us']:.3g} / {cr['lateness_p99_us']:.3g} / "
                               f"{cr['lateness_max_us']:.4g} us, load {load:g}",
                               target=f">= {gw.CROSSINGS_TARGET} of 10",
                               met=cr["crossed"] >= gw.CROSSINGS_TARGET * runs / 10))
    try:  # the host alone (a C loop of the same clock, no bus, no work): the bound of the crossings rows
        hb = gw.host_baseline(runs)
    except Exception as exc:
        out["rows"].append(row("host alone, the cycle's clock in C", f"not available: {exc}"))
        return out
    out["host_baseline"] = hb
    cpus = " / ".join(f"{k}: max {v['lateness_max_us']:.4g} us, {v['stalls_beyond_budget']} beyond"
                      for k, v in hb.items() if k.startswith("cpu"))
    out["rows"].append(row(f"host alone (C clock loop, no bus, SCHED_FIFO on both CPUs): 4.8 s windows without a "
                           f"stall beyond the budget, of {runs}", f"{hb['crossings_possible']} of {runs}",
                           f"{cpus}, load {hb['load_average'][0][0]:g}", target="(the bound of the row above)",
                           met=hb["crossings_possible"] >= gw.CROSSINGS_TARGET * runs / 10))
    return out


def table_rows(results: dict) -> list[dict[str, str]]:
    """The table: the C-driver rows of ssp.bench's own sections (plant, controller), then every section's rows."""
    rows = []
    plant = results.get("plant")
    if isinstance(plant, dict) and isinstance(plant.get("c"), dict):
        c = plant["c"]
        rows.append(row("plant doStep 1 ms in C (bench_driver, synthetic tau) [us]", f"{c['median_us']:.3g} us",
                        f"FMPy {plant['fmpy']['median_us']:.3g} us", "-", f"<= {PLANT_C_TARGET_US:g} us",
                        c["median_us"] <= PLANT_C_TARGET_US))
    ctrl = results.get("controller")
    if isinstance(ctrl, dict) and isinstance(ctrl.get("c"), dict) and "median_us" in ctrl["c"]:
        c = ctrl["c"]
        rows.append(row("controller doStep in C (bench_driver) [us]", f"{c['median_us']:.3g} us",
                        f"FMPy {ctrl['fmpy']['median_us']:.3g} us" if "fmpy" in ctrl else "-", "-",
                        f"<= {CONTROLLER_C_TARGET_US:g} us", c["median_us"] <= CONTROLLER_C_TARGET_US))
    for name in (*SECTIONS, "plant-accuracy"):
        sec = results.get(name)
        if isinstance(sec, dict):
            rows.extend(sec.get("rows", []))
    return rows


def section_fmu_log(quick: bool, build, scenario=None) -> dict:
    """The FMPy master's closed loop with the FMUs' warning/error log categories only (controller.fmu_log, the default)
    against every category on (debug; what the master did before: a logger callback on every FMI call)."""
    from ssp.master import CoSimulation
    from ssp.scenario import Scenario

    sc, t_end, reps = scenario or Scenario(), (0.5 if quick else 2.0), (3 if quick else 9)
    sims = {d: CoSimulation(parameters=sc.parameters(), debug=d) for d in (False, True)}
    walls: dict[bool, list[float]] = {False: [], True: []}
    try:
        for _ in range(reps):  # interleaved, so both see the same machine load
            for d, sim in sims.items():
                walls[d].append(sim.run(t_end, 1e-3).wall_time / t_end * 1e3)  # ms per simulated second
    finally:
        for sim in sims.values():
            sim.close()
    out = {"filtered_ms_per_s": stats(walls[False]), "all_ms_per_s": stats(walls[True]),
           "ratio": paired_ratio(walls[True], walls[False])}
    out["rows"] = [row("closed loop, FMPy master, FMU log: warnings/errors only [ms per s simulated]",
                       _fmt(out["filtered_ms_per_s"], " ms"), f"all categories {_fmt(out['all_ms_per_s'], ' ms')}",
                       f"{out['ratio']['median']:.2f}x", "-")]
    return out


SECTIONS: dict[str, Callable[[bool, object], dict]] = {
    "controller_step": section_controller_step,
    "plant_step": section_plant_step,
    "closed_loop": section_closed_loop,
    "campaign": section_campaign,
    "gateway": section_gateway,
    "fmu_log": section_fmu_log,
}

__all__ = ["SECTIONS", "table_rows", "stats", "paired_ratio", "row", "format_table", "reference_run", "pythonfmu_fmu",
           "max_deviation", "c_engine_step_costs", "TOOLS", "section_controller_step", "section_plant_step",
           "section_closed_loop", "section_campaign",
           "section_gateway"]


def libcosim_campaign(specs: list, ssp: Path) -> tuple[list, float]:
    """The campaign's runs (ssp.campaign specs, every perturbation, so Jacobi as libcosim steps) in libcosim, from
    the unzipped .ssp: each run a fresh execution with its draws as initial values, the signals the verdict reads
    observed at every step and judged by controller.metrics; (each run's Metrics, wall s of the runs)."""
    import zipfile

    from fmpy import read_model_description
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from ssp import campaign
    from ssp.run import RECORDED, judge_batch

    log_output_level(CosimLogLevel.ERROR)
    types = {c: {v.name: v.type for v in read_model_description(str(system.fmu_path(c))).modelVariables}
             for c in (system.PLANT, system.CONTROLLER)}
    _, base = campaign._base(specs[0])
    model, plan, t_end = base.parameters(), base.plan, base.t_end
    n = int(round(t_end / base.step))
    grid = base.step * np.arange(n)
    out = []
    with tempfile.TemporaryDirectory(prefix="fivebar-libcosim-campaign-") as d:
        zipfile.ZipFile(ssp).extractall(d)
        t0 = time.perf_counter()
        for s in specs:
            _, plant, ctrl, master = campaign.draw(s.seed, s.index, s.perturb, base, model)
            if master != "jacobi":
                raise ValueError("libcosim steps Jacobi: the campaign needs the delay perturbation")
            ex = CosimExecution.from_ssp_file(ssp_path=d)
            idx = {i.name.decode(): i.index for i in ex.slave_infos()}
            vrs = {c: {v.name.decode(): v.reference for v in ex.slave_variables(idx[c])} for c in idx}
            for comp, vals in ((system.PLANT, plant), (system.CONTROLLER, ctrl)):
                for k, v in vals.items():
                    kind = types[comp][k]
                    if kind == "Real":
                        ex.real_initial_value(idx[comp], vrs[comp][k], float(v))
                    elif kind == "Boolean":
                        ex.boolean_initial_value(idx[comp], vrs[comp][k], bool(v))
                    else:
                        ex.integer_initial_value(idx[comp], vrs[comp][k], int(v))
            obs = CosimObserver.create_time_series(buffer_size=n + 2)
            ex.add_observer(observer=obs)
            kinds = {}
            for key in RECORDED:
                comp, name = key.split(".", 1)
                kinds[key] = CosimVariableType.REAL if types[comp][name] == "Real" else CosimVariableType.INTEGER
                obs.start_time_series(idx[comp], vrs[comp][name], kinds[key])
            # one step more: a controller output computed at t_k is observed at t_(k+1)
            if not ex.simulate_until(target_time=int(round((n + 1) * base.step * 1e9))):
                raise RuntimeError("libcosim: simulate_until failed")
            signals = {}
            for key in RECORDED:
                comp, name = key.split(".", 1)
                get = (obs.time_series_real_samples if kinds[key] == CosimVariableType.REAL
                       else obs.time_series_integer_samples)
                times, _, values = get(idx[comp], vrs[comp][name], from_step=0, sample_count=n + 2)
                k = np.rint(np.asarray(times) * 1e-9 / base.step).astype(int) - (comp == system.CONTROLLER)
                row = np.full(n, np.nan)
                sel = (k >= 0) & (k < n)
                row[k[sel]] = np.asarray(values, dtype=float)[sel]
                signals[key] = row[None]
            limit = float(ctrl.get("ctrl.tau_max", base.tau_max))
            out.append(judge_batch(SimpleNamespace(time=grid, signals=signals), plan, limit)[0])
        wall = time.perf_counter() - t0
    return out, wall
