"""`fivebar simulate`: one co-simulation through the C engine (ssp/cengine.py, default) or the project's FMPy
master (``--engine fmpy``; both give the same numbers), from the .ssp or the two FMUs, with parameter overrides;
results as CSV and NPZ with units, the section 11 verdict on stdout."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fivebar.plant import exit_codes
from fivebar.ssp import system
from fivebar.ssp.cli_args import parse_sets
from fivebar.ssp.scenario import ESTIMATORS, Scenario, for_robot


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fivebar.controller import laws
    from fivebar.ssp import cli_args as ca
    p.add_argument("--ssp", type=ca.input_file(".ssp", what="SSP file"), default=None,
                   help="run this .ssp (default: the two FMUs in build/fmu)")
    p.add_argument("--plant", type=ca.input_file(".fmu", what="FMU"), default=None, help="plant FMU (FMI 2.0)")
    p.add_argument("--controller", type=ca.input_file(".fmu", what="FMU"), default=None,
                   help="controller FMU (FMI 2.0)")
    ca.add_robot_arguments(p)  # --params, --allow-other-robot, --trajectory (with --ssp: the .ssp's own)
    p.add_argument("--law", default="paper", type=ca.law_name, metavar="LAW",
                   help=f"control law by name or ctrl.law number: {laws.describe()} (default paper)")
    p.add_argument("--estimator", default="ekf", choices=list(ESTIMATORS), help="pose source")
    p.add_argument("--master", default="gauss-seidel", choices=["gauss-seidel", "jacobi"])
    p.add_argument("--engine", default="c", choices=["c", "fmpy"],
                   help="c: the C co-simulation engine (default); fmpy: the FMPy master (same results)")
    p.add_argument("--set", type=ca.ASSIGNMENT, action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                   help="parameter override, e.g. plant.ee.m=0.08 (repeatable)")
    p.add_argument("--t-end", type=ca.TIME, default=None, help="stop time [s] (default: trajectory + 0.5 s)")
    p.add_argument("--step", type=ca.TIME, default=1e-3, help="communication step [s]")
    p.add_argument("--out", type=ca.output_stem, default="results/simulate",
                   help="output stem: writes STEM.csv and STEM.npz")
    p.add_argument("--calibration", type=ca.input_file(".json", what="calibrated parameter file"), default=None,
                   metavar="FILE.json",
                   help="a calibrated parameter file (fivebar calibrate): the controller's lengths and encoder offsets from it")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    from fivebar.ssp.fmus import ensure_built
    from fivebar.ssp.cengine import open_engine
    from fivebar.ssp.master import PlantDiscarded
    from fivebar.ssp.run import judge
    from fivebar.ssp.cli_args import UsageError
    overrides = parse_sets(args.set)
    if getattr(args, "calibration", None):
        from fivebar.controller.calibration import load_overrides
        overrides[system.CONTROLLER] = {**load_overrides(args.calibration), **overrides[system.CONTROLLER]}
    params, trajectory = args.params, args.trajectory
    if args.ssp:
        # the .ssp carries its robot (the plant's parameter set) and, when built by `fivebar ssp`, its trajectory
        from fivebar.ssp.ssp_builder import ssp_robot
        if args.params:
            raise UsageError("--params with --ssp: the .ssp carries its robot (its parameter sets); build an .ssp "
                             "of another robot with `fivebar ssp --params`")
        params, packed = ssp_robot(args.ssp)
        trajectory = trajectory or packed
    sc = for_robot(params, trajectory, args.allow_other_robot, law=args.law, estimator=args.estimator,
                   plant_overrides=overrides[system.PLANT], controller_overrides=overrides[system.CONTROLLER],
                   master=args.master, step=args.step)
    t_end = args.t_end or sc.t_end
    if args.step > t_end:
        raise UsageError(f"--step {args.step:g} s is longer than the stop time {t_end:g} s"
                         f"{' (--t-end)' if args.t_end else ' (the trajectory + settling; set --t-end)'}")
    if args.ssp:
        sim = open_engine(args.engine, master=args.master, ssp=args.ssp)
        # the scenario's law, estimator and overrides on top of the SSV's values
        for comp, values in sc.parameters().items():
            extra = {k: v for k, v in values.items()
                     if k in overrides[comp] or k in ("ctrl.law", "est.method", "est.pose_source", "cam.enabled")
                     or (k == "ref.file" and args.trajectory is not None)}  # else the .ssp's own trajectory
            sim.parameters.setdefault(comp, {}).update(extra)
    else:
        if not (args.plant and args.controller):
            ensure_built()
        sim = open_engine(args.engine, args.plant, args.controller, sc.parameters(), master=args.master)
    try:
        res = sim.run(t_end, args.step, progress=not args.json)
    except PlantDiscarded as exc:  # the controller drove the plant where no step integrates: a control outcome
        print(f"{sc.label} ({args.master}, {args.engine} engine): did not cross: {exc}")
        return exit_codes.NOT_CROSSED
    finally:
        sim.close()
    m = judge(res, sc)
    csv_path = res.save_csv(Path(args.out).with_suffix(".csv"))
    npz_path = res.save_npz(Path(args.out).with_suffix(".npz"))
    if args.json:
        print(json.dumps({**m.as_dict(), "engine": args.engine, "wall_s": res.wall_time,
                          "real_time_factor": res.real_time_factor, "csv": str(csv_path),
                          "npz": str(npz_path)}, indent=2))
    else:
        verdict = "crossed" if m.crossed else "did not cross: " + m.reason
        print(f"{sc.label} ({args.master}, {args.engine} engine): {verdict}")
        print(f"  peak error {m.peak_error * 1e3:.3f} mm, RMS {m.rms_error * 1e3:.3f} mm, "
              f"peak |tau| {m.peak_tau:.3f} N m, estimate error {m.estimate_peak_error * 1e3:.3f} mm")
        print(f"  {res.time[-1]:.2f} s simulated in {res.wall_time:.2f} s ({res.real_time_factor:.0f}x real time)")
        print(f"  wrote {csv_path}, {npz_path}")
    return exit_codes.OK if m.crossed else exit_codes.NOT_CROSSED
