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
- ``closed_loop``: the demo scenario (``ssp.scenario.Scenario()``) through the FMPy master, through the C driver
  ``cosim_driver`` (both FMUs without Python), and as a pure Python loop (``controller.closed_loop.run`` with the
  pinocchio plant and the Python controller); real-time factors, paired per repetition. The C driver also gives
  each FMU's doStep cost inside the loop (the C targets) and a final pose that must match the FMPy master's.
- ``campaign``: ``ssp.campaign`` throughput (runs/s) on a dask LocalCluster with 1 and 2 workers.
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
import shutil
import subprocess
import tempfile
import time
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ssp import system

BENCH_EXTRA = "pip install '.[bench]'"
CONTROLLER_C_TARGET_US = 5.0
PLANT_C_TARGET_US = 20.0
LOOP_VS_PYTHON_TARGET = 10.0  # our FMPy closed loop at least 10x faster than the pure-Python pinocchio loop
LOOP_RTF_TARGET = 20.0  # ... and at least 20x faster than real time
C_DRIVER_RTF_TARGET = 500.0
PYTHONFMU_TARGET = 10.0  # the pythonfmu3 controller step at least 10x slower than ours
CONTROLLER_INPUTS = tuple(b for s, _, d, b in system.CONNECTIONS if d == system.CONTROLLER)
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


@lru_cache(maxsize=1)
def reference_run() -> dict[str, Any]:
    """One FMPy run of the demo scenario: the controller's inputs and the plant's torques at each step."""
    from ssp.master import CoSimulation
    from ssp.scenario import Scenario

    sc = Scenario()
    with CoSimulation(parameters=sc.parameters(), master=sc.master) as sim:
        res = sim.run(sc.t_end, sc.step)
        final = _final_pose(sim, res)
    s = res.signals
    # row k: the plant's outputs at t_k (what the controller sees at step k) and the controller's tau_k (what
    # drives the plant over [t_k, t_k+1), Gauss-Seidel)
    ctrl_in = np.column_stack([s[f"{system.PLANT}.{a}"] for _, a, d, _ in system.CONNECTIONS
                               if d == system.CONTROLLER])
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
    """The pythonfmu3 FMU (FMI 3) through FMPy's FMU3Slave, values moved with raw fmi3SetFloat64/GetFloat64."""

    def __init__(self, fmu: Path, params_file: Path, inputs: Sequence[str]):
        from fmpy import extract, read_model_description
        from fmpy.fmi3 import FMU3Slave, fmi3Boolean, fmi3Float64

        self.md = read_model_description(str(fmu))
        self._unzip = extract(str(fmu))
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self._unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="pythonfmu3")
        v = {x.name: x for x in self.md.modelVariables}
        self.fmu.instantiate()
        self.fmu.setString([v["params_file"].valueReference], [str(params_file)])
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
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self._unzip, ignore_errors=True)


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
def section_controller_step(quick: bool, build) -> dict:
    """One controller step: our C FMU (FMPy), the Python reference direct, the pythonfmu3 FMU (FMPy)."""
    ref = reference_run()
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


def section_plant_step(quick: bool, build) -> dict:
    """One 1 ms plant step (h_max = 1e-4 s): the plant FMU through FMPy and the pinocchio plant in Python."""
    ref = reference_run()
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


