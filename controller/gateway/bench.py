"""The gateway bench, the one measuring library of ``fivebar bench --section gateway`` (ssp.bench.gateway words its
rows) and of ``python -m fivebar.controller.gateway.bench``: the cost per lock-step cycle, against the Python backends too,
real-time 1 kHz runs and crossings, the host alone.

The lock-step cost uses simulated drives in this process on the virtual bus, so its "gateway" includes the
simulated drives' work. The real-time rows run the drives out of process (``drive_sim``, over ``udp_loopback``:
this machine has no CAN hardware and no vcan): the gateway's work is then its own, plus the kernel's cost of
the loopback sends (a real adapter's driver pays instead).
"""

from __future__ import annotations

import itertools
import os
import statistics
from typing import Any

import numpy as np

from fivebar.controller.gateway import backends, config, loop
from fivebar.controller.gateway.drives import StartupError

TARGET_US = 300.0  # per lock-step cycle with both FMUs: 1 kHz fits with room for the OS
WORK_TARGET_US = 100.0  # the gateway's own work per real-time cycle, drives out of process (issue 13)
CROSSINGS_TARGET = 9  # of 10 real-time 4.8 s crossings
_channel = itertools.count()


def _backends() -> tuple[str, str]:
    c = "fmu" if backends.DEFAULT_CONTROLLER_FMU.is_file() else "python"
    p = "fmu" if backends.DEFAULT_PLANT_FMU.is_file() else "python"
    return c, p


def lockstep_cost(protocol: str, cycles: int = 2000, controller: str | None = None,
                  plant: str | None = None) -> dict[str, Any]:
    """Median wall time per lock-step cycle of the default crossing: total, and split into controller, plant and
    gateway (bus, protocol, simulated drives, supervisor, recorder); gateway = master side + simulated drives
    (the drives' share includes the virtual bus copies of the frames they send)."""
    c_default, p_default = _backends()
    controller, plant = controller or c_default, plant or p_default
    cfg = config.load(f"{protocol}_sim").with_(controller={"backend": controller}, plant={"backend": plant},
                                               channel=f"bench-{next(_channel)}")
    summary, gw = loop.run(cfg, sim=True, duration=cycles * cfg.period)
    cost = gw.cost.values()
    total, ctrl, pl, sim = cost[:, 0], cost[:, 1], cost[:, 2], cost[:, 3]
    gateway = total - ctrl - pl
    master = gateway - sim
    return {"protocol": protocol, "controller": controller, "plant": plant, "cycles": int(len(cost)),
            "median_cycle_us": float(np.median(total) * 1e6), "median_gateway_us": float(np.median(gateway) * 1e6),
            "median_gateway_master_us": float(np.median(master) * 1e6),
            "median_sim_drives_us": float(np.median(sim) * 1e6),
            "median_controller_us": float(np.median(ctrl) * 1e6), "median_plant_us": float(np.median(pl) * 1e6),
            "p99_cycle_us": float(np.percentile(total, 99) * 1e6), "target_us": TARGET_US,
            "within_target": bool(np.median(total) * 1e6 <= TARGET_US), "faults": len(summary.faults)}


def _rt_cfg(protocol: str, controller: str | None, plant: str | None) -> config.GatewayConfig:
    c_default, p_default = _backends()
    return config.load(f"{protocol}_sim").with_(controller={"backend": controller or c_default},
                                               plant={"backend": plant or p_default}, clock="realtime")


def load_average() -> list[float]:
    """The 1, 5, 15 min load averages (this machine is shared: the numbers below are what it gave)."""
    return [round(v, 2) for v in os.getloadavg()]


def _work(cost: np.ndarray) -> np.ndarray:
    """The gateway's own work per cycle [us] (the cycle's wall time minus the time blocked waiting for the
    drives' feedback), over the cycles in operation (the controller stepped; a latched fault's cycles do less)."""
    w = (cost[:, 0] - cost[:, 4]) * 1e6
    on = cost[:, 1] > 0
    return w[on] if on.any() else w


