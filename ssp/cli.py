"""The `fivebar` command line: thin. Each command lives in its own module, which exposes
``add_arguments(parser)`` and ``run(args) -> int``; this file only dispatches.

Failures exit non-zero with one clear line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). A module is imported only when its command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "build": ("build_scripts.build", "build the FMUs (FMI 2.0 and 3.0) into build/fmu/"),
    "plot": ("plant.plots", "plot the workspace, the Type 1 boundary and the Type 2 locus"),
    "summary": ("plant.summary", "print the model summary of a parameter set"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fivebar", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, helptext) in COMMANDS.items():
        sp = sub.add_parser(name, help=helptext, description=helptext)
        sp.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(sp)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except KeyboardInterrupt:
        print("fivebar: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # one clear line, not a traceback, for the user
        if getattr(args, "debug", False):
            raise
        print(f"fivebar {args.command}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
