"""The tool runners: the shipped .ssp in every tool a user would pick (our C engine and FMPy master, libcosim,
``fmpy.ssp.simulate_ssp``, OMSimulator from ``../shared/tools/bin``, Ecos), each timed from the file to the
results; the pure-Python loop; each FMU's doStep cost inside the C engine; a campaign's runs in libcosim."""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import numpy as np

from fivebar.ssp import system
from fivebar.ssp.bench.table import row, stats
from fivebar.ssp.campaign import PLANT_SOLVERS


# the plant setting of the work-precision study (ssp/bench/accuracy.py): <= 1e-9 m over the scenario; the
# campaign's default plant step
DP54_SETTINGS = dict(PLANT_SOLVERS["dp54"])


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
    from fivebar.controller import closed_loop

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
    from fivebar.ssp.cengine import CEngine

    ctrl, plant = [], []
    with CEngine(parameters=sc.parameters(), master=sc.master) as e:
        for _ in range(repeats):
            e.run(sc.t_end, sc.step, timing=True)
            ctrl.append(e.step_times[:, 0])
            plant.append(e.step_times[:, 1])
    return {"controller_step_us": stats(np.concatenate(ctrl), 1e6), "plant_step_us": stats(np.concatenate(plant), 1e6),
            "repeats": repeats}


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

    from fivebar.ssp import campaign
    from fivebar.ssp.run import RECORDED, judge_batch

    log_output_level(CosimLogLevel.ERROR)
    types = {c: {v.name: v.type for v in read_model_description(str(system.fmu_path(c))).modelVariables}
             for c in (system.PLANT, system.CONTROLLER)}
    fixed, base = campaign._base(specs[0])  # the fixed overrides (the plant's step, --set) as initial values too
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
            for comp, vals in ((system.PLANT, {**fixed[system.PLANT], **plant}),
                               (system.CONTROLLER, {**fixed[system.CONTROLLER], **ctrl})):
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
