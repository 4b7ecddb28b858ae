"""``fivebar campaign``: a Monte-Carlo campaign of randomized co-simulations (ssp.campaign), on dask."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fivebar.controller import pose_sources
from fivebar.ssp.campaign import (PERTURBATIONS, PLANT_SOLVER, PLANT_SOLVERS, SUMMARY_KEYS, describe_solver,
                                  format_summary, make_specs, parse_perturb, run_campaign, summarize)
from fivebar.ssp.campaign_files import RunsCsv, write_outputs
from fivebar.ssp.scenario import ESTIMATORS


def _pose_source_list(parse):
    """The comma-list parser, with the former names answered by their successors (controller.pose_sources)."""
    def wrapped(text: str) -> tuple[str, ...]:
        from fivebar.ssp import cli_args as ca
        for t in str(text).split(","):
            if t.strip() in pose_sources.RENAMED:
                raise ca.UnknownName(f"'{t.strip()}' is now called '{pose_sources.RENAMED[t.strip()]}'")
        return parse(text)
    wrapped.__name__ = parse.__name__
    return wrapped


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    p.add_argument("--runs", type=ca.COUNT, default=20, help="runs per law x estimator (default 20)")
    p.add_argument("--seed", type=ca.SEED, default=1)
    from fivebar.controller.laws import describe
    p.add_argument("--laws", type=ca.law_names, default=("paper",),
                   help=f"comma list of laws by name or ctrl.law number: {describe()}")
    p.add_argument("--estimators", type=_pose_source_list(ca.names(ESTIMATORS, "estimators")), default="ekf",
                   help=f"comma list of pose sources: {', '.join(ESTIMATORS)}")
    p.add_argument("--perturb", type=parse_perturb, default="all",
                   help=f"'all', 'none' or a comma list of {', '.join(PERTURBATIONS)}")
    ca.add_robot_arguments(p)  # --params, --allow-other-robot, --trajectory
    p.add_argument("--workers", type=ca.WORKERS, default=2, help="LocalCluster workers (default 2)")
    p.add_argument("--scheduler", type=ca.address, default=None,
                   help="address of an existing dask scheduler (tcp://HOST:PORT)")
    p.add_argument("--serial", action="store_true", help="run in this process, without dask")
    p.add_argument("--engine", default="c", choices=["c", "fmpy"],
                   help="c: the C co-simulation engine (default); fmpy: the FMPy master (same results)")
    p.add_argument("--plant-solver", choices=sorted(PLANT_SOLVERS), default=PLANT_SOLVER,
                   help="the plant's step: dp54, Dormand-Prince 5(4) at tol 1e-8, h_max 1e-3 s (default; the "
                        "plant-accuracy study's setting, 3.3e-11 m), or rk4, fixed RK4 substeps of the parameter "
                        "set's solver.h_max (1e-4 s: 1.8e-10 m, ~3x the cost); --set goes on top")
    p.add_argument("--set", type=ca.ASSIGNMENT, action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                   help="override for every run before its draws, e.g. plant.solver.tol=1e-8 (repeatable)")
    p.add_argument("--out", type=ca.output_dir, default="results/campaign")
    p.add_argument("--calibrate", action="store_true",
                   help="calibrate each run's controller first from its own excitation run (fivebar calibrate)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from fivebar.ssp.fmus import ensure_built
    ensure_built()
    from fivebar.ssp.scenario import for_robot
    from fivebar.ssp.cli_args import parse_sets
    sc = for_robot(args.params, args.trajectory, args.allow_other_robot)  # refused here, not in every run
    if getattr(args, "calibrate", False) and sc.robot.model.to_dict() != for_robot("dextar_like").robot.model.to_dict():
        from fivebar.ssp.cli_args import UsageError
        raise UsageError(f"--calibrate identifies from dextar_like's excitation (controller.calibration); robot "
                         f"{sc.robot.model.name} has none yet: run the campaign without --calibrate")
    specs = make_specs(args.runs, args.seed, args.laws, args.estimators, args.perturb, sc.trajectory, args.engine,
                       parse_sets(args.set), calibrated=getattr(args, "calibrate", False), params=args.params,
                       allow_other_robot=args.allow_other_robot, plant_solver=args.plant_solver)
    # the rows go to runs.csv as they come; only what the summary needs stays in memory (flat over 10^4 runs)
    with RunsCsv(Path(args.out) / "runs.csv") as runs:
        rows, wall = run_campaign(specs, args.workers, args.scheduler, args.serial, progress=not args.json,
                                  on_rows=runs, keep=SUMMARY_KEYS)
    summary = summarize(rows)
    files = write_outputs(rows, summary, Path(args.out), runs_written=runs.path)
    if args.json:
        print(json.dumps({"summary": summary, "wall_s": wall, "plant_solver": args.plant_solver,
                          "files": {k: str(v) for k, v in files.items()}}, indent=2))
    else:
        print(format_summary(summary, wall, len(rows)))
        sets = ", ".join(f"{k}={v}" for k, v in args.set) or "none"
        print(f"{describe_solver(args.plant_solver)} (--plant-solver); --set: {sets}")
        for r in [r for r in rows if r.get("error")][:10]:
            print(f"error in run {r['run']} ({r['law']}/{r['estimator']}): {r['error']}")
        print(f"wrote {files['runs']}, {files['summary']}, {files['histogram']}")
    return 0