def _run(cfg: config.GatewayConfig, seconds: float | None = None, tries: int = 3):
    """loop.run, again after a start-up that timed out (the host held a process past safety.startup_timeout)."""
    for k in range(tries):
        try:
            return loop.run(cfg, sim=True, duration=seconds)
        except StartupError:
            if k == tries - 1:
                raise


def realtime_run(protocol: str, seconds: float = 2.0, controller: str | None = None,
                 plant: str | None = None) -> dict[str, Any]:
    """A real-time 1 kHz run with the drives out of process: the gateway's own work per cycle (the cycle's wall
    time minus the time spent waiting for the drives' feedback) median / p99, lateness p50 / p99 / max,
    late cycles, faults, and what the OS granted."""
    cfg = _rt_cfg(protocol, controller, plant)
    load0 = load_average()
    summary, gw = _run(cfg, seconds)
    st = gw.clock.stats()
    c = gw.cost.values()
    work = _work(c)
    return {"protocol": protocol, "controller": cfg.controller["backend"], "plant": cfg.plant["backend"],
            "seconds": seconds, "cycles": summary.cycles, "drives": summary.drives,
            "work_median_us": float(np.median(work)), "work_p99_us": float(np.percentile(work, 99)),
            "controller_median_us": float(np.median(c[c[:, 1] > 0, 1]) * 1e6) if (c[:, 1] > 0).any() else 0.0,
            "cycles_in_operation": int((c[:, 1] > 0).sum()),
            "feedback_wait_median_us": float(np.median(c[:, 4]) * 1e6),
            "work_target_us": WORK_TARGET_US, "lateness_p50_us": st["lateness_p50_us"],
            "lateness_p99_us": st["lateness_p99_us"], "lateness_max_us": st["lateness_max_us"],
            "overruns": st["overruns"], "overrun_rate": st["overrun_rate"], "late": summary.late,
            "faults": [f["fault"] for f in summary.faults], "realtime": summary.realtime,
            "load_average": [load0, load_average()]}


def realtime_crossings(protocol: str, runs: int = 10, controller: str | None = None,
                       plant: str | None = None) -> dict[str, Any]:
    """``runs`` real-time 4.8 s crossings with the drives out of process: how many crossed (the verdict of
    controller.metrics, no fault), the lateness pooled over every cycle (p50 / p99 / max), why the others failed."""
    cfg = _rt_cfg(protocol, controller, plant)
    lat, crossed, why, work = [], 0, [], []
    load0 = load_average()
    for _ in range(runs):
        try:
            summary, gw = loop.run(cfg, sim=True)
        except StartupError as exc:  # a failed run, counted with its reason (never the whole row lost)
            why.append({"why": f"start-up: {exc}"})
            continue
        lat.append(gw.clock.lateness.column())
        work.append(_work(gw.cost.values()))
        if summary.crossed:
            crossed += 1
        else:
            # why, and what the drive simulator saw of it (its longest gap between SYNCs: it was held up itself)
            ds = summary.extra.get("drive_sim", {})
            why.append({"why": summary.faults[0]["fault"] if summary.faults else
                        (summary.metrics or {}).get("reason", "?"),
                        "at_cycle": summary.faults[0]["cycle"] if summary.faults else None,
                        "gateway_lateness_max_us": float(gw.clock.lateness.max[0] * 1e6),
                        "drive_sim_sync_gap_max_ms": round(ds.get("sync_gap_max", 0.0) * 1e3, 2),
                        "drive_sim_handle_max_ms": round(ds.get("handle_max", 0.0) * 1e3, 2)})
    lat_all = np.concatenate(lat) * 1e6 if lat else np.zeros(1)
    w = np.concatenate(work) if work else np.zeros(1)
    return {"protocol": protocol, "runs": runs, "crossed": crossed, "target": CROSSINGS_TARGET,
            "lateness_p50_us": float(np.percentile(lat_all, 50)), "lateness_p99_us": float(np.percentile(lat_all, 99)),
            "lateness_max_us": float(lat_all.max()), "work_median_us": float(np.median(w)),
            "work_p99_us": float(np.percentile(w, 99)), "failures": why,
            "load_average": [load0, load_average()]}


