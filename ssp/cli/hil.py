"""``fivebar hil``: run the controller through the CAN gateway, against real drives or simulated ones.

    fivebar hil --config controller/gateway/data/cia402_sim.toml --sim cia402 --duration 4.8
    fivebar hil --config odrive_sim --sim odrive --inject drop_burst@1.0:5 --json

Exit status: 0 when the run ended without a fault, 3 when a fault latched (the summary names it), 2 on bad input
(an argument, or a configuration value that the validation, a backend or the FMU refuses), 1 on other errors.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from fivebar.controller.gateway import config as gwconfig
from fivebar.plant import exit_codes
from fivebar.controller.gateway import loop
from fivebar.controller.gateway.backends import BackendRefused
from fivebar.controller.gateway.injection import FAULTS, GATEWAY_FAULTS, STALLS, Injection, stall_refused
from fivebar.ssp.cli_args import UsageError


def config_arg(text: str) -> gwconfig.GatewayConfig:
    """--config: a gateway TOML file or a shipped example name, loaded and validated before the run."""
    from fivebar.ssp.cli_args import BadValue, closest
    try:
        return gwconfig.load(text)
    except gwconfig.ConfigError as exc:
        known = sorted(p.stem for p in gwconfig.EXAMPLES_DIR.glob("*.toml"))
        hint = closest(text, known) if "not found" in str(exc) else ""
        raise BadValue(f"got {text!r}: {' '.join(str(exc).split())}"
                       + (f" (shipped examples: {', '.join(known)}){hint}" if "not found" in str(exc) else ""))


def injection_arg(text: str) -> Injection:
    """--inject KIND[@T][:ARG][/AXIS], its time and argument finite and the time >= 0."""
    from fivebar.ssp.cli_args import BadValue
    form = "KIND[@T][:ARG][/AXIS], e.g. drop_burst@1.0:5"
    try:
        inj = Injection.parse(text)
    except ValueError as exc:
        msg = str(exc).removeprefix(f"--inject {text}: ")
        raise BadValue(f"got {text!r}: {msg if 'unknown fault' in msg or 'axis' in msg else 'expected ' + form}")
    if not (math.isfinite(inj.t) and inj.t >= 0) or (inj.arg is not None and not math.isfinite(inj.arg)):
        raise BadValue(f"got {text!r}: the time must be finite and >= 0 s and the argument finite ({form})")
    if inj.kind in STALLS and inj.arg is not None and not inj.arg > 0:
        raise BadValue(f"got {text!r}: a stall lasts ARG > 0 s")
    return inj


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    parser.add_argument("--config", required=True, type=config_arg,
                        help="gateway TOML file, or a shipped example name (cia402_sim, odrive_sim)")
    parser.add_argument("--sim", choices=gwconfig.PROTOCOLS,
                        help="simulated drives of this protocol: in this process on the virtual bus in lock-step; "
                             "with --realtime in their own process, over a bus that crosses processes")
    parser.add_argument("--duration", type=ca.TIME, help="seconds of control (default: the config's loop.duration)")
    parser.add_argument("--inject", type=injection_arg, action="append", default=[], metavar="FAULT",
                        help=f"KIND[@T][:ARG][/AXIS], KIND one of {', '.join(FAULTS)} (repeatable)")
    parser.add_argument("--controller", choices=("fmu", "python"), help="override controller.backend")
    parser.add_argument("--plant", choices=("fmu", "python"), help="override plant.backend (with --sim)")
    parser.add_argument("--realtime", action="store_true", help="real-time clock even with --sim")
    parser.add_argument("--out", type=ca.output_dir, default="results/hil",
                        help="directory of the cycle CSV and the frame log")
    parser.add_argument("--seed", type=ca.SEED, default=0, help="seed of the random fault injections")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    ca.add_robot_arguments(parser)  # --params, --allow-other-robot, --trajectory (over the config's own)


def with_robot(cfg: gwconfig.GatewayConfig, params: str | None, trajectory: Path | None,
               allow_other_robot: bool = False) -> tuple[gwconfig.GatewayConfig, float | None]:
    """The configuration with its robot's values and trajectory (the command line's over the config's) given to
    both backends under the values the config sets itself, and the run's length (trajectory + settling); the
    robot refused if it is not the trajectory's (ssp.scenario.for_robot). Unchanged when neither is named."""
    from_config = (params is None and cfg.robot is not None) or (trajectory is None and cfg.trajectory is not None)
    params, trajectory = params or cfg.robot, trajectory or cfg.trajectory
    if params is None and trajectory is None:
        return cfg, None
    from fivebar.controller.trajectory import RobotMismatch, TrajectoryFileError
    from fivebar.ssp.scenario import for_robot
    try:
        sc = for_robot(params, trajectory, allow_other_robot)
    except (RobotMismatch, TrajectoryFileError) as exc:
        if not from_config:
            raise
        raise gwconfig.ConfigError(f"{cfg.path}: {' '.join(str(exc).split())}") from None
    values = sc.parameters()
    own = lambda table: {**values[table], **table_params(cfg, table)}
    return cfg.with_(controller={**cfg.controller, "params": own("controller")},
                     plant={**cfg.plant, "params": own("plant")}), sc.t_end


