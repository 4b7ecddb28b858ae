"""`fivebar bench --section campaign`: ``ssp.campaign`` throughput (runs/s) on a dask LocalCluster with 1 and 2
workers (C engine) and with 2 workers on the FMPy master, against libcosim, and what two cores give two
CPU-bound Python processes on this machine."""

from __future__ import annotations

import logging
import os
import subprocess
import time
from pathlib import Path

from fivebar.ssp import system
from fivebar.ssp.bench.reference import reference_run
from fivebar.ssp.bench.table import _fmt, paired_ratio, row, stats
from fivebar.ssp.bench.tools import DP54_SETTINGS, libcosim_campaign


CAMPAIGN_RUNS_TARGET = 80.0  # issue 27: campaign runs/s on 2 workers, every perturbation, ekf and fused


def section_campaign(quick: bool, build, scenario=None) -> dict:
    """ssp.campaign throughput (every perturbation) on warm dask LocalClusters: the C engine in chunks (the
    default) with ekf and fused, with the shipped RK4 plant and the Dormand-Prince setting of the accuracy study,
    on 1 and 2 workers, against the FMPy master on 2: runs/s, alternated campaign by campaign."""
    from dask.distributed import LocalCluster

    from fivebar.ssp.campaign import PERTURBATIONS, PLANT_SOLVER, make_specs, run_campaign

    sc = reference_run(scenario)["scenario"]
    runs, reps = (8, 2) if quick else (24, 3)
    fmpy_runs = 2 if quick else 4  # per worker: the FMPy master is several times slower
    # key: (workers, engine, runs per worker, the plant's step (ssp.campaign.PLANT_SOLVERS), estimator)
    plan = {"c1": (1, "c", runs, "rk4", "ekf"), "c2": (2, "c", runs, "rk4", "ekf"),
            "c2_fused": (2, "c", runs, "rk4", "fused"), "c2_dp54": (2, "c", runs, "dp54", "ekf"),
            "c2_dp54_fused": (2, "c", runs, "dp54", "fused"), "fmpy2": (2, "fmpy", fmpy_runs, "rk4", "ekf")}
    tput: dict[str, list[float]] = {k: [] for k in plan}
    run_walls: dict[str, list[float]] = {k: [] for k in plan}
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.WARNING)  # the scheduler's and nannies' INFO lines would bury the table
    clusters = {w: LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=":0",
                                silence_logs=logging.WARNING) for w in (1, 2)}
    specs_of = lambda seed, w, engine, per, solver, est: make_specs(  # noqa: E731
        per * w, seed, ["paper"], [est], PERTURBATIONS, sc.trajectory, engine, params=sc.params,
        allow_other_robot=sc.allow_other_robot, plant_solver=solver)
    try:
        for w, engine, _, solver, est in plan.values():  # warm-up: imports and each worker's engine
            run_campaign(specs_of(99, w, engine, 2, solver, est), scheduler=clusters[w].scheduler_address)
        for rep in range(reps):  # alternated, the same draws (seed) in each
            for key, (w, engine, per, solver, est) in plan.items():
                rows, wall = run_campaign(specs_of(1 + rep, w, engine, per, solver, est),
                                          scheduler=clusters[w].scheduler_address)
                bad = [r["error"] for r in rows if r["error"]]
                if bad:
                    raise RuntimeError(f"campaign ({engine}) run failed: {bad[0]}")
                tput[key].append(len(rows) / wall)
                run_walls[key] += [r["wall_s"] for r in rows]
    finally:
        for cl in clusters.values():
            cl.close()
        quiet.setLevel(level)
    out = {"runs_per_worker": runs, "fmpy_runs_per_worker": fmpy_runs, "repetitions": reps,
           "perturb": list(PERTURBATIONS), "dp54_settings": dict(DP54_SETTINGS), "cores": os.cpu_count(),
           "what": "demo scenario with every perturbation, workers warm, cluster start-up excluded"}
    for key in plan:
        out[f"runs_per_s_{key}"] = stats(tput[key])
        out[f"run_wall_s_{key}"] = stats(run_walls[key])
    out["speedup_2_vs_1"] = paired_ratio(tput["c2"], tput["c1"])
    out["c_vs_fmpy_2"] = paired_ratio(tput["c2"], tput["fmpy2"])
    out["c_dp54_vs_fmpy_2"] = paired_ratio(tput["c2_dp54"], tput["fmpy2"])
    out["per_run_vs_chunk"] = _per_run_vs_chunk(sc, 4 if quick else 12, reps)
    out["c_vs_libcosim"] = _c_vs_libcosim(sc, 4 if quick else 12, reps)
    out["cpu_parallel_speedup"] = cpu_parallel_speedup(3 if quick else 5)
    rk4 = f"plant RK4 h_max {sc.parameters()[system.PLANT].get('solver.h_max', 1e-4):g} s"
    dp = "plant DP54 " + ", ".join(f"{k.split('.')[1]} {v:g}" for k, v in DP54_SETTINGS.items())
    rk4, dp = (x + (" (the campaign's default)" if key == PLANT_SOLVER else "")
               for x, key in ((rk4, "rk4"), (dp, "dp54")))
    rows = [row("campaign throughput, C engine, ekf, plant RK4, 2 workers (alt: 1) [runs/s]",
                _fmt(out["runs_per_s_c2"], "/s"),
                _fmt(out["runs_per_s_c1"], "/s"), _fmt(out["speedup_2_vs_1"], "x"))]
    for key, est, solver in (("c2", "ekf", rk4), ("c2_fused", "fused", rk4), ("c2_dp54", "ekf", dp),
                             ("c2_dp54_fused", "fused", dp)):
        alt, ratio = ("-", "-")
        if key in ("c2", "c2_dp54"):
            alt = _fmt(out["runs_per_s_fmpy2"], "/s")
            ratio = _fmt(out["c_vs_fmpy_2" if key == "c2" else "c_dp54_vs_fmpy_2"], "x")
        rows.append(row(f"campaign, 2 workers, {est}, {solver} (alt: FMPy master, ekf, RK4) [runs/s]",
                        _fmt(out[f"runs_per_s_{key}"], "/s"), alt, ratio, f">= {CAMPAIGN_RUNS_TARGET:g} runs/s",
                        out[f"runs_per_s_{key}"]["median"] >= CAMPAIGN_RUNS_TARGET))
    pc = out["per_run_vs_chunk"]
    default = f"plant {'DP54' if PLANT_SOLVER == 'dp54' else 'RK4'} (the default)"
    rows.append(row(f"campaign, one process, fused, {default}: a chunk (alt: run by run, as before) [ms per run]",
                    _fmt(pc["chunk_ms"], " ms"), _fmt(pc["per_run_ms"], " ms"), _fmt(pc["per_run_vs_chunk"], "x")))
    lc = out["c_vs_libcosim"]
    if "skipped" in lc:
        rows.append(row(f"campaign, one process, ekf, {default}: C engine chunk (alt: libcosim, same runs) "
                        "[ms per run]", "-",
                        f"skipped: {lc['skipped']}"))
    else:
        rows.append(row(f"campaign, one process, ekf, {default}: C engine chunk (alt: libcosim, same runs; "
                        f"verdicts equal "
                        f"{lc['same_verdicts']}/{lc['runs']}) [ms per run]", _fmt(lc["c_ms"], " ms"),
                        _fmt(lc["libcosim_ms"], " ms"), _fmt(lc["libcosim_vs_c"], "x")))
    rows.append(row("machine: 2 CPU-bound processes vs 1 (what 2 workers can give)", "-", "-",
                    _fmt(out["cpu_parallel_speedup"], "x")))
    out["rows"] = rows
    return out