def host_baseline(runs: int = 10, seconds: float = 4.8, protocol: str = "cia402") -> dict[str, Any]:
    """The host alone: the cycle's clock in C (``ccycle.probe_host``: sleep, spin, no bus, no work) under SCHED_FIFO
    on each CPU at once (the gateway's and the drive simulator's), ``runs`` windows of ``seconds``. A window in which
    either CPU was held past the lateness budget (``safety.max_late``) or past the feedback timeout (the drive
    process held that long is silent that long) is one no gateway could have crossed on this host: the upper bound
    of the crossings row, measured beside it."""
    import threading

    from fivebar.controller.gateway import ccycle, rt

    cfg = config.load(f"{protocol}_sim")
    max_late, _ = cfg.safety.late_budget(cfg.period)
    silent = cfg.safety.feedback_timeout(cfg.period) * cfg.period
    cpus = sorted(os.sched_getaffinity(0))[-2:] if hasattr(os, "sched_getaffinity") else [0]
    out: dict[int, np.ndarray] = {}
    grants: dict[int, dict] = {}

    def probe(cpu: int) -> None:
        grants[cpu] = rt.acquire(cfg.rt_priority, cpu, lock_memory=False)
        try:
            out[cpu] = ccycle.probe_host(runs * seconds, cfg.period, cfg.spin)
        finally:
            rt.release(grants[cpu])
    load0 = load_average()
    threads = [threading.Thread(target=probe, args=(c,)) for c in cpus]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    per = int(round(seconds / cfg.period))
    bad = set()
    res: dict[str, Any] = {"runs": runs, "seconds": seconds, "max_late_us": max_late * 1e6,
                           "feedback_timeout_us": silent * 1e6, "granted": {str(c): rt.describe(g) for c, g in
                                                                            grants.items()}}
    for cpu, late in out.items():
        stalled = np.nonzero(late > min(max_late, silent - cfg.period))[0]
        bad.update(int(k // per) for k in stalled)
        res[f"cpu{cpu}"] = {"lateness_p50_us": float(np.percentile(late, 50) * 1e6),
                            "lateness_p99_us": float(np.percentile(late, 99) * 1e6),
                            "lateness_max_us": float(late.max() * 1e6),
                            "late_cycles": int((late > cfg.period).sum()), "stalls_beyond_budget": int(len(stalled))}
    res["windows_stalled"] = len(bad)
    res["crossings_possible"] = runs - len(bad)
    res["load_average"] = [load0, load_average()]
    return res


def backends_compare(protocol: str = "cia402", cycles: int = 2000, reps: int = 3) -> dict[str, Any]:
    """The lock-step cycle with our FMUs against the Python reference backends, alternated ``reps`` times (the
    host's drift falls on both): each run's median cycle [us], and the last FMU run's split."""
    fmu, py = [], []
    for _ in range(reps):
        a = lockstep_cost(protocol, cycles, controller="fmu", plant="fmu")
        b = lockstep_cost(protocol, cycles, controller="python", plant="python")
        fmu.append(a["median_cycle_us"])
        py.append(b["median_cycle_us"])
    return {"protocol": protocol, "cycles": cycles, "repetitions": reps, "fmu_cycle_us": fmu,
            "python_cycle_us": py, "last_fmu_split": a}


def _measured(f, *args: Any) -> dict[str, Any]:
    """f(*args), or {"error": its words}: one measurement that fails does not take the others with it."""
    try:
        return f(*args)
    except Exception as exc:  # noqa: BLE001 - reported in the section's rows
        return {"error": f"{type(exc).__name__}: {exc}"}


def reading_ages(protocol: str = "odrive", runs: int = 10, told: bool = True) -> dict[str, Any]:
    """``runs`` real-time 4.8 s crossings, drives out of process: the age of each fresh joint reading at its
    cycle's time (p5 / p50 / p95 over every run, the C cycle's record), the crossings and each run's peak error.
    ``told`` False: the controller FMU is not given the ages (the C cycle sets the four joint inputs only, the
    ages stay at their default 0: the estimator takes each reading as of the cycle's time), the comparison of
    issue 23 item 4."""
    from fivebar.controller.gateway import ccycle

    cfg = _rt_cfg(protocol, "fmu", None)
    inner = ccycle._controller

    def untold(gw: Any, c: Any, keep: list) -> None:
        inner(gw, c, keep)
        c.n_meas = 4 if c.n_meas == 6 else c.n_meas

    ages, peaks, crossed, why = [], [], 0, []
    if not told:
        ccycle._controller = untold
    try:
        for _ in range(runs):
            try:
                summary, gw = loop.run(cfg, sim=True)
            except StartupError as exc:
                why.append(f"start-up: {exc}")
                continue
            a = gw.meas_age.values()
            rows = gw.recorder.rows[:len(a)]
            for i in range(2):
                ages.append(a[[bool(r[6 + i]) for r in rows], 1 + i])
            crossed += bool(summary.crossed)
            peaks.append(round((summary.metrics or {}).get("peak_error", float("nan")) * 1e3, 3))
            if not summary.crossed:
                why.append(f"{summary.faults[0]['fault']} at {summary.faults[0]['t']:.3f} s: "
                           f"{summary.faults[0]['detail']}"[:200] if summary.faults
                           else (summary.metrics or {}).get("reason"))
    finally:
        ccycle._controller = inner
    x = np.concatenate(ages) * 1e6 if ages else np.full(1, np.nan)
    p5, p50, p95 = (float(v) for v in np.percentile(x, [5, 50, 95]))
    return {"protocol": protocol, "told": told, "runs": runs, "crossed": crossed, "peak_error_mm": peaks,
            "why": why, "age_p5_us": p5, "age_p50_us": p50, "age_p95_us": p95, "load": load_average()}


def section_gateway(quick: bool, build: object = None, runs: int | None = None) -> dict[str, Any]:
    """Every number of ``fivebar bench --section gateway`` (ssp.bench.gateway words its rows): the lock-step cycle
    with our FMUs against the Python backends (CiA 402), the lock-step split of both protocols, a short real-time
    1 kHz run and ``runs`` real-time crossings per protocol (default 10, 2 quick; none when the real-time run
    failed), and the host alone. A measurement that raised is {"error": ...}."""
    cycles, reps, secs, default_runs = (400, 2, 0.5, 2) if quick else (2000, 3, 2.0, 10)
    runs = runs or default_runs
    out: dict[str, Any] = {"quick": quick, "runs": runs,
                           "backends": _measured(backends_compare, "cia402", cycles, reps)}
    for proto in ("cia402", "odrive"):
        b = out["backends"]
        # CiA 402's split is the comparison's last FMU run (the same measurement, not taken twice)
        lock = (b["last_fmu_split"] if proto == "cia402" and "error" not in b
                else _measured(lockstep_cost, proto, cycles))
        rt_ = _measured(realtime_run, proto, secs)
        cr = (_measured(realtime_crossings, proto, runs) if "error" not in rt_
              else {"error": f"not measured: the real-time run failed ({rt_['error']})"})
        out[proto] = {"lockstep": lock, "realtime": rt_, "crossings": cr}
    out["host"] = _measured(host_baseline, runs)
    medians = [out[p]["lockstep"]["median_cycle_us"] for p in ("cia402", "odrive") if "error" not in out[p]["lockstep"]]
    out["median_cycle_us"] = statistics.median(medians) if medians else None
    return out


if __name__ == "__main__":  # python -m fivebar.controller.gateway.bench [--quick] [--runs N]
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m fivebar.controller.gateway.bench")
    ap.add_argument("--quick", action="store_true", help="a smoke run: shorter, 2 crossings per protocol")
    ap.add_argument("--runs", type=int, default=None, help="real-time crossings per protocol (default 10)")
    ap.add_argument("--ages", choices=("cia402", "odrive"), default=None,
                    help="only the readings' ages: --runs crossings of this protocol, told and not told")
    a = ap.parse_args()
    if a.runs is not None and a.runs < 1:
        ap.error(f"argument --runs: got {a.runs}, expected an integer >= 1")
    if a.ages:
        print(json.dumps([reading_ages(a.ages, a.runs or 10, told) for told in (True, False)], indent=2))
    else:
        print(json.dumps(section_gateway(a.quick, runs=a.runs), indent=2))
