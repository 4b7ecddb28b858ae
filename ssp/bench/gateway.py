"""`fivebar bench --section gateway`: the CAN gateway's lock-step cycle (``controller.gateway.bench``) with our
FMUs and with the Python reference backends, its real-time runs and the host alone, when the gateway is
importable."""

from __future__ import annotations

from fivebar.ssp.bench.table import _fmt, paired_ratio, row, stats


def section_gateway(quick: bool, build) -> dict:
    """The CAN gateway's rows: controller.gateway.bench measures (``section_gateway``: the lock-step cycle, our FMUs
    vs the Python backends; the real-time work and crossings with the drives out of process; the host alone), this
    section words them. The machine is shared: the load average is reported."""
    try:
        from fivebar.controller.gateway import bench as gw
    except Exception as exc:  # the gateway is optional for the benchmark
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}",
                "rows": [row("gateway lock-step cycle", "not available")]}
    m = gw.section_gateway(quick)
    b, runs = m["backends"], m["runs"]
    if "error" in b:
        return {"available": False, "reason": b["error"], "rows": [row("gateway lock-step cycle", "not available")]}
    fmu, py = b["fmu_cycle_us"], b["python_cycle_us"]
    out = {"available": True, "protocol": b["protocol"], "cycles": b["cycles"], "repetitions": b["repetitions"],
           "fmu_cycle_us": stats(fmu), "python_cycle_us": stats(py), "python_vs_fmu": paired_ratio(py, fmu),
           "last_fmu_split": b["last_fmu_split"], "target_us": gw.TARGET_US,
           "lockstep": {p: m[p]["lockstep"] for p in ("cia402", "odrive")}}
    out["rows"] = [row("gateway lock-step cycle, CiA 402 (alt: Python backends) [us]",
                       _fmt(out["fmu_cycle_us"], " us"), _fmt(out["python_cycle_us"], " us"),
                       _fmt(out["python_vs_fmu"], "x"), f"<= {gw.TARGET_US:g} us",
                       out["fmu_cycle_us"]["median"] <= gw.TARGET_US)]
    out["realtime"], out["crossings"] = {}, {}
    for proto in ("cia402", "odrive"):
        rt, cr = m[proto]["realtime"], m[proto]["crossings"]
        if "error" in rt or "error" in cr:
            why = rt.get("error") or cr["error"]
            out["rows"].append(row(f"gateway real-time 1 kHz, {proto}", f"not available: {why}"))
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
    hb = m["host"]  # the host alone (a C loop of the same clock, no bus, no work): the bound of the crossings rows
    if "error" in hb:
        out["rows"].append(row("host alone, the cycle's clock in C", f"not available: {hb['error']}"))
        return out
    out["host_baseline"] = hb
    cpus = " / ".join(f"{k}: max {v['lateness_max_us']:.4g} us, {v['stalls_beyond_budget']} beyond"
                      for k, v in hb.items() if k.startswith("cpu"))
    out["rows"].append(row(f"host alone (C clock loop, no bus, SCHED_FIFO on both CPUs): 4.8 s windows without a "
                           f"stall beyond the budget, of {runs}", f"{hb['crossings_possible']} of {runs}",
                           f"{cpus}, load {hb['load_average'][0][0]:g}", target="(the bound of the row above)",
                           met=hb["crossings_possible"] >= gw.CROSSINGS_TARGET * runs / 10))
    return out
