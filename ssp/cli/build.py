"""``fivebar build``: the FMUs (FMI 2.0 and 3.0) into build/fmu/ (build_scripts.build), then the system's .ssp
(ssp.fmus), which is why the command sits at the system level and build_scripts does not import ssp."""

from __future__ import annotations

import argparse
import hashlib
import sys

from fivebar.build_scripts import build
from fivebar.ssp import cli_args as ca
from fivebar.ssp import fmus


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--build-dir", type=ca.output_dir, default=None, help="build tree (default: build/)")
    win = parser.add_mutually_exclusive_group()
    win.add_argument("--windows", dest="windows", action="store_true", default=None,
                     help=f"require the Windows binaries ({build.MINGW_CC}); default: build them when it is present")
    win.add_argument("--no-windows", dest="windows", action="store_false", help="skip the Windows binaries")
    parser.add_argument("-j", "--jobs", type=ca.WORKERS, default=None, help="parallel compile jobs")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the CMake output")
    parser.add_argument("--debug", action="store_true", help="show a traceback on failure")


def run(args: argparse.Namespace) -> int:
    res = build.build(args.build_dir, args.windows, args.jobs, quiet=not args.verbose)
    if not res.windows:
        print(f"note: {build.MINGW_CC} not found; the FMUs carry no Windows binary", file=sys.stderr)
    artifacts = dict(res.fmus)
    if "FiveBarController" in res.fmus and args.build_dir is None:
        artifacts["ssp"] = fmus.build_system_ssp()  # the system file needs both FMI 2.0 FMUs
    for name, path in artifacts.items():
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
        print(f"{name}: {path} ({path.stat().st_size // 1024} KiB, sha256 {digest})")
    return 0
