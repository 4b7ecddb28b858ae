"""`fivebar bench --section fmu_log`: the FMPy master's closed loop with the FMUs' warning/error log categories
only against every category on."""

from __future__ import annotations

from fivebar.ssp.bench.table import _fmt, paired_ratio, row, stats


def section_fmu_log(quick: bool, build, scenario=None) -> dict:
    """The FMPy master's closed loop with the FMUs' warning/error log categories only (controller.fmu_log, the default)
    against every category on (debug; what the master did before: a logger callback on every FMI call)."""
    from fivebar.ssp.master import CoSimulation
    from fivebar.ssp.scenario import Scenario

    sc, t_end, reps = scenario or Scenario(), (0.5 if quick else 2.0), (3 if quick else 9)
    sims = {d: CoSimulation(parameters=sc.parameters(), debug=d) for d in (False, True)}
    walls: dict[bool, list[float]] = {False: [], True: []}
    try:
        for _ in range(reps):  # interleaved, so both see the same machine load
            for d, sim in sims.items():
                walls[d].append(sim.run(t_end, 1e-3).wall_time / t_end * 1e3)  # ms per simulated second
    finally:
        for sim in sims.values():
            sim.close()
    out = {"filtered_ms_per_s": stats(walls[False]), "all_ms_per_s": stats(walls[True]),
           "ratio": paired_ratio(walls[True], walls[False])}
    out["rows"] = [row("closed loop, FMPy master, FMU log: warnings/errors only [ms per s simulated]",
                       _fmt(out["filtered_ms_per_s"], " ms"), f"all categories {_fmt(out['all_ms_per_s'], ' ms')}",
                       f"{out['ratio']['median']:.2f}x", "-")]
    return out
