"""``fivebar calibrate``: identify base.d, the link lengths, the encoder offsets and the external sensor's
registration (and its age error) from an excitation run.

    fivebar calibrate [--run RUN.npz] [--set plant.leg1.lp=0.0901 ...] [--out calibrated.json] [--json]
    fivebar calibrate --excitation PATH.csv        write the excitation trajectory (CSV + sidecar) and stop

Without --run, the excitation is co-simulated (the plant FMU with its external sensor at 1 kHz; --set changes
the simulated robot, e.g. to the lengths of a real one) and recorded first. With --run, a recorded run is used:
an NPZ as ``fivebar simulate`` writes it, with plant.q11, plant.q21, plant.x_cam, plant.y_cam, plant.cam_valid,
plant.cam_age. The calibrated parameter file is read by ``fivebar simulate --calibration FILE`` and by the
campaign's calibrated runs (controller.calibration.load_overrides).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fivebar.controller import calibration as cal
from fivebar.ssp import calibration_run


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    p.add_argument("--run", type=ca.input_file(".npz", what="recorded run"), default=None,
                   help="a recorded excitation run (NPZ); default: co-simulate one")
    p.add_argument("--set", type=ca.ASSIGNMENT, action="append", default=[], metavar="plant.NAME=VALUE",
                   help="the simulated robot's parameters (repeatable; only without --run)")
    p.add_argument("--params", type=ca.PARAM_SET, default="dextar_like",
                   help="the nominal parameter set (the starting model)")
    p.add_argument("--excitation", type=ca.output_file(".csv", what="trajectory"), default=None,
                   metavar="PATH.csv", help="write the excitation trajectory (CSV + JSON sidecar) and stop")
    p.add_argument("--out", type=ca.output_file(".json", what="calibrated parameter file"),
                   default="results/calibrated.json", help="the calibrated parameter file (JSON)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def format_table(c: cal.Calibration) -> str:
    lines = [f"{'parameter':<18}{'nominal':>14}{'identified':>14}{'std error':>14}{'change':>14}",
             f"{'':<18}{'[m|rad|s]':>14}{'[m|rad|s]':>14}{'[um|urad|us]':>14}{'[um|urad|us]':>14}"]
    for k in cal.FITTED:
        lines.append(f"{k:<18}{c.nominal[k]:>14.7f}{c.values[k]:>14.7f}{c.std_errors[k] * 1e6:>14.2f}"
                     f"{(c.values[k] - c.nominal[k]) * 1e6:>14.2f}")
    lines.append(f"{c.samples} sensor samples, residual RMS {c.residual_rms * 1e6:.2f} um")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from fivebar.plant.params import load
    if args.excitation:
        csv, side = cal.excitation(args.excitation, set_name=args.params)
        print(f"wrote {csv}, {side}")
        return 0
    if args.run:
        if args.set:
            from fivebar.ssp.cli_args import UsageError
            raise UsageError("--set changes the simulated robot: it has no effect with --run")
        with np.load(args.run) as data:
            smp = cal.samples_from_result({k: data[k] for k in data.files if k != "units"})
    else:
        from fivebar.ssp.fmus import ensure_built
        from fivebar.ssp.cli_args import parse_sets
        ensure_built()
        sets = parse_sets(args.set)
        res = calibration_run.record(plant_overrides=sets["plant"], controller_overrides=sets["controller"])
        smp = cal.samples_from_result(res)
    c = cal.identify(smp.q, smp.z, load(args.params).model, dq=smp.dq, ddq=smp.ddq)
    path = cal.write(c, args.out)
    if args.json:
        print(json.dumps({**c.as_dict(), "file": str(path)}, indent=2))
    else:
        print(format_table(c))
        print(f"wrote {path} (the controller's base.d, link lengths, encoder offsets and the sensor's "
              "registration est.cam_offset_x/y, est.cam_rotation; cam.age_bias is reported, not written)")
    return 0
