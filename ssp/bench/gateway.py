"""`fivebar bench --section gateway`: the CAN gateway's lock-step cycle (``controller.gateway.bench``) with our
FMUs and with the Python reference backends, its real-time runs and the host alone, when the gateway is
importable."""

from __future__ import annotations

from ssp.bench.table import _fmt, paired_ratio, row, stats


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
    try:  # the host alone (a C loop of the same clock, no bus, no work): the bound of the crossings rows
        hb = gw.host_baseline(runs)
    except Exception as exc:
        out["rows"].append(row("host alone, the cycle's clock in C", f"not available: {exc}"))
        return out
    out["host_baseline"] = hb
    cpus = " / ".join(f"{k}: max {v['lateness_max_us']:.4g} us, {v['stalls_beyond_budget']} beyond"
                      for k, v in hb.items() if k.startswith("cpu"))
    out["rows"].append(row(f"host alone (C clock loop, no bus, SCHED_FIFO on both CPUs): 4.8 s windows without a "
                           f"stall beyond the budget, of {runs}", f"{hb['crossings_possible']} of {runs}",
                           f"{cpus}, load {hb['load_average'][0][0]:g}", target="(the bound of the row above)",
                           met=hb["crossings_possible"] >= gw.CROSSINGS_TARGET * runs / 10))
    return out
