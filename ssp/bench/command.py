"""`fivebar bench`: every section in SECTIONS (``section(quick: bool, build: BuildResult) -> dict``, run in this
order), the per-section lines and the one table at the end (docs/performance.md explains each figure).

The sections: ``plant`` and ``controller`` (ssp.bench.fmu_step: one doStep of each FMU, FMPy and C); the
side-by-side sections of issue 8 (our FMUs against pythonfmu3, the Python reference, pinocchio, every tool on
the .ssp, campaigns, the gateway, the FMU log: one module each); ``plant-accuracy`` (issue 15); ``planner``,
``commands``, ``campaign-memory`` and ``step-counts``, imported when run (the planner's CasADi and valgrind's
runs cost more than a user of the other sections should pay at start-up).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path
from typing import Callable

from fivebar.ssp.bench.accuracy import section_plant_accuracy
from fivebar.ssp.bench.campaign import section_campaign
from fivebar.ssp.bench.closed_loop import section_closed_loop
from fivebar.ssp.bench.controller_step import section_controller_step
from fivebar.ssp.bench.fmu_log import section_fmu_log
from fivebar.ssp.bench.fmu_step import CONTROLLER_TARGET_US, PLANT_TARGET_US, section_controller, section_plant
from fivebar.ssp.bench.gateway import section_gateway
from fivebar.ssp.bench.plant_step import section_plant_step
from fivebar.ssp.bench.table import format_table, row


def _machine() -> dict[str, str | int]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count() or 0, "system": platform.platform(),
            "python": platform.python_version()}


def section_planner(quick: bool, build) -> dict:
    """Planning time, default request and sweep robots (issue 11; ssp.bench.planner)."""
    from fivebar.ssp.bench import planner
    return planner.section_planner(quick, build)


def section_commands(quick: bool, build) -> dict:
    """`fivebar --help` and the default `fivebar plan`, each a whole process (issue 27; ssp.bench.processes)."""
    from fivebar.ssp.bench import processes
    return processes.section_commands(quick, build)


def section_campaign_memory(quick: bool, build) -> dict:
    """A campaign's peak memory at n and 10 n runs (issue 27: flat; ssp.bench.processes)."""
    from fivebar.ssp.bench import processes
    return processes.section_campaign_memory(quick, build)


def section_step_counts(quick: bool, build) -> dict:
    """Operations per FMU step (valgrind) against the measured step (issue 27; ssp.bench.counts)."""
    from fivebar.ssp.bench import counts
    return counts.section_step_counts(quick, build)


# issue 8's side-by-side sections: their rows make the table, in this order, then plant-accuracy's
SIDE_BY_SIDE: dict[str, Callable[..., dict]] = {
    "controller_step": section_controller_step,
    "plant_step": section_plant_step,
    "closed_loop": section_closed_loop,
    "campaign": section_campaign,
    "gateway": section_gateway,
    "fmu_log": section_fmu_log,
}
SECTIONS: dict[str, Callable[..., dict]] = {
    "plant": section_plant,
    "controller": section_controller,
    **SIDE_BY_SIDE,
    "plant-accuracy": section_plant_accuracy,  # issue 15: the plant's work-precision study
    "planner": section_planner,
    "commands": section_commands,
    "campaign-memory": section_campaign_memory,
    "step-counts": section_step_counts,
}


def table_rows(results: dict) -> list[dict[str, str]]:
    """The table: the C-driver rows of the plant and controller sections, then every side-by-side section's rows."""
    rows = []
    plant = results.get("plant")
    if isinstance(plant, dict) and isinstance(plant.get("c"), dict):
        c = plant["c"]
        rows.append(row("plant doStep 1 ms in C (bench_driver, synthetic tau) [us]", f"{c['median_us']:.3g} us",
                        f"FMPy {plant['fmpy']['median_us']:.3g} us", "-", f"<= {PLANT_TARGET_US:g} us",
                        c["median_us"] <= PLANT_TARGET_US))
    ctrl = results.get("controller")
    if isinstance(ctrl, dict) and isinstance(ctrl.get("c"), dict) and "median_us" in ctrl["c"]:
        c = ctrl["c"]
        rows.append(row("controller doStep in C (bench_driver) [us]", f"{c['median_us']:.3g} us",
                        f"FMPy {ctrl['fmpy']['median_us']:.3g} us" if "fmpy" in ctrl else "-", "-",
                        f"<= {CONTROLLER_TARGET_US:g} us", c["median_us"] <= CONTROLLER_TARGET_US))
    for name in (*SIDE_BY_SIDE, "plant-accuracy"):
        sec = results.get(name)
        if isinstance(sec, dict):
            rows.extend(sec.get("rows", []))
    return rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    parser.add_argument("--json", type=ca.output_file(".json"), default=None,
                        help="also write the results to this JSON file")
    parser.add_argument("--quick", action="store_true", help="fewer steps (a smoke run, noisier numbers)")
    parser.add_argument("--section", action="append", choices=sorted(SECTIONS), default=None,
                        help="run only this section (repeatable; default: all)")
    # the robot of the sections that co-simulate a scenario (controller_step, plant_step, campaign, fmu_log);
    # closed_loop compares the tools on the shipped .ssp
    ca.add_robot_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from fivebar.build_scripts.build import build

    import inspect

    b = build()
    results = {"machine": _machine(), "quick": bool(args.quick)}
    sc = None
    if args.params is not None or args.trajectory is not None:
        from fivebar.ssp.scenario import for_robot
        sc = for_robot(args.params, args.trajectory, args.allow_other_robot)
        results["scenario"] = {"robot": sc.robot.model.name, "trajectory": str(sc.trajectory)}
    for name in args.section or list(SECTIONS):
        takes = "scenario" in inspect.signature(SECTIONS[name]).parameters
        results[name] = SECTIONS[name](bool(args.quick), b, **({"scenario": sc} if takes and sc else {}))
    plant = results.get("plant")
    if plant:
        print(f"plant doStep (1 ms, h_max 1e-4 s): FMPy median {plant['fmpy']['median_us']:.1f} us"
              + (f", C median {plant['c']['median_us']:.2f} us (target <= {PLANT_TARGET_US:g} us)"
                 if "c" in plant else ", C driver not built"))
    ctrl = results.get("controller")
    if ctrl:
        print(f"controller doStep (paper law, EKF, 2^17): FMPy median {ctrl['fmpy']['median_us']:.1f} us"
              + (f", C median {ctrl['c']['median_us']:.2f} us (target <= {CONTROLLER_TARGET_US:g} us)"
                 if "c" in ctrl else ", C driver not built"))
    rows = table_rows(results) + [r for name in ("planner", "commands", "campaign-memory", "step-counts")
                                           for r in results.get(name, {}).get("rows", [])]
    if rows:
        print(format_table(rows))
    print(f"machine: {results['machine']['cpu']} ({results['machine']['cores']} cores)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


__all__ = ["SECTIONS", "SIDE_BY_SIDE", "table_rows", "add_arguments", "run"]