def _c_vs_libcosim(sc, n: int, reps: int) -> dict:
    """The same campaign runs (ekf, every perturbation: Jacobi) in one process: our C engine in a chunk against
    libcosim (libcosim_campaign, the shipped .ssp), ms per run, alternated, and how many verdicts agree."""
    from fivebar.ssp import campaign
    from fivebar.ssp.fmus import build_system_ssp
    from fivebar.ssp.scenario import Scenario
    if sc.params is not None or Path(sc.trajectory) != Path(Scenario().trajectory):
        return {"skipped": "the shipped .ssp is the default robot and trajectory's"}
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        return {"skipped": "libcosimpy not installed: pip install '.[test]'"}
    ssp = build_system_ssp()
    c_ms, lib_ms, same, total = [], [], 0, 0
    try:
        for rep in range(reps):
            specs = campaign.make_specs(n, 1 + rep, ["paper"], ["ekf"], campaign.PERTURBATIONS, sc.trajectory)
            t0 = time.perf_counter()
            ours = campaign.run_chunk(specs)
            c_ms.append((time.perf_counter() - t0) / n * 1e3)
            theirs, wall = libcosim_campaign(specs, ssp)
            lib_ms.append(wall / n * 1e3)
            same += sum(a["crossed"] == m.crossed and a["reason"] == m.reason for a, m in zip(ours, theirs))
            total += n
    finally:
        campaign.release_engines()
    return {"runs": total, "same_verdicts": same, "c_ms": stats(c_ms), "libcosim_ms": stats(lib_ms),
            "libcosim_vs_c": paired_ratio(lib_ms, c_ms)}


def _per_run_vs_chunk(sc, n: int, reps: int) -> dict:
    """One process, the fused estimator, every perturbation: ms per run of ssp.campaign.run_chunk (one engine call
    for the chunk, the verdict at once) against run_one (each run its own engine call and verdict: the campaign
    before chunks), alternated on the same draws."""
    from fivebar.ssp import campaign
    specs = lambda seed: campaign.make_specs(n, seed, ["paper"], ["fused"], campaign.PERTURBATIONS,  # noqa: E731
                                             sc.trajectory, params=sc.params, allow_other_robot=sc.allow_other_robot)
    per_run, chunk = [], []
    try:
        campaign.run_chunk(specs(99)[:2])  # warm-up: this process's engine
        for rep in range(reps):
            s = specs(1 + rep)
            t0 = time.perf_counter()
            campaign.run_chunk(s)
            chunk.append((time.perf_counter() - t0) / n * 1e3)
            t0 = time.perf_counter()
            for x in s:
                campaign.run_one(x)
            per_run.append((time.perf_counter() - t0) / n * 1e3)
    finally:
        campaign.release_engines()
    return {"runs": n, "chunk_ms": stats(chunk), "per_run_ms": stats(per_run),
            "per_run_vs_chunk": paired_ratio(per_run, chunk)}


_SPIN = "import time\nt=time.perf_counter()\ns=0\nfor i in range(3_000_000): s+=i*i\nprint(time.perf_counter()-t)"


def cpu_parallel_speedup(pairs: int) -> dict[str, float]:
    """Throughput of 2 concurrent CPU-bound Python processes over 1 (2.0 on two free cores), paired."""
    import sys

    def spin(k: int) -> list[float]:
        procs = [subprocess.Popen([sys.executable, "-c", _SPIN], stdout=subprocess.PIPE, text=True)
                 for _ in range(k)]
        return [float(p.communicate()[0]) for p in procs]

    ratios = []
    for _ in range(pairs):
        one = spin(1)[0]
        two = max(spin(2))
        ratios.append(2.0 * one / two)
    return stats(ratios)
