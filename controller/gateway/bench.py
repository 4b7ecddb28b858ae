"""Numbers for ``fivebar bench``: the gateway's cost per lock-step cycle and a short real-time 1 kHz run.

``section_gateway(quick, build)`` has the signature of ``ssp.bench.SECTIONS`` entries; register it there as
``"gateway": section_gateway``. Both measurements use simulated drives on the virtual bus (this machine has
no CAN hardware and no vcan), so "gateway" includes the simulated drives' work: a bench with real drives pays
less (the drives run on their own CPUs) plus the adapter's driver latency.
"""

from __future__ import annotations

import itertools
import statistics
from typing import Any

import numpy as np

from controller.gateway import backends, config, loop

TARGET_US = 300.0  # per lock-step cycle with both FMUs: 1 kHz fits with room for the OS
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
    cost = np.array(gw.cost)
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


def realtime_run(protocol: str, seconds: float = 2.0, controller: str | None = None,
                 plant: str | None = None) -> dict[str, Any]:
    """A real-time 1 kHz run with simulated drives: lateness p50/p99 and overrun rate on this machine."""
    c_default, p_default = _backends()
    controller, plant = controller or c_default, plant or p_default
    cfg = config.load(f"{protocol}_sim").with_(controller={"backend": controller}, plant={"backend": plant},
                                               clock="realtime", channel=f"bench-rt-{next(_channel)}")
    summary, gw = loop.run(cfg, sim=True, duration=seconds)
    st = gw.clock.stats()
    return {"protocol": protocol, "controller": controller, "plant": plant, "seconds": seconds,
            "cycles": summary.cycles, "lateness_p50_us": st["lateness_p50_us"],
            "lateness_p99_us": st["lateness_p99_us"], "lateness_max_us": st["lateness_max_us"],
            "overruns": st["overruns"], "overrun_rate": st["overrun_rate"],
            "faults": [f["fault"] for f in summary.faults]}


def section_gateway(quick: bool, build: object = None) -> dict[str, Any]:
    """Both protocols: lock-step cost per cycle, and a short real-time 1 kHz run."""
    n, secs = (500, 0.5) if quick else (3000, 2.0)
    out: dict[str, Any] = {}
    for proto in ("cia402", "odrive"):
        out[proto] = {"lockstep": lockstep_cost(proto, n), "realtime": realtime_run(proto, secs)}
    out["median_cycle_us"] = statistics.median(out[p]["lockstep"]["median_cycle_us"] for p in ("cia402", "odrive"))
    return out


if __name__ == "__main__":  # python -m controller.gateway.bench [--quick]
    import json
    import sys

    print(json.dumps(section_gateway("--quick" in sys.argv), indent=2))
