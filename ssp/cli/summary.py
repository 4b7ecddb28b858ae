"""``fivebar summary``: the model summary of a parameter set (plant.summary computes it)."""

from __future__ import annotations

import argparse
import json

from fivebar.plant import params, plots, summary
from fivebar.ssp import cli_args as ca


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", type=ca.PARAM_SET, default=params.DEFAULT_SET,
                        help="parameter set name or TOML path")
    parser.add_argument("--working-modes", type=plots.parse_working_modes, default=(-1, 1),
                        help="working modes of the sample configuration, e.g. --working-modes=+1,+1 "
                             "(default -1,+1: elbows out)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    pset = params.load(args.params)
    s = summary.summarize(pset, args.working_modes)
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(summary.format_text(s))
    return 0
