"""`fivebar plan`: plan a trajectory that crosses the Type 2 locus under the criterion, write it (CSV + JSON
sidecar, the controller FMU's format) and a PNG: the path over the workspace with the locus and the crossings,
and the feed-forward torques with vertical lines at the planned crossings (the paper's Fig. 4 style).

Without --start/--goal it plans the default A -> B of the parameter set's shipped demonstration;
``--write-defaults`` regenerates the shipped files (``controller/data/default_crossing{,_wd}.{csv,json}`` for
dextar_like, ``vertical_like_crossing.{csv,json}`` for vertical_like). Beside each trajectory it writes the
gain schedule of ctrl.law = 4 (``<stem>.lqr.csv``, controller.lqr); ``--gains-for TRAJ.csv`` writes only that, for
an existing trajectory (the shipped schedules: the planner is reproducible to round-off only, so regenerating a
shipped trajectory changes its bytes and thereby the schedule it needs).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from fivebar.controller import lqr
from fivebar.controller.plan_files import write, write_defaults
from fivebar.controller import planner as pl
from fivebar.controller import trajectory as tf
from fivebar.plant.params import load
from fivebar.plant.cli_args import parse_working_modes  # one parser of "+1,-1" for every command


def parse_point(text: str) -> tuple[float, float]:
    """'0.01,0.12' -> (0.01, 0.12) [m]."""
    try:
        parts = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        parts = ()
    if len(parts) != 2 or not all(np.isfinite(parts)):
        raise argparse.ArgumentTypeError(f"point '{text}' must be X,Y in metres, e.g. 0.02,0.12")
    return parts  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    parser.add_argument("--start", type=parse_point, help="start A as X,Y [m] (default: the set's demo A)")
    parser.add_argument("--goal", type=parse_point,
                        help="goal B as X,Y [m] (default: the demo's B); write --goal=-0.01,0.035 when X < 0")
    parser.add_argument("--via", type=parse_point, action="append",
                        help="a crossing point on the Type 2 locus, X,Y [m]; repeat for several crossings "
                             "(default: the optimiser chooses the point on the locus)")
    parser.add_argument("--return", dest="return_trip", action="store_true",
                        help="return trip A -> B -> A (through the --via points again, in reverse order)")
    parser.add_argument("--via-back", type=parse_point, action="append",
                        help="with --return: a crossing point of the way back (default: the --via points "
                             "in reverse order); repeat for several")
    parser.add_argument("--criterion", choices=pl.CRITERIA, default="ts",
                        help="ts: t_s^T w_d = 0 (eq. 5, default); wd: w_d = 0 (Pagis et al. 2015, the "
                             "multimodel baseline); none: no criterion (demonstration of eq. 4's degeneracy)")
    parser.add_argument("--objective", choices=pl.OBJECTIVES, default=pl.PlanOptions.objective,
                        help="what the optimiser minimises: jerk (integral of the squared jerk, default), "
                             "effort (integral of |tau|^2) or time (each move's duration, at most --move-time)")
    parser.add_argument("--params", type=ca.PARAM_SET, default="dextar_like", help="parameter set name or TOML path")
    parser.add_argument("--working-modes", type=parse_working_modes, default=pl.DEFAULT_WORKING_MODES,
                        help="working modes of legs 1, 2 (default -1,+1: elbows out)")
    parser.add_argument("--move-time", type=ca.TIME, default=pl.PlanOptions.move_time,
                        help="s per move (the upper bound with --objective time)")
    parser.add_argument("--dt", type=ca.real(0.0, 1e-3, lo_open=True, what="a grid step", unit="s (1 kHz playback)"),
                        default=tf.DEFAULT_DT, help="grid step of the CSV [s] (<= 1e-3)")
    parser.add_argument("--no-optimise", action="store_true",
                        help="keep the crossing instants of the initial guess (one solve instead of two)")
    parser.add_argument("--out", type=ca.output_file(), help="output CSV (the .json sidecar and .png go beside it)")
    parser.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    parser.add_argument("--write-defaults", action="store_true",
                        help="regenerate the shipped default trajectories in controller/data/")
    parser.add_argument("--gains-for", type=ca.input_file(".csv", what="trajectory CSV"), metavar="TRAJ.csv",
                        help="write only the LQR gain schedule (ctrl.law = 4) beside an existing trajectory, for the "
                             "robot of its sidecar (the shipped ones: controller/data/*.csv)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")


def run(args: argparse.Namespace) -> int:
    if args.gains_for:
        try:
            path = lqr.write_for(args.gains_for)
        except tf.TrajectoryFileError as exc:
            print(f"fivebar plan: {exc}", file=sys.stderr)
            return exc.exit_status
        print(f"wrote {path}")
        return 0
    if args.write_defaults:
        from fivebar.controller import locations
        locations.require_sources("--write-defaults rewrites controller/data/")  # never site-packages
        sums = write_defaults(plot=not args.no_plot)
        _print(sums, args.json)
        return 0
    if args.out is None:
        print("fivebar plan: --out FILE is required (or --write-defaults)", file=sys.stderr)
        return 2
    pset = load(args.params)
    d_start, d_goal = pl.default_request(pset.model.name)
    start = args.start or d_start
    goal = args.goal or d_goal
    try:
        traj = pl.plan(pset, start, goal, args.working_modes, via=args.via, return_trip=args.return_trip,
                       via_back=args.via_back, criterion=args.criterion, objective=args.objective,
                       move_time=args.move_time, optimise=not args.no_optimise, grid_dt=args.dt)
    except pl.PlanningError as exc:  # a request this robot cannot fly (bad input: status 2), nothing written
        if args.debug:
            raise
        from fivebar.plant import exit_codes
        from fivebar.plant.params import label
        print(f"fivebar plan: robot {label(pset)}: {' '.join(str(exc).split())}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    out = args.out if args.out.suffix == ".csv" else args.out.with_suffix(".csv")
    _print([write(traj, pset, out, args.dt, plot=not args.no_plot)], args.json)
    return 0


def _print(summaries: list[dict], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summaries if len(summaries) > 1 else summaries[0], indent=2))
        return
    for s in summaries:
        print(f"wrote {', '.join(s['files'])}")
        print(f"  {s['params']}, working modes {tuple(s['working_modes'])}, criterion {s['criterion']}, "
              f"objective {s.get('objective', '-')}, "
              f"duration {s['duration']:g} s, dt {s['dt'] * 1e3:g} ms, {s['rows']} rows")
        for i, c in enumerate(s["crossings"]):
            print(f"  crossing {i + 1}: t = {c['t']:.4f} s at ({c['x'] * 1e3:.3f}, {c['y'] * 1e3:.3f}) mm, "
                  f"speed {c['speed']:.4f} m/s ({c['speed_along_ts']:+.4f} along t_s), assembly mode "
                  f"{c['assembly_mode_before']:+d} -> {c['assembly_mode_after']:+d}")
        ff = s.get("feedforward", {})
        if ff:
            print(f"  peak feed-forward torque: {ff['peak_tau_eq9']:.4g} N m (eq. 9), "
                  f"{ff['peak_tau_eq4']:.4g} N m (eq. 4); tau_max {ff['tau_max']:g} N m")
