"""`fivebar bench --section plant` and `--section controller`: what one doStep of each FMU costs. The plant
section times one 1 ms plant doStep (solver.h_max = 1e-4 s, 10 RK4 substeps + projection) through FMPy and
through a small C driver (fmu_src/tools/bench_driver.c, built by `fivebar build`); the controller section one
controller doStep (paper law, EKF on 2^17 encoders, default trajectory) the same two ways; each reports the
median."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import time
from pathlib import Path

PLANT_TARGET_US = 20.0  # issue 4: at most 20 us per 1 ms step in C
CONTROLLER_TARGET_US = 1.0  # the controller's doStep in C (paper law + EKF; issue 27, was 5 us)


def plant_fmpy(fmu: Path, n_steps: int, step: float = 1e-3, h_max: float = 1e-4) -> dict[str, float]:
    """Median wall time of fmi2DoStep through FMPy's FMU2Slave (ctypes call overhead included)."""
    import math

    from fivebar.controller.fmu_instance import FmuInstance

    with FmuInstance(fmu, "bench", kind="bench") as inst:
        inst.initialize(0.0, None, {"solver.h_max": h_max})
        slave = inst.fmu
        tau_vr = [inst.vr("tau1"), inst.vr("tau2")]
        dts = []
        t = 0.0
        for _ in range(n_steps):
            slave.setReal(tau_vr, [0.02 * math.sin(2 * math.pi * t), -0.02 * math.cos(2 * math.pi * t)])
            t0 = time.perf_counter_ns()
            slave.doStep(t, step)
            dts.append(time.perf_counter_ns() - t0)
            t += step
    return {"median_us": statistics.median(dts) / 1e3, "mean_us": statistics.fmean(dts) / 1e3,
            "n_steps": n_steps, "step": step, "h_max": h_max}


def plant_c(driver: Path, fmu_so: Path, guid: str, vrs: dict[str, int], n_steps: int, step: float = 1e-3,
            h_max: float = 1e-4) -> dict[str, float]:
    """Median wall time of fmi2DoStep called from C (bench_driver dlopen-ing the FMU's binary)."""
    env = {**os.environ, "FIVEBAR_BENCH_VRS": f"{vrs['tau1']},{vrs['tau2']},{vrs['solver.h_max']}"}
    res = subprocess.run([str(driver), str(fmu_so), guid, repr(step), str(n_steps), repr(h_max)],
                         capture_output=True, text=True, env=env, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(f"bench_driver failed ({res.returncode}): {res.stderr.strip()}")
    return {**json.loads(res.stdout), "h_max": h_max}


def section_plant(quick: bool, build) -> dict:
    """One 1 ms plant doStep with h_max = 1e-4 s: FMPy and C."""
    from fivebar.controller.fmu_instance import Unpacked

    fmu = build.fmus["FiveBarPlant"]
    n_py, n_c = (300, 2000) if quick else (3000, 20000)
    out = {"fmpy": plant_fmpy(fmu, n_py)}
    if build.bench_driver is not None:
        u = Unpacked(fmu, "bench")  # the binary the C driver loads, as FmuInstance unpacks it
        try:
            vrs = {n: v.valueReference for n, v in u.variables.items()}
            out["c"] = plant_c(build.bench_driver, u.binary, u.md.guid, vrs, n_c)
        finally:
            u.close()
        out["c"]["target_us"] = PLANT_TARGET_US
        out["c"]["within_target"] = out["c"]["median_us"] <= PLANT_TARGET_US
    return out


def controller_inputs(path: Path, counts_per_rev: int = 2 ** 17, H: float = 1e-3) -> int:
    """Encoder readings of a robot on the default trajectory (IGM of x_d(t_k), quantized): rows "q11 q21"."""
    import math

    import numpy as np

    from fivebar.controller import trajectory as trj
    from fivebar.controller.reference_player import ReferencePlayer
    from fivebar.plant import kinematics as kin
    from fivebar.plant.params import load

    model = load().model
    player = ReferencePlayer(trj.default_path("ts"))
    wm = tuple(player.meta["working_modes"])
    D = 2 * math.pi / counts_per_rev
    rows = []
    for k in range(int(round(player.duration / H)) + 1):
        q = kin.igm(model, player.sample(k * H)[0], wm)
        rows.append(D * np.round(q / D))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.array(rows), fmt="%.17g")
    return len(rows)


def controller_fmpy(fmu: Path, inputs: Path, n_steps: int, step: float = 1e-3) -> dict[str, float]:
    """Median wall time of the controller's fmi2DoStep through FMPy's FMU2Slave (inputs set outside the timing)."""
    import numpy as np

    from fivebar.controller.fmu_instance import FmuInstance

    q = np.loadtxt(inputs)
    with FmuInstance(fmu, "bench", kind="bench") as inst:
        inst.initialize(0.0, None)
        slave = inst.fmu
        vr_q = [inst.vr("q11_meas"), inst.vr("q21_meas")]
        dts = []
        t = 0.0
        for k in range(min(n_steps, len(q))):
            slave.setReal(vr_q, [float(q[k, 0]), float(q[k, 1])])
            t0 = time.perf_counter_ns()
            slave.doStep(t, step)
            dts.append(time.perf_counter_ns() - t0)
            t += step
        status = inst.get("status")
    return {"median_us": statistics.median(dts) / 1e3, "mean_us": statistics.fmean(dts) / 1e3,
            "n_steps": len(dts), "step": step, "final_status": int(status)}


def section_controller(quick: bool, build) -> dict:
    """One controller doStep (paper law, EKF on 2^17 encoders, default trajectory): FMPy and C."""
    from fivebar.controller.fmu_instance import Unpacked

    fmu = build.fmus["FiveBarController"]
    inputs = build.build_dir / "bench" / "controller_inputs.txt"
    n_rows = controller_inputs(inputs)
    out = {"fmpy": controller_fmpy(fmu, inputs, 1000 if quick else n_rows), "law": "paper", "estimator": "ekf"}
    if build.bench_driver is not None:
        u = Unpacked(fmu, "bench")  # the binary and resources the C driver loads, as FmuInstance unpacks them
        try:
            vrs = {n: v.valueReference for n, v in u.variables.items()}
            env = {**os.environ, "FIVEBAR_BENCH_VRS": f"{vrs['q11_meas']},{vrs['q21_meas']},0",
                   "FIVEBAR_BENCH_INPUTS": str(inputs), "FIVEBAR_BENCH_RESOURCES": u.resources}
            res = subprocess.run([str(build.bench_driver), str(u.binary), u.md.guid, "0.001", str(n_rows)],
                                 capture_output=True, text=True, env=env, timeout=600)
            if res.returncode != 0:
                raise RuntimeError(f"bench_driver (controller) failed ({res.returncode}): {res.stderr.strip()}")
            out["c"] = json.loads(res.stdout)
        finally:
            u.close()
        out["c"]["target_us"] = CONTROLLER_TARGET_US
        out["c"]["within_target"] = out["c"]["median_us"] <= CONTROLLER_TARGET_US
    return out


__all__ = ["section_plant", "section_controller", "plant_fmpy", "plant_c", "controller_fmpy", "controller_inputs",
           "PLANT_TARGET_US", "CONTROLLER_TARGET_US"]
