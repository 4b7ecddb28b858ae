"""`fivebar bench --section closed_loop`: the shipped .ssp (one scenario, Jacobi) in every tool (ssp.bench.tools),
each timed from the file to the results, with the largest deviation from our FMPy master over the whole run; the
pure-Python loop on the project's fastest Python plant (``plant.simulation.Plant``, numpy) with the Python
controller, judged the same way; each FMU's doStep cost inside the C engine's loop."""

from __future__ import annotations

from typing import Any

import numpy as np

from fivebar.ssp import system
from fivebar.ssp.bench.fmu_step import CONTROLLER_TARGET_US, PLANT_TARGET_US
from fivebar.ssp.bench.table import _fmt, paired_ratio, row, stats
from fivebar.ssp.bench.tools import DP54_SETTINGS, TOOLS, _pure_python_loop, _run_engine, c_engine_step_costs, max_deviation


CONTROLLER_FUSED_TARGET_US = 1.5  # issue 27: the controller's doStep in C with the fused estimator
LOOP_VS_PYTHON_TARGET = 10.0  # our FMPy closed loop at least 10x faster than the pure-Python (numpy plant) loop
LOOP_RTF_TARGET = 20.0  # ... and at least 20x faster than real time
C_DRIVER_RTF_TARGET = 500.0
C_VS_LIBCOSIM_TARGET = 10.0  # one scenario on the shipped .ssp: our C engine at least 10x faster than libcosim
C_VS_ECOS_TARGET = 2.0  # ... and at least 2x Ecos: our whole run (file to results) against Ecos's stepping alone


def section_closed_loop(quick: bool, build, t_end: float | None = None) -> dict:
    """The shipped .ssp, one scenario, every tool side by side: wall time from the file to the results, the
    stepping loop's real-time factor, and the largest deviation over the whole run from our FMPy master.
    t_end: a shorter horizon than the scenario's (tests)."""
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.fmus import build_system_ssp
    from fivebar.ssp.master import CoSimulation
    from fivebar.ssp.scenario import Scenario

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
                    f"<= {CONTROLLER_TARGET_US:g} us", cs["median"] <= CONTROLLER_TARGET_US))
    rows.append(row("controller doStep in C, fused (in the C engine's loop) [us]", _fmt(fs, " us"), "-", "-",
                    f"<= {CONTROLLER_FUSED_TARGET_US:g} us", fs["median"] <= CONTROLLER_FUSED_TARGET_US))
    rows.append(row("plant doStep 1 ms in C (in the C engine's loop) [us]", _fmt(ps, " us"), "-", "-",
                    f"<= {PLANT_TARGET_US:g} us", ps["median"] <= PLANT_TARGET_US))
    out["rows"] = rows
    return out
