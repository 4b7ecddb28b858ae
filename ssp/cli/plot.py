"""``fivebar plot workspace``: the workspace, the Type 1 boundary and the Type 2 locus (plant.plots draws)."""

from __future__ import annotations

import argparse
from pathlib import Path

from fivebar.plant import params, plots
from fivebar.ssp import cli_args as ca


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=["workspace"], help="what to plot")
    parser.add_argument("--params", type=ca.PARAM_SET, default=params.DEFAULT_SET,
                        help="parameter set name or TOML path")
    parser.add_argument("--working-modes", type=plots.parse_working_modes, default=None,
                        help="working modes of legs 1,2, e.g. +1,-1 or --working-modes=-1,+1 (default: all four)")
    parser.add_argument("--out", type=ca.output_file(".png"), default=Path("results/workspace.png"),
                        help="PNG to write")
    parser.add_argument("--json", action="store_true", help="print what was written as JSON")


def run(args: argparse.Namespace) -> int:
    p = params.load(args.params).model
    out = plots.plot_workspace(p, args.working_modes, args.out)
    if getattr(args, "json", False):
        import json
        print(json.dumps({"written": str(out), "params": p.name,
                          "working_modes": list(args.working_modes) if args.working_modes else "all"}))
    else:
        print(f"wrote {out}")
    return 0
