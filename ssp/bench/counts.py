"""`fivebar bench --section step-counts`: what one FMU step costs against what its arithmetic needs.

Each case is the C driver (fmu_src/tools/bench_driver.c) stepping one FMU binary through the default scenario
(the plant replays the closed loop's torques; the controller, paper law + EKF and + fused (no camera sample: its
6-state filter on the encoders), the encoder readings of a robot on the default trajectory). Counted under valgrind's lackey tool, which counts the guest instructions and the
floating-point ALU operations (scalar SSE double arithmetic is VEX's V128 type, the rest F64): an upper bound
on the flops, since sign flips, compares and conversions count too. Per step = (a run of n steps - a run of 1
step) / (n - 1), so instantiation and initialization are left out. The floor is those operations at the
core's scalar double peak (flops_per_cycle: 4 on AMD Zen, two FMA and two add pipes; 2 on Intel, two FMA pipes)
at the machine's nominal clock; the ratio is the measured mean step over it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

_COUNTS = re.compile(r"^==\d+==\s+(F64|V128)\s+([\d,]+)\s+([\d,]+)\s+([\d,]+)\s*$")
_INSTR = re.compile(r"guest instrs:\s+([\d,]+)")


def flops_per_cycle() -> float:
    """Scalar double operations a core can start per cycle: AMD Zen 4 (2 FMA + 2 add pipes), else 2 (2 FMA)."""
    try:
        return 4.0 if "AuthenticAMD" in Path("/proc/cpuinfo").read_text() else 2.0
    except OSError:
        return 2.0


def nominal_mhz() -> float | None:
    """The CPU's clock as /proc/cpuinfo states it (None elsewhere)."""
    try:
        m = re.search(r"cpu MHz\s*:\s*([\d.]+)", Path("/proc/cpuinfo").read_text())
    except OSError:
        return None
    return float(m.group(1)) if m else None


def lackey_counts(cmd: list[str], env: dict) -> dict[str, int]:
    """Guest instructions and floating-point ALU operations of one run of cmd under valgrind lackey."""
    res = subprocess.run(["valgrind", "--tool=lackey", "--detailed-counts=yes", *cmd], capture_output=True,
                         text=True, env=env, timeout=1800)
    if res.returncode != 0:
        raise RuntimeError(f"valgrind {' '.join(cmd[:1])} exited {res.returncode}: {res.stderr.strip()[-300:]}")
    ops, instr = 0, None
    for line in res.stderr.splitlines():
        m = _COUNTS.match(line)
        if m:
            ops += int(m.group(4).replace(",", ""))
        i = _INSTR.search(line)
        if i:
            instr = int(i.group(1).replace(",", ""))
    if instr is None:
        raise RuntimeError("valgrind lackey printed no instruction count")
    return {"instructions": instr, "fp_ops": ops}


def _cases(build, d: Path) -> list[dict]:
    """(name, binary, guid, env, n steps) of each case; the inputs written into d, each FMU unpacked as
    FmuInstance unpacks it, its folder held by the case ("unpacked": removed with the case, or by its close())."""
    from fivebar.controller.fmu_instance import Unpacked

    from fivebar.ssp.bench import fmu_step
    from fivebar.ssp.bench.tools import DP54_SETTINGS
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.scenario import Scenario

    sc = Scenario()
    with CEngine(parameters=sc.parameters()) as e:
        r = e.run(sc.t_end, sc.step)
    tau = d / "plant_tau.txt"
    np.savetxt(tau, np.column_stack((r["controller.tau1"], r["controller.tau2"])), fmt="%.17g")
    ctrl_inputs = d / "controller_inputs.txt"
    n_ctrl = fmu_step.controller_inputs(ctrl_inputs)
    cases = []
    for name, fmu in (("plant", build.fmus["FiveBarPlant"]), ("controller", build.fmus["FiveBarController"])):
        u = Unpacked(fmu, "bench-counts")
        md, so = u.md, u.binary
        vrs = {n: v.valueReference for n, v in u.variables.items()}
        base = {**os.environ, "FIVEBAR_BENCH_RESOURCES": u.resources}
        if name == "plant":
            base.update(FIVEBAR_BENCH_VRS=f"{vrs['tau1']},{vrs['tau2']},{vrs['solver.h_max']}",
                        FIVEBAR_BENCH_INPUTS=str(tau))
            tol = f"{vrs['solver.tol']}="
            cases.append({"name": "plant RK4 h_max 1e-4 s (the default)", "args": [str(so), md.guid, "0.001"],
                          "h_max": "1e-4", "env": {**base, "FIVEBAR_BENCH_SET": ""}, "n": len(r.time),
                          "unpacked": u})
            for t in (1e-7, DP54_SETTINGS["solver.tol"]):
                cases.append({"name": f"plant DP54 tol {t:g}, h_max 1e-3 s", "args": [str(so), md.guid, "0.001"],
                              "h_max": "1e-3", "env": {**base, "FIVEBAR_BENCH_SET": f"{tol}{t!r}"}, "n": len(r.time),
                              "unpacked": u})
        else:
            base.update(FIVEBAR_BENCH_VRS=f"{vrs['q11_meas']},{vrs['q21_meas']},0",
                        FIVEBAR_BENCH_INPUTS=str(ctrl_inputs))
            cases.append({"name": "controller, paper law + EKF", "args": [str(so), md.guid, "0.001"],
                          "h_max": "0", "env": base, "n": n_ctrl, "unpacked": u})
            # fused (est.pose_source = 2) on the same readings, no camera sample (cam_valid = 0): its 6-state filter
            cases.append({"name": "controller, paper law + fused", "args": [str(so), md.guid, "0.001"],
                          "h_max": "0", "env": {**base, "FIVEBAR_BENCH_SET_INT": f"{vrs['est.pose_source']}=2"},
                          "n": n_ctrl, "unpacked": u})
    return cases


