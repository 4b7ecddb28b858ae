"""`fivebar bench --section plant-accuracy`: the plant's work-precision study, i.e. how large an internal step (or
how loose a tolerance) the default scenario allows, and what it costs.

Over the whole default scenario (4.8 s: both crossings, the rest before the start and the settling after the end,
where the regularized Coulomb friction fc tanh(dq / 0.01 rad/s) sticks), against a reference with RK4 substeps of
1e-6 s (quick: 1e-5 s), for fixed-step RK4 at several solver.h_max and for Dormand-Prince 5(4) (solver.tol > 0)
at several tolerances:

- ``replay``: the plant FMU alone driven by the scenario's torque sequence (the torques of one closed-loop run
  at the reference step): the integrator's own error, largest |x - x_ref| over the run;
- ``closed``: the closed loop (C engine, the shipped 2^17-count encoders): the deviation a user sees. Whenever a
  plant error moves one encoder reading across a count (4.8e-5 rad) the controller's torque changes and the runs
  part by micrometres, so this is either the replay error (no count changed) or ~1e-6 m;
- ``us``: the plant's doStep in C inside the C engine's loop, median and mean over the scenario (the mean is what
  a campaign pays: Dormand-Prince takes more steps where the friction sticks); each step's time is the least of
  4 runs (quick 2), so the other processes on a shared machine do not inflate the mean.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fivebar.ssp import system

ERROR_TARGET_M = 1e-9
COST_TARGET_US = 1.5
V_STICK = 0.03  # rad/s: 3 x the friction's 0.01 rad/s regularization, where its tanh is steep
RK4_STEPS = (5e-5, 1e-4, 2e-4, 2.5e-4, 3.4e-4, 5e-4, 1e-3)  # 3.4e-4: 3 substeps per 1 ms
DP54_TOLS = (1e-7, 1e-8, 1e-9, 1e-10)
DP54_H_MAX = 1e-3


def _replay(sc, settings: dict, tau: np.ndarray, t: np.ndarray) -> np.ndarray:
    """x, y of the plant FMU after each step of the torque sequence."""
    from fivebar.ssp.bench.reference import PLANT_INPUTS
    from fivebar.ssp.bench.steppers import _Fmi2Stepper

    params = {**sc.parameters()[system.PLANT], **settings}
    s = _Fmi2Stepper(system.PLANT, system.fmu_path(system.PLANT), params, PLANT_INPUTS, sc.t_end)
    ix, iy = s.comp.outputs.index("x"), s.comp.outputs.index("y")
    out = np.empty((len(t), 2))
    try:
        for k in range(len(t)):
            s.load(tau[k])
            if s.step(float(t[k]), sc.step) > 1:
                raise RuntimeError(f"plant replay {settings}: step at t = {t[k]:g} failed: {s.comp.last_error()}")
            out[k] = (s.out_val[ix], s.out_val[iy])
    finally:
        s.close()
    return out


def _closed(sc, settings: dict, repeats: int = 1) -> tuple[np.ndarray, np.ndarray, dict]:
    """The closed loop on the C engine: x/y, the plant's doStep time of each step [s], the signals. Each step
    does the same work in every repeat, so the step's time is the least over the repeats: what the machine's
    other load added is gone."""
    from fivebar.ssp.cengine import CEngine

    s = sc.with_(plant_overrides={**sc.plant_overrides, **settings})
    dt = None
    with CEngine(parameters=s.parameters(), master=s.master) as e:
        for _ in range(repeats):
            r = e.run(s.t_end, s.step, timing=True)
            dt = e.step_times[:, 1].copy() if dt is None else np.minimum(dt, e.step_times[:, 1])
        return np.column_stack((r["plant.x"], r["plant.y"])), dt, r.signals


def _dev(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])))


def study(quick: bool = False) -> dict[str, Any]:
    """The work-precision table (see the module docstring)."""
    from fivebar.ssp.scenario import Scenario

    sc = Scenario()
    h_ref = 1e-5 if quick else 1e-6
    ref_settings = {"solver.h_max": h_ref, "solver.tol": 0.0}
    ref_xy, _, sig = _closed(sc, ref_settings)
    n = len(ref_xy)
    t = sc.step * np.arange(n)
    tau = np.column_stack([sig[f"{system.CONTROLLER}.{a}"] for _, a, d, _ in system.CONNECTIONS
                           if d == system.PLANT])
    ref_replay = _replay(sc, ref_settings, tau, t)
    kappa = sig["plant.kappa"]
    slow = (np.abs(sig["plant.dq11"]) < V_STICK) | (np.abs(sig["plant.dq21"]) < V_STICK)
    out: dict[str, Any] = {"reference_h": h_ref, "t_end": n * sc.step,
                           "crossings": int(np.count_nonzero(np.diff(np.sign(kappa)) != 0)),
                           "stick_fraction": float(slow.mean()), "v_stick": V_STICK, "rows": []}
    cases = [("rk4", {"solver.h_max": h, "solver.tol": 0.0}) for h in RK4_STEPS]
    cases += [("dp54", {"solver.h_max": DP54_H_MAX, "solver.tol": tol}) for tol in DP54_TOLS]
    if quick:
        cases = [c for c in cases if c[0] == "rk4" and c[1]["solver.h_max"] in (1e-4, 2e-4, 5e-4)
                 or c[0] == "dp54" and c[1]["solver.tol"] in (1e-8, 1e-9)]
    table = []
    for method, settings in cases:
        xy, dt, _ = _closed(sc, settings, 2 if quick else 4)
        rep = _replay(sc, settings, tau, t)
        entry = {"method": method, **settings, "replay_error_m": _dev(rep, ref_replay),
                 "closed_error_m": _dev(xy, ref_xy), "plant_us_median": float(np.median(dt) * 1e6),
                 "plant_us_mean": float(np.mean(dt) * 1e6)}
        entry["meets"] = entry["replay_error_m"] <= ERROR_TARGET_M and entry["plant_us_mean"] <= COST_TARGET_US
        table.append(entry)
    out["table"] = table
    ok = [e for e in table if e["replay_error_m"] <= ERROR_TARGET_M]
    rk4_ok = [e for e in ok if e["method"] == "rk4"]
    out["largest_rk4_step_within_target"] = max((e["solver.h_max"] for e in rk4_ok), default=None)
    out["cheapest_within_error_target"] = min(ok, key=lambda e: e["plant_us_mean"]) if ok else None
    return out


def format_study(res: dict[str, Any]) -> str:
    lines = [f"plant work-precision over the default scenario ({res['t_end']:g} s, {res['crossings']} crossings, "
             f"{res['stick_fraction'] * 100:.0f} % of the steps with a joint slower than {res['v_stick']:g} rad/s), "
             f"reference RK4 h = {res['reference_h']:g} s:",
             f"{'method':<7}{'h_max [s]':>11}{'tol':>9}{'replay err [m]':>16}{'closed err [m]':>16}"
             f"{'us median':>11}{'us mean':>9}  target (<= {ERROR_TARGET_M:g} m, <= {COST_TARGET_US:g} us)"]
    for e in res["table"]:
        lines.append(f"{e['method']:<7}{e['solver.h_max']:>11.3g}{e['solver.tol']:>9.2g}{e['replay_error_m']:>16.3g}"
                     f"{e['closed_error_m']:>16.3g}{e['plant_us_median']:>11.3g}{e['plant_us_mean']:>9.3g}  "
                     f"{'yes' if e['meets'] else 'no'}")
    best = res["cheapest_within_error_target"]
    lines.append(f"largest RK4 step within {ERROR_TARGET_M:g} m: {res['largest_rk4_step_within_target']}; cheapest "
                 "setting within it: " + (f"{best['method']} h_max {best['solver.h_max']:g} tol {best['solver.tol']:g}"
                                          f" ({best['plant_us_mean']:.3g} us)" if best else "none"))
    return "\n".join(lines)


def section_plant_accuracy(quick: bool, build) -> dict:
    """The bench section: the study, printed, with its best settings as table rows."""
    from fivebar.ssp.bench.table import row
    from fivebar.ssp.bench.tools import DP54_SETTINGS

    res = study(quick)
    print(format_study(res))
    for e in res["table"]:
        if e["method"] == "rk4" and e["solver.h_max"] == 1e-4 or e["method"] == "dp54" and all(
                e[k] == v for k, v in DP54_SETTINGS.items()):
            label = (f"plant RK4 h_max {e['solver.h_max']:g} s" if e["method"] == "rk4" else
                     f"plant Dormand-Prince 5(4) tol {e['solver.tol']:g}, h_max {e['solver.h_max']:g} s")
            res["rows"].append(row(f"{label}: error over the scenario (replay) / plant doStep mean in C",
                                   f"{e['replay_error_m']:.2g} m / {e['plant_us_mean']:.3g} us",
                                   f"closed loop {e['closed_error_m']:.2g} m", "-",
                                   f"<= {ERROR_TARGET_M:g} m at <= {COST_TARGET_US:g} us", e["meets"]))
    return res


__all__ = ["study", "format_study", "section_plant_accuracy", "ERROR_TARGET_M", "COST_TARGET_US"]