def _driver_config(path: Path, sc, unzip: dict[str, Path], mds: dict, t_end: float, step: float,
                   repeats: int) -> None:
    """The cosim_driver's config: binaries, parameters by value reference, CONNECTIONS, outputs, run."""
    kinds = {"Real": "R", "Integer": "I", "Enumeration": "I", "Boolean": "B", "String": "S"}
    lines = []
    for comp in (system.PLANT, system.CONTROLLER):
        md = mds[comp]
        ident = md.coSimulation.modelIdentifier
        so = unzip[comp] / "binaries" / "linux64" / f"{ident}.so"
        lines.append(f"{comp} {so} {md.guid} {(unzip[comp] / 'resources').as_uri()}")
    params = sc.parameters()
    for comp, tag in ((system.PLANT, "P"), (system.CONTROLLER, "C")):
        v = {x.name: x for x in mds[comp].modelVariables}
        for name, value in params[comp].items():
            var = v[name]
            kind = kinds[var.type]
            text = str(int(value)) if kind in "IB" else (repr(float(value)) if kind == "R" else str(value))
            lines.append(f"param {tag} {kind} {var.valueReference} {text}")
    vp = {x.name: x.valueReference for x in mds[system.PLANT].modelVariables}
    vc = {x.name: x.valueReference for x in mds[system.CONTROLLER].modelVariables}
    for s, a, d, b in system.CONNECTIONS:
        if s == system.PLANT:
            lines.append(f"link P2C {vp[a]} {vc[b]}")
        else:
            lines.append(f"link C2P {vc[a]} {vp[b]}")
    lines.append(f"out {vp['x']} {vp['y']} {vp['kappa']}")
    lines.append(f"run {t_end!r} {step!r} {repeats}")
    path.write_text("\n".join(lines) + "\n")


