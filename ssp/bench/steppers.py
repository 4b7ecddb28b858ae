"""The raw FMU steppers the side-by-side sections alternate step by step: our FMI 2 FMUs (through
``ssp.master.Component``, so the wrapper), the pythonfmu3 controller (FMI 3, through ``controller.fmu_instance``),
the Python reference controller called directly, pinocchio's forward dynamics."""

from __future__ import annotations

import ctypes
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np


class _Fmi2Stepper:
    """One FMI 2 instance through FMPy, values moved with raw fmi2SetReal/fmi2GetReal (as ssp.master does)."""

    def __init__(self, name: str, fmu: Path, parameters: dict, inputs: Sequence[str], t_end: float):
        from fivebar.ssp.master import Component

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

    script = Path(__file__).with_name("pythonfmu_slave.py")
    fmu = out_dir / "FiveBarControllerPy.fmu"
    if not fmu.is_file() or fmu.stat().st_mtime < script.stat().st_mtime:
        out_dir.mkdir(parents=True, exist_ok=True)
        FmuBuilder.build_FMU(script, dest=out_dir)
    return fmu


class _PythonFmuStepper:
    """The pythonfmu3 FMU (FMI 3) through the wrapper's FMU3Slave, values moved with raw fmi3SetFloat64/GetFloat64."""

    def __init__(self, fmu: Path, params_file: Path, inputs: Sequence[str]):
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        from fivebar.controller.fmu_instance import FmuInstance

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
        from fivebar.controller.python_controller import PythonController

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


class _PinocchioStepper:
    def __init__(self, plant_params: dict):
        from fivebar.plant.params import FiveBarParams, MODEL_KEYS
        from fivebar.plant.pinocchio_sim import PinocchioPlant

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
