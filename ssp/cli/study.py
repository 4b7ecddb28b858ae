"""``fivebar study``: the comparison tables of ssp.study (laws x pose estimators on the closed loop)."""

from __future__ import annotations

import argparse
import json

from fivebar.ssp.study import BACKENDS, estimator_rows, format_table, joint_rows, robustness_rows, run_rows, speed_rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("estimators", "robustness", "speeds", "joint"),
                        help="which comparison to run")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument("--quick", action="store_true", help="plant at h_max = 5e-4 s, shorter settling")
    from fivebar.ssp import cli_args as ca
    parser.add_argument("--jobs", type=ca.WORKERS, default=1, help="parallel runs (processes)")
    parser.add_argument("--backend", choices=sorted(BACKENDS), default="python",
                        help="python: the reference controller and plant; fmu: the two FMUs (fivebar build)")


def run(args: argparse.Namespace) -> int:
    if args.which == "estimators":
        rows, keys = estimator_rows(args.quick), ("law", "estimator", "trajectory")
    elif args.which == "robustness":
        rows, keys = robustness_rows(args.quick), ("law", "estimator", "case")
    elif args.which == "joint":
        rows, keys = joint_rows(args.quick), ("law", "estimator", "case")
    else:
        rows, keys = None, ("law", "estimator", "case")
    backend = getattr(args, "backend", "python")
    if backend == "fmu":
        from fivebar.ssp.fmus import ensure_built
        ensure_built()
    cf, pf = BACKENDS[backend]
    if rows is None:  # the speed cases' trajectories live as long as their runs
        import tempfile
        with tempfile.TemporaryDirectory(prefix="fivebar-study-") as tmp:
            results = run_rows(speed_rows(tmp, args.quick), cf, pf, jobs=args.jobs)
    else:
        results = run_rows(rows, cf, pf, jobs=args.jobs)
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(format_table(results, keys))
        print("crossed = controller.metrics (design section 11): assembly modes as planned, no controller fault, "
              "torque at the limit <= 5 ms in a row, tracking error < 5 mm within 50 ms of each crossing, settled "
              f"within 0.1 mm; 2^17 counts/rev, 1 kHz, "
              f"{'the case robot' if args.which == 'joint' else 'dextar_like'}; backend: {backend}.")
    return 0
