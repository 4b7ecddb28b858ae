"""`fivebar ssp`: a self-contained .ssp of a robot and a trajectory, for system tools (OMSimulator, libcosim)
and `fivebar simulate --ssp`:

    fivebar ssp --params my_robot.toml --trajectory my_traj.csv --out my_robot.ssp

Both FMUs, one parameter set per component from the robot's values, the trajectory packed as the controller's
resource, the default experiment from the trajectory's duration (+ 0.5 s to settle). The robot and the
trajectory follow the rules of every command (ssp.scenario.for_robot): either may be omitted, and a robot the
trajectory was not planned for is refused unless --allow-other-robot. `fivebar build` keeps building the
shipped build/ssp/FiveBarCrossing.ssp.

``--master jacobi``: for an importer whose master steps both FMUs on the values of one communication point
(OMSimulator, libcosim, fmpy.ssp), the torque of each controller step acts one step later: the controller's set
then holds ctrl.actuation_delay = the step, so it computes each torque for the time that master applies it. The
default (gauss-seidel, delay 0) is this project's engines' timing (design section 7).
"""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    ca.add_robot_arguments(p)
    p.add_argument("--out", type=ca.output_file(".ssp", what="SSP file"), required=True, help="the .ssp to write")
    p.add_argument("--master", default="gauss-seidel", choices=["gauss-seidel", "jacobi"],
                   help="the importer's master: jacobi (OMSimulator, libcosim, fmpy.ssp) applies each torque one step "
                        "later, so the controller is told ctrl.actuation_delay = the step; gauss-seidel (default, this "
                        "project's engines): 0")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")


def run(args: argparse.Namespace) -> int:
    from fivebar.ssp.fmus import ensure_built
    from fivebar.ssp.scenario import for_robot
    from fivebar.ssp.ssp_builder import build_robot_ssp
    sc = for_robot(args.params, args.trajectory, args.allow_other_robot)  # refused before the build
    ensure_built()
    delay = sc.step if args.master == "jacobi" else 0.0
    out = build_robot_ssp(args.out, sc.robot, sc.trajectory, args.allow_other_robot,
                          overrides={"ctrl.actuation_delay": delay})
    from fivebar.plant.params import label
    info = {"ssp": str(out), "robot": label(sc.robot), "trajectory": str(sc.trajectory), "stop_time": sc.t_end,
            "step": sc.step, "master": args.master, "ctrl.actuation_delay": delay}
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(f"wrote {out}: robot {info['robot']}, trajectory {sc.trajectory.name} (packed as the controller's default), "
              f"default experiment 0-{sc.t_end:g} s, step {sc.step:g} s, for a {args.master} master "
              f"(ctrl.actuation_delay = {delay:g} s)")
    return 0
