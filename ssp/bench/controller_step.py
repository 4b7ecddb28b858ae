"""`fivebar bench --section controller_step`: one controller communication step (set the 6 connected inputs,
doStep, read every output) for our C FMU through FMPy, the Python reference ``PythonController`` called
directly, and the same Python controller packaged as an FMI 3 FMU with pythonfmu3 (built into build/bench/,
benchmark only). All three replay the measurements the controller saw in the reference run, alternated step by
step (order rotated), so each step k gives one paired ratio."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from fivebar.ssp import system
from fivebar.ssp.bench.reference import CONTROLLER_INPUTS, reference_run
from fivebar.ssp.bench.steppers import _Fmi2Stepper, _PythonControllerStepper, _PythonFmuStepper, _alternate, pythonfmu_fmu
from fivebar.ssp.bench.table import _fmt, paired_ratio, row, stats


BENCH_EXTRA = "pip install '.[bench]'"
PYTHONFMU_TARGET = 10.0  # the pythonfmu3 controller step at least 10x slower than ours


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