def table_params(cfg: gwconfig.GatewayConfig, table: str) -> dict:
    return dict(getattr(cfg, table).get("params", {}))


def run(args: argparse.Namespace) -> int:
    cfg = args.config  # loaded and validated by config_arg
    if args.sim and args.sim != cfg.protocol:
        raise gwconfig.ConfigError(f"{cfg.path}: protocol is {cfg.protocol}, --sim asks for {args.sim}; "
                                   f"use a {args.sim} configuration (e.g. --config {args.sim}_sim)")
    if args.controller:
        cfg = cfg.with_(controller={**cfg.controller, "backend": args.controller})
    if args.plant:
        cfg = cfg.with_(plant={**cfg.plant, "backend": args.plant})
    cfg, t_end = with_robot(cfg, args.params, args.trajectory, args.allow_other_robot)
    if args.realtime:
        cfg = cfg.with_(clock="realtime")
    if not args.sim and cfg.clock == "lockstep":
        cfg = cfg.with_(clock="realtime")  # real drives run on the wall clock
    injections = list(args.inject)
    if (why := stall_refused(injections, cfg.clock)) is not None:
        raise UsageError(why)
    if injections and not args.sim and any(i.kind not in GATEWAY_FAULTS for i in injections):
        raise UsageError("drive-side faults can only be injected into simulated drives (--sim)")
    import sys

    announce = (lambda line: print(line, file=sys.stderr)) if args.json else print
    try:
        summary, _ = loop.run(cfg, sim=bool(args.sim), duration=args.duration or t_end, injections=injections,
                              out_dir=Path(args.out), seed=args.seed, keep_in_memory=False, announce=announce)
    except BackendRefused as exc:  # a value of the configuration that the backend refused: bad input (status 2)
        raise gwconfig.ConfigError(f"argument --config: {cfg.path}: {exc}") from exc
    d = summary.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        c = d["clock"]
        print(f"fivebar hil: {d['protocol']}{' (simulated drives)' if args.sim else ''}, {d['cycles']} cycles "
              f"after {d['startup_cycles']} startup cycles, {c.get('overruns', 0)} overruns")
        if c.get("clock") == "realtime":
            late = d["late"]
            print(f"  lateness p50 {c['lateness_p50_us']:.0f} us, p99 {c['lateness_p99_us']:.0f} us, max "
                  f"{c['lateness_max_us']:.0f} us; {late['held']} late cycles held the last torque (budget "
                  f"{late['max_late_s'] * 1e3:g} ms, {late['max_consecutive_late']} in a row; longest run "
                  f"{late['longest_run']})")
        k = d["counters"]
        print(f"  dropped feedback {k['dropped_feedback']} ({k['feedback_held']} cycles held the last torque for "
              f"it), malformed frames {k['malformed_frames']}, unknown frames {k['unknown_frames']}, "
              f"EMCY {k['emcy_frames']}")
        g = d["extra"].get("controller_gaps")
        if g and (g["redone"] or g["stretched"]):
            print(f"  controller steps covering held cycles: {g['redone']} redone from the saved FMU state, "
                  f"{g['stretched']} lengthened; longest gap {g['longest_s'] * 1e3:.0f} ms")
        for f in d["faults"]:
            print(f"  FAULT t={f['t']:.3f} s cycle {f['cycle']}: {f['fault']} ({f['detail']})")
        if d["crossed"] is not None:
            print(f"  assembly modes {d['modes']} (planned {d['planned_modes']}), final error "
                  f"{d['final_error_mm']:.4f} mm: {'crossed' if d['crossed'] else 'NOT crossed'}")
        print(f"  median cycle {d['cycle_cost_us']:.0f} us; logs {d['cycle_log']}, {d['frame_log']}")
    if d["latched"]:
        return exit_codes.SAFE_STOP
    return exit_codes.NOT_CROSSED if d["crossed"] is False else exit_codes.OK