class CDriver:
    """The demo scenario in cosim_driver (both FMUs' binaries, no Python in the loop)."""

    def __init__(self, driver: Path, build, sc, tmp: Path):
        from fmpy import extract, read_model_description

        self.driver, self.sc, self.tmp = driver, sc, tmp
        self.mds, self.unzip = {}, {}
        for comp in (system.PLANT, system.CONTROLLER):
            fmu = build.fmus[system.COMPONENTS[comp]]
            self.mds[comp] = read_model_description(str(fmu))
            self.unzip[comp] = Path(extract(str(fmu), unzipdir=str(tmp / comp)))

    def run(self, repeats: int = 1, t_end: float | None = None) -> dict:
        cfg = self.tmp / f"cosim_{repeats}.txt"
        _driver_config(cfg, self.sc, self.unzip, self.mds, t_end or self.sc.t_end, self.sc.step, repeats)
        res = subprocess.run([str(self.driver), str(cfg)], capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            raise RuntimeError(f"cosim_driver failed ({res.returncode}): {res.stderr.strip()[-500:]}")
        return json.loads(res.stdout)


def _pure_python_loop(sc, t_end: float) -> tuple[float, dict]:
    """The same scenario as a pure Python loop (pinocchio plant + Python controller); (wall s, final outputs)."""
    from controller import closed_loop
    from plant.pinocchio_sim import pinocchio_plant_factory

    ctrl = dict(sc.parameters()[system.CONTROLLER])
    plant = sc.parameters()[system.PLANT]
    cl = closed_loop.Scenario(ref_file=str(sc.trajectory), counts_per_rev=float(plant["encoder.counts_per_rev"]),
                              h_max=float(plant["solver.h_max"]), H=sc.step, t_end=t_end, controller_params=ctrl,
                              parameter_set=sc.set_name)
    t0 = time.perf_counter()
    res = closed_loop.run(cl, plant_factory=pinocchio_plant_factory)
    wall = time.perf_counter() - t0
    S = res.series
    return wall, {"x": float(S["x"][-1]), "y": float(S["y"][-1]), "t": float(S["t"][-1]) + sc.step}


def section_closed_loop(quick: bool, build) -> dict:
    """The demo scenario: FMPy master, the C driver, the pure Python loop; real-time factors, paired."""
    from ssp.master import CoSimulation

    ref = reference_run()
    sc = ref["scenario"]
    t_end, step = sc.t_end, sc.step
    n = int(round(t_end / step))
    sim_t = n * step
    pairs = 5 if quick else 15
    py_pairs, py_t = (2, 0.3) if quick else (3, sim_t)
    out: dict[str, Any] = {"scenario": {"t_end": sim_t, "step": step, "law": sc.law, "estimator": sc.estimator,
                                        "master": sc.master}}
    rows = []
    driver = build.bench_driver.parent / "cosim_driver" if build.bench_driver is not None else None
    fmpy_rtf, c_rtf, fmpy_short, py_rtf = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="fivebar-bench-") as tmp, \
            CoSimulation(parameters=sc.parameters(), master=sc.master) as sim:
        cd = CDriver(driver, build, sc, Path(tmp)) if driver is not None and driver.is_file() else None
        sim.run(t_end, step)  # warm-up
        if cd is not None:
            cd.run(1)
        final_fmpy = None
        for _ in range(pairs):
            r = sim.run(t_end, step)
            fmpy_rtf.append(sim_t / r.wall_time)
            final_fmpy = _final_pose(sim, r)
            if cd is not None:
                c = cd.run(1)
                c_rtf.append(sim_t / c["wall_s"][0])
        for _ in range(py_pairs):  # same horizon for both: the whole scenario (full) or its start (quick)
            r = sim.run(py_t, step)
            fmpy_short.append(round(py_t / step) * step / r.wall_time)
            wall, final_py = _pure_python_loop(sc, py_t)
            py_rtf.append(final_py["t"] / wall)
            # both record the plant at t_k before step k: compare their last rows (the same instant)
            py_dx = math.hypot(final_py["x"] - float(r["plant.x"][-1]), final_py["y"] - float(r["plant.y"][-1]))
        out["fmpy"] = {"rtf": stats(fmpy_rtf), "final": final_fmpy, "runs": pairs}
        rows.append(row(f"closed loop, FMPy master, RTF ({sim_t:g} s demo)", _fmt(out["fmpy"]["rtf"], "x"),
                        "-", "-", f">= {LOOP_RTF_TARGET:g}x real time",
                        out["fmpy"]["rtf"]["median"] >= LOOP_RTF_TARGET))
        out["pure_python"] = {"rtf": stats(py_rtf), "fmpy_rtf_same_horizon": stats(fmpy_short),
                              "horizon_s": py_t, "runs": py_pairs, "last_sample": final_py,
                              "last_sample_vs_fmpy_m": py_dx,
                              "fmpy_vs_python": paired_ratio(fmpy_short, py_rtf)}
        out["pure_python"]["fmpy_vs_python"]["target"] = LOOP_VS_PYTHON_TARGET
        rows.append(row(f"closed loop RTF vs pure Python (pinocchio + Python ctrl), {py_t:g} s",
                        _fmt(out["pure_python"]["fmpy_rtf_same_horizon"], "x"),
                        _fmt(out["pure_python"]["rtf"], "x"), _fmt(out["pure_python"]["fmpy_vs_python"], "x"),
                        f">= {LOOP_VS_PYTHON_TARGET:g}x faster",
                        out["pure_python"]["fmpy_vs_python"]["median"] >= LOOP_VS_PYTHON_TARGET))
        rows.append(row("pure Python loop vs FMPy master, last sample [m]", f"{py_dx:.2g}", "-", "-",
                        "same scenario (< 1e-6 m)", py_dx < 1e-6))
        if cd is None:
            out["c_driver"] = "not built (fivebar build builds cosim_driver on POSIX)"
            rows.append(row("closed loop, C driver, RTF", "not built", "-", "-", f">= {C_DRIVER_RTF_TARGET:g}x"))
        else:
            steps = cd.run(3 if quick else 10)
            dx = math.hypot(steps["final"]["x"] - final_fmpy[0], steps["final"]["y"] - final_fmpy[1])
            out["c_driver"] = {"rtf": stats(c_rtf), "fmpy_vs_c": paired_ratio(c_rtf, fmpy_rtf),
                               "controller_step_us": steps["controller_step_us"],
                               "plant_step_us": steps["plant_step_us"], "final": steps["final"],
                               "final_vs_fmpy_m": dx, "repeats_for_steps": steps["repeats"]}
            out["c_driver"]["fmpy_vs_c"]["what"] = "C driver RTF / FMPy master RTF, paired"
            rows.append(row("closed loop RTF, C driver (alt: FMPy master)", _fmt(out["c_driver"]["rtf"], "x"),
                            _fmt(out["fmpy"]["rtf"], "x"), _fmt(out["c_driver"]["fmpy_vs_c"], "x"),
                            f">= {C_DRIVER_RTF_TARGET:g}x real time",
                            out["c_driver"]["rtf"]["median"] >= C_DRIVER_RTF_TARGET))
            cs, ps = steps["controller_step_us"], steps["plant_step_us"]
            rows.append(row("controller doStep in C (in the loop) [us]", _fmt(cs, " us"), "-", "-",
                            f"<= {CONTROLLER_C_TARGET_US:g} us", cs["median"] <= CONTROLLER_C_TARGET_US))
            rows.append(row("plant doStep 1 ms in C (in the loop) [us]", _fmt(ps, " us"), "-", "-",
                            f"<= {PLANT_C_TARGET_US:g} us", ps["median"] <= PLANT_C_TARGET_US))
            rows.append(row("C driver final pose vs FMPy master [m]", f"{dx:.2g}", "-", "-", "same run", dx < 1e-9))
    out["rows"] = rows
    return out


