"""`fivebar check FILE`: the checker's report on a trajectory CSV (with its JSON sidecar when present)."""

from __future__ import annotations

import argparse
import json
import sys

from fivebar.controller import checker, lqr
from fivebar.plant import exit_codes
from fivebar.controller import trajectory as tf
from fivebar.plant.cli_args import parse_working_modes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    parser.add_argument("file", type=ca.input_file(".csv", what="trajectory CSV"),
                        help="trajectory CSV (t,x,y,vx,vy,ax,ay)")
    parser.add_argument("--params", type=ca.PARAM_SET, help="parameter set (default: the sidecar's, else dextar_like)")
    parser.add_argument("--working-modes", type=parse_working_modes,
                        help="working modes (default: the sidecar's, else -1,+1)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")


def run(args: argparse.Namespace) -> int:
    """Exit OK when the trajectory passes, CHECK_FAILED when it does not, BAD_INPUT when it cannot be read."""
    try:
        table = tf.load(args.file)
    except tf.TrajectoryFileError as exc:
        print(f"fivebar check: {exc}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    report = checker.check(table, args.params, args.working_modes)
    gains = lqr.status_beside(args.file, table)  # ctrl.law = 4's schedule, when the trajectory has one
    if args.json:
        print(json.dumps({**report.to_dict(), "gain_schedule": gains}, indent=2))
    else:
        print(checker.format_report(report))
        if gains is not None:
            print(f"gain schedule {gains['path']}: " + (f"the trajectory's ({gains['rows']} rows, robot {gains['robot']})"
                                                       if gains["ok"] else f"REFUSED: {gains['problem']}"))
    ok = report.ok and (gains is None or gains["ok"])
    return exit_codes.OK if ok else exit_codes.CHECK_FAILED
