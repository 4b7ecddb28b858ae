"""Test support: run a .ssp in libcosim (libcosimpy, the OSP co-simulation engine: an importer we did not write)
and compare the plant's pose with one of our runs, instant by instant."""

from __future__ import annotations

import tempfile
import zipfile
from pathlib import Path

import numpy as np

from fivebar.ssp import system


def assert_pose_agrees(ssp_file: str | Path, t_end: float, ours, tol: float = 1e-9, step: float = 1e-3,
                       controller_integers: dict[str, int] | None = None, on_load=None) -> None:
    """libcosim runs `ssp_file` to t_end (its default experiment's step); the plant's x, y at each 1 ms instant
    equal `ours` (a RunResult on the same grid) within `tol`, at all but 5 of its instants. controller_integers:
    Integer start values set on the controller before the run; on_load(): called once the .ssp is loaded (to
    read the log it wrote)."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.WARNING)
    with tempfile.TemporaryDirectory() as d:
        zipfile.ZipFile(ssp_file).extractall(d)
        ex = CosimExecution.from_ssp_file(ssp_path=d)  # step size from the SSD's default experiment
        if on_load is not None:
            on_load()
        log_output_level(CosimLogLevel.ERROR)
        idx = {i.name.decode(): i.index for i in ex.slave_infos()}
        if controller_integers:
            cvr = {v.name.decode(): v.reference for v in ex.slave_variables(idx[system.CONTROLLER])}
            for name, value in controller_integers.items():
                ex.integer_initial_value(idx[system.CONTROLLER], cvr[name], value)
        vrs = {v.name.decode(): v.reference for v in ex.slave_variables(idx[system.PLANT])}
        obs = CosimObserver.create_time_series()
        ex.add_observer(observer=obs)
        for name in ("x", "y"):
            obs.start_time_series(idx[system.PLANT], vrs[name], CosimVariableType.REAL)
        n = len(ours.time)
        assert ex.simulate_until(target_time=int(round(t_end * 1e9)))
        for name in ("x", "y"):
            times, _, values = obs.time_series_real_samples(idx[system.PLANT], vrs[name], from_step=0,
                                                            sample_count=n + 1)
            values, k = np.asarray(values), np.rint(np.asarray(times) * 1e-9 / step).astype(int)
            sel = k < n
            assert sel.sum() > n - 5
            assert np.abs(values[sel] - ours[f"plant.{name}"][k[sel]]).max() < tol, name


def signals(ssp_file: str | Path, t_end: float, controller_integers: dict[str, int] | None = None,
            step: float = 1e-3) -> dict[str, np.ndarray]:
    """libcosim runs `ssp_file` to t_end; what controller.metrics.evaluate judges, on its 1 ms grid: "time",
    "plant.x", "plant.y", "plant.kappa", "controller.x_des", ... (the names of our RunResult's signals)."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    real = {system.PLANT: ("x", "y", "kappa"),
            system.CONTROLLER: ("x_des", "y_des", "tau1", "tau2", "x_est", "y_est")}
    log_output_level(CosimLogLevel.ERROR)
    with tempfile.TemporaryDirectory() as d:
        zipfile.ZipFile(ssp_file).extractall(d)
        ex = CosimExecution.from_ssp_file(ssp_path=d)
        idx = {i.name.decode(): i.index for i in ex.slave_infos()}
        vr = {c: {v.name.decode(): v.reference for v in ex.slave_variables(idx[c])} for c in real}
        for name, value in (controller_integers or {}).items():
            ex.integer_initial_value(idx[system.CONTROLLER], vr[system.CONTROLLER][name], value)
        obs = CosimObserver.create_time_series()
        ex.add_observer(observer=obs)
        for c, names in real.items():
            for name in names:
                obs.start_time_series(idx[c], vr[c][name], CosimVariableType.REAL)
        obs.start_time_series(idx[system.CONTROLLER], vr[system.CONTROLLER]["status"], CosimVariableType.INTEGER)
        assert ex.simulate_until(target_time=int(round(t_end * 1e9)))
        n = int(round(t_end / step)) + 1
        out: dict[str, np.ndarray] = {}
        for c, names in real.items():
            for name in names:
                times, _, values = obs.time_series_real_samples(idx[c], vr[c][name], from_step=0, sample_count=n)
                out[f"{c}.{name}"] = np.asarray(values, dtype=float)
        _, _, st = obs.time_series_integer_samples(idx[system.CONTROLLER], vr[system.CONTROLLER]["status"],
                                                   from_step=0, sample_count=n)
        out["controller.status"] = np.asarray(st, dtype=float)
        out["time"] = np.asarray(times, dtype=float) * 1e-9
    return out