def section_campaign(quick: bool, build) -> dict:
    """ssp.campaign throughput on dask LocalClusters of 1 and 2 workers: runs/s once the workers are warm."""
    from dask.distributed import LocalCluster

    from ssp.campaign import PERTURBATIONS, make_specs, run_campaign

    sc = reference_run()["scenario"]
    runs, reps = (4, 2) if quick else (8, 3)
    tput: dict[int, list[float]] = {1: [], 2: []}
    run_walls: dict[int, list[float]] = {1: [], 2: []}
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.WARNING)  # the scheduler's and nannies' INFO lines would bury the table
    clusters = {w: LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=":0",
                                silence_logs=logging.WARNING) for w in (1, 2)}
    try:
        for w, cl in clusters.items():  # warm-up: imports and each worker's CoSimulation
            run_campaign(make_specs(2 * w, 99, ["paper"], ["ours"], PERTURBATIONS, sc.trajectory),
                         scheduler=cl.scheduler_address)
        for rep in range(reps):  # 1 and 2 workers alternated, the same draws (seed) in both
            for w, cl in clusters.items():
                specs = make_specs(runs * w, 1 + rep, ["paper"], ["ours"], PERTURBATIONS, sc.trajectory)
                rows, wall = run_campaign(specs, scheduler=cl.scheduler_address)
                tput[w].append(len(rows) / wall)
                run_walls[w] += [r["wall_s"] for r in rows]
    finally:
        for cl in clusters.values():
            cl.close()
        quiet.setLevel(level)
    out = {"runs_per_worker": runs, "repetitions": reps, "perturb": list(PERTURBATIONS),
           "what": "demo scenario with every perturbation, workers warm, cluster start-up excluded",
           "runs_per_s_1": stats(tput[1]), "runs_per_s_2": stats(tput[2]),
           "run_wall_s_1": stats(run_walls[1]), "run_wall_s_2": stats(run_walls[2]),
           "speedup_2_vs_1": paired_ratio(tput[2], tput[1]), "cores": os.cpu_count()}
    out["cpu_parallel_speedup"] = cpu_parallel_speedup(3 if quick else 5)
    out["rows"] = [row("campaign throughput, 2 workers (alt: 1) [runs/s]", _fmt(out["runs_per_s_2"], "/s"),
                       _fmt(out["runs_per_s_1"], "/s"), _fmt(out["speedup_2_vs_1"], "x")),
                   row("machine: 2 CPU-bound processes vs 1 (what 2 workers can give)", "-", "-",
                       _fmt(out["cpu_parallel_speedup"], "x"))]
    return out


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
    for name in SECTIONS:
        sec = results.get(name)
        if isinstance(sec, dict):
            rows.extend(sec.get("rows", []))
    return rows


def section_fmu_log(quick: bool, build) -> dict:
    """The FMPy master's closed loop with the FMUs' warning/error log categories only (ssp.fmu_log, the default)
    against every category on (debug; what the master did before: a logger callback on every FMI call)."""
    from ssp.master import CoSimulation
    from ssp.scenario import Scenario

    sc, t_end, reps = Scenario(), (0.5 if quick else 2.0), (3 if quick else 9)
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
           "CDriver", "section_controller_step", "section_plant_step", "section_closed_loop", "section_campaign",
           "section_gateway"]
