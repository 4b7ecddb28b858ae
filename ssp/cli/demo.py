"""``fivebar demo``: build, co-simulate the crossing with every law, the table and plots (ssp.demo)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fivebar.ssp import law_comparison
from fivebar.ssp.demo import bias_scenario, bias_sentence, demo_scenarios, format_table, row_label
from fivebar.ssp.run import ScenarioRun, run_scenario
from fivebar.ssp.scenario import Scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fivebar.ssp import cli_args as ca
    p.add_argument("--out", type=ca.output_dir, default="results",
                   help="folder for the table, plots and HTML (default results/)")
    p.add_argument("--set", type=ca.ASSIGNMENT, action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                   help="parameter override for every run, e.g. plant.ee.m=0.08 (repeatable)")
    ca.add_robot_arguments(p)  # --params, --allow-other-robot, --trajectory: the table runs that robot
    p.add_argument("--json", action="store_true", help="print the metrics as JSON instead of the table")
    p.add_argument("--no-plots", action="store_true")


def run(args: argparse.Namespace) -> int:
    from fivebar.ssp.fmus import ensure_built
    from fivebar.ssp.cli_args import parse_sets
    ensure_built()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from fivebar.ssp.scenario import for_robot
    own = args.params is not None or args.trajectory is not None
    base = for_robot(args.params, args.trajectory, args.allow_other_robot) if own else Scenario()
    own = own and Path(base.trajectory).resolve() != Path(Scenario().trajectory).resolve()
    overrides = parse_sets(args.set)
    if overrides:
        base = base.with_(plant_overrides=overrides["plant"], controller_overrides=overrides["controller"])
    if not args.json:
        from fivebar.plant import summary
        print(summary.format_summary(summary.model_summary(base.robot)))
        print()
    runs = [run_scenario(sc) for sc in demo_scenarios(base, own)]
    bias = run_scenario(bias_scenario(base))
    table = format_table(runs, bias)
    # every law of the one table on both shipped crossings, same pose source (on the shipped robots only: a
    # --params/--trajectory robot has no vertical twin)
    comparison = None if own else law_comparison.compare_laws()
    if comparison is not None:
        table += "\n\nevery law, same pose source (ssp.law_comparison):\n" + law_comparison.format_comparison(comparison)
    (out / "demo_table.txt").write_text(table + "\n")
    if args.json:
        def extra(r: ScenarioRun) -> dict:  # the DGM row carries what the table says under it, in words
            dgm = r.scenario.law == "paper" and r.scenario.estimator == "dgm"
            return {"uncalibrated_lengths": bias_sentence(bias)} if dgm else {}

        rows = [{"run": row_label(r.scenario), **r.metrics.as_dict(), "wall_s": r.result.wall_time,
                 "real_time_factor": r.result.real_time_factor, **extra(r)} for r in runs]
        rows += [{"run": f"comparison: {c.law} / {c.robot}", **c.as_dict()} for c in comparison or []]
        print(json.dumps(rows, indent=2))
    else:
        print(table)
    for r in runs:
        stem = row_label(r.scenario).replace(" / ", "_").replace(" ", "_").replace("=", "")
        r.result.save_npz(out / "runs" / f"{stem}.npz")
    if not args.no_plots:
        from fivebar.ssp import report
        from fivebar.plant import plots
        figs = [plots.write_workspace_plot(out / "workspace.png", base.robot.model,
                                           tuple(base.meta["working_modes"]))]
        figs.append(report.plot_paths(runs[:5], out))  # the base robot's runs (one workspace)
        figs.append(report.plot_fig4(runs[:3], out))
        figs.append(report.plot_fig4(runs[3:5], out, name="fig4_estimator_and_wd"))
        figs.append(report.plot_fig4(runs[3:4], out, name="fig4_dgm"))  # the paper's own experiment (its Fig. 4)
        figs.append(report.animate_crossing(runs[0], out))
        page = report.write_html(table, figs, out)
        if not args.json:
            print(f"wrote {', '.join(str(f) for f in figs)}, {page}")
    return 0