def section_step_counts(quick: bool, build) -> dict:
    """Instructions and floating-point operations per FMU step (valgrind lackey) beside the measured step."""
    from fivebar.ssp.bench.table import row
    if build.bench_driver is None or shutil.which("valgrind") is None:
        why = "valgrind not installed" if shutil.which("valgrind") is None else "no C driver (POSIX only)"
        return {"skipped": why, "rows": [row("FMU step: operations per step (valgrind lackey)", "-",
                                             f"skipped: {why}")]}
    mhz, fpc = nominal_mhz(), flops_per_cycle()
    out: dict = {"nominal_mhz": mhz, "flops_per_cycle": fpc, "cases": [], "rows": []}
    d = Path(tempfile.mkdtemp(prefix="fivebar-bench-counts-"))
    cases: list = []
    try:
        cases = _cases(build, d)
        for c in cases:
            n = min(c["n"], 600) if quick else c["n"]
            cmd = [str(build.bench_driver), *c["args"]]
            one = lackey_counts([*cmd, "1", c["h_max"]], c["env"])
            many = lackey_counts([*cmd, str(n), c["h_max"]], c["env"])
            per = {k: (many[k] - one[k]) / (n - 1) for k in one}
            runs = [json.loads(subprocess.run([*cmd, str(n), c["h_max"]], capture_output=True, text=True,
                                              env=c["env"], check=True, timeout=600).stdout) for _ in range(3)]
            mean_us = float(np.median([x["mean_us"] for x in runs]))
            floor_us = per["fp_ops"] / (fpc * mhz) if mhz else float("nan")
            entry = {"case": c["name"], "steps": n, "instructions_per_step": per["instructions"],
                     "fp_ops_per_step": per["fp_ops"], "mean_us": mean_us,
                     "median_us": float(np.median([x["median_us"] for x in runs])), "floor_us": floor_us,
                     "ratio_to_floor": mean_us / floor_us if floor_us else float("nan")}
            out["cases"].append(entry)
            out["rows"].append(row(f"{c['name']}: fp ops (upper bound on flops) / instructions per step, valgrind",
                                   f"{per['fp_ops']:.3g} / {per['instructions']:.3g}",
                                   f"mean {mean_us:.3g} us, median {entry['median_us']:.3g} us; floor "
                                   f"{floor_us:.3g} us at {fpc:g} flops/cycle, {mhz or 0:.0f} MHz",
                                   f"{entry['ratio_to_floor']:.3g}x (median {entry['median_us'] / floor_us:.3g}x)"))
            print(f"step-counts: {c['name']}: {per['fp_ops']:.0f} fp ops, {per['instructions']:.0f} instructions "
                  f"per step; mean {mean_us:.3g} us (median {entry['median_us']:.3g}); floor {floor_us:.3g} us; "
                  f"{entry['ratio_to_floor']:.3g}x")
    finally:
        for c in cases:
            c["unpacked"].close()
        shutil.rmtree(d, ignore_errors=True)
    return out


__all__ = ["section_step_counts", "lackey_counts", "nominal_mhz", "flops_per_cycle"]
