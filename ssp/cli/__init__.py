"""The `fivebar` command line: thin. Each command lives in its own module of this package (ssp/cli/NAME.py),
which exposes ``add_arguments(parser)`` and ``run(args) -> int`` and calls library functions that the tests call
directly; this file only dispatches. The commands sit at the system level because they combine every layer.

Failures exit non-zero with one clear line on stderr, no traceback unless --debug: a bad argument (checked by
the ``type=`` validators of ``ssp.cli_args`` before any work) or any error whose class has ``exit_status =
BAD_INPUT`` (a refused FMU parameter, an invalid parameter set or configuration) with status 2, other failures
with 1; a command's own verdict has its own status (plant.exit_codes: one meaning each).
With --debug the FMUs of every runner log every category they declare, each message echoed on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

from fivebar.build_scripts.version import VERSION
from fivebar.plant import exit_codes
from fivebar.ssp.cli_args import Parser

# name -> (module, one-line help). A module is imported only when its command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "build": ("fivebar.ssp.cli.build", "build the FMUs (FMI 2.0 and 3.0) into build/fmu/"),
    "plot": ("fivebar.ssp.cli.plot", "plot the workspace, the Type 1 boundary and the Type 2 locus"),
    "summary": ("fivebar.ssp.cli.summary", "print the model summary of a parameter set"),
    "hil": ("fivebar.ssp.cli.hil", "run the controller through the CAN gateway (real or simulated drives)"),
    "plan": ("fivebar.ssp.cli.plan", "plan a trajectory crossing the Type 2 locus under the criterion (CSV + JSON + PNG)"),
    "calibrate": ("fivebar.ssp.cli.calibrate", "identify base.d, link lengths and encoder offsets from an excitation "
                  "run with the external pose sensor (calibrated parameter file)"),
    "check": ("fivebar.ssp.cli.check", "check a trajectory: crossings, criterion residual, Type 1 margin, feed-forward torque"),
    "demo": ("fivebar.ssp.cli.demo", "the main job: build, co-simulate the crossing with every law, table, plots"),
    "ssp": ("fivebar.ssp.cli.ssp", "a self-contained .ssp of a robot and its trajectory (--params, --trajectory) for "
            "system tools"),
    "simulate": ("fivebar.ssp.cli.simulate", "one co-simulation through the FMPy master (CSV + NPZ results)"),
    "campaign": ("fivebar.ssp.cli.campaign", "Monte-Carlo campaign of randomized co-simulations on dask"),
    "study": ("fivebar.ssp.cli.study", "compare control laws x pose estimators on the closed loop (table)"),
    "bench": ("fivebar.ssp.cli.bench", "our FMUs side by side with pythonfmu3, pinocchio, pure Python and C (--json, --quick)"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only `command`'s module is imported (none when None: `fivebar --help` lists the commands
    from COMMANDS alone), so `fivebar build` does not pay for pinocchio or dask and `fivebar --help` for
    nothing."""
    parser = Parser(prog="fivebar", description="fivebar-fmi: five-bar Type 2 crossing, "
                                     "FMUs, co-simulation and HIL")
    parser.add_argument("--version", action="version", version=f"fivebar {VERSION}",
                        help="print the version (the package's, the FMUs' and the .ssp's) and exit")
    parser.add_argument("--debug", action="store_true",
                        help="show tracebacks; the FMUs log every category, their messages echoed on stderr")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, helptext) in COMMANDS.items():
        sp = sub.add_parser(name, help=helptext, description=helptext)
        sp.set_defaults(_module=module)
        if name == command:
            importlib.import_module(module).add_arguments(sp)
    return parser


def one_line(exc: BaseException) -> str:
    """The exception's message on one line, without its class name (a KeyError's quotes removed)."""
    text = exc.args[0] if isinstance(exc, KeyError) and len(exc.args) == 1 else exc
    return " ".join(str(text).split()) or type(exc).__name__


def _terminated(signum, frame) -> None:
    """SIGTERM (a CI timeout, kill, a supervisor) ends a command as Ctrl-C does: as an exception, so its finally
    blocks and the exit handlers that remove its temporary folders run (the default action kills the process
    without them, leaving fivebar-* folders in the temp folder and /dev/shm)."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminated)
    command = next((a for a in argv if not a.startswith("-")), None)
    try:
        args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a refused argument (2, its line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    debug = bool(getattr(args, "debug", False))
    if debug:  # every FMU this command runs logs every category, each message echoed on stderr (controller.fmu_log)
        from fivebar.controller import fmu_log
        fmu_log.set_debug(True, lambda line: print(line, file=sys.stderr, flush=True))
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except KeyboardInterrupt:
        print("fivebar: interrupted", file=sys.stderr)
        return exit_codes.INTERRUPTED
    except Exception as exc:  # one clear line, not a traceback, for the user
        if getattr(args, "debug", False):
            raise
        print(f"fivebar {args.command}: {one_line(exc)}", file=sys.stderr)
        return int(getattr(exc, "exit_status", exit_codes.FAILURE))
    finally:
        if debug:
            from fivebar.controller import fmu_log
            fmu_log.set_debug(False)

