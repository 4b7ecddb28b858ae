"""`fivebar plan`: plan a trajectory that crosses the Type 2 locus under the criterion, write it (CSV + JSON
sidecar, the controller FMU's format) and a PNG: the path over the workspace with the locus and the crossings,
and the feed-forward torques with vertical lines at the planned crossings (the paper's Fig. 4 style).

Without --start/--goal it plans the default A -> B of the parameter set's shipped demonstration;
``--write-defaults`` regenerates the shipped files (``controller/data/default_crossing{,_wd}.{csv,json}`` for
dextar_like, ``vertical_like_crossing.{csv,json}`` for vertical_like). Beside each trajectory it writes the
gain schedule of ctrl.law = 4 (``<stem>.lqr.csv``, controller.lqr); ``--gains-for TRAJ.csv`` writes only that, for
an existing trajectory (the shipped schedules: the planner is reproducible to round-off only, so regenerating a
shipped trajectory changes its bytes and thereby the schedule it needs).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from controller import lqr
from controller import planner as pl
from controller import trajectory as tf
from plant.params import ParameterSet, load
from plant.plots import parse_working_modes  # one parser of "+1,-1" for every command


def parse_point(text: str) -> tuple[float, float]:
    """'0.01,0.12' -> (0.01, 0.12) [m]."""
    try:
        parts = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        parts = ()
    if len(parts) != 2 or not all(np.isfinite(parts)):
        raise argparse.ArgumentTypeError(f"point '{text}' must be X,Y in metres, e.g. 0.02,0.12")
    return parts  # type: ignore[return-value]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ssp import cli_args as ca
    parser.add_argument("--start", type=parse_point, help="start A as X,Y [m] (default: the set's demo A)")
    parser.add_argument("--goal", type=parse_point,
                        help="goal B as X,Y [m] (default: the demo's B); write --goal=-0.01,0.035 when X < 0")
    parser.add_argument("--via", type=parse_point, action="append",
                        help="a crossing point on the Type 2 locus, X,Y [m]; repeat for several crossings "
                             "(default: the optimiser chooses the point on the locus)")
    parser.add_argument("--return", dest="return_trip", action="store_true",
                        help="return trip A -> B -> A (through the --via points again, in reverse order)")
    parser.add_argument("--via-back", type=parse_point, action="append",
                        help="with --return: a crossing point of the way back (default: the --via points "
                             "in reverse order); repeat for several")
    parser.add_argument("--criterion", choices=pl.CRITERIA, default="ts",
                        help="ts: t_s^T w_d = 0 (eq. 5, default); wd: w_d = 0 (Pagis et al. 2015, the "
                             "multimodel baseline); none: no criterion (demonstration of eq. 4's degeneracy)")
    parser.add_argument("--objective", choices=pl.OBJECTIVES, default=pl.PlanOptions.objective,
                        help="what the optimiser minimises: jerk (integral of the squared jerk, default), "
                             "effort (integral of |tau|^2) or time (each move's duration, at most --move-time)")
    parser.add_argument("--params", type=ca.PARAM_SET, default="dextar_like", help="parameter set name or TOML path")
    parser.add_argument("--working-modes", type=parse_working_modes, default=pl.DEFAULT_WORKING_MODES,
                        help="working modes of legs 1, 2 (default -1,+1: elbows out)")
    parser.add_argument("--move-time", type=ca.TIME, default=pl.PlanOptions.move_time,
                        help="s per move (the upper bound with --objective time)")
    parser.add_argument("--dt", type=ca.real(0.0, 1e-3, lo_open=True, what="a grid step", unit="s (1 kHz playback)"),
                        default=tf.DEFAULT_DT, help="grid step of the CSV [s] (<= 1e-3)")
    parser.add_argument("--no-optimise", action="store_true",
                        help="keep the crossing instants of the initial guess (one solve instead of two)")
    parser.add_argument("--out", type=ca.output_file(), help="output CSV (the .json sidecar and .png go beside it)")
    parser.add_argument("--no-plot", action="store_true", help="do not write the PNG")
    parser.add_argument("--write-defaults", action="store_true",
                        help="regenerate the shipped default trajectories in controller/data/")
    parser.add_argument("--gains-for", type=ca.input_file(".csv", what="trajectory CSV"), metavar="TRAJ.csv",
                        help="write only the LQR gain schedule (ctrl.law = 4) beside an existing trajectory, for the "
                             "robot of its sidecar (the shipped ones: controller/data/*.csv)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")


def feedforward(pset: ParameterSet, traj: pl.Trajectory, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t and the feed-forward torques of eq. (9) and eq. (4) on the grid."""
    t, x, v, a = traj.grid(dt)
    eps = pset.control.get("ctrl.eps_sing", 0.05)
    tau9, tau4 = pl.feedforward(pset.model, x, v, a, traj.working_modes, eps)
    return t, tau9, tau4


def write(traj: pl.Trajectory, pset: ParameterSet, out: Path, dt: float = tf.DEFAULT_DT,
          plot: bool = True) -> dict:
    """Write CSV + sidecar (+ PNG); returns the summary (the sidecar's content)."""
    t, tau9, tau4 = feedforward(pset, traj, dt)
    ff = {"peak_tau_eq9": float(np.max(np.abs(tau9))), "peak_tau_eq4": float(np.nanmax(np.abs(tau4))),
          "eps_sing": float(pset.control.get("ctrl.eps_sing", 0.05)),
          "tau_max": float(pset.control.get("ctrl.tau_max", 4.0))}
    csv, side = tf.save(traj, out, dt, feedforward=ff)
    gains = lqr.write_for(csv, pset)  # ctrl.law = 4's gain schedule along this trajectory
    summary = json.loads(side.read_text())
    summary["files"] = [str(csv), str(side), str(gains)]
    if plot:
        png = csv.with_suffix(".png")
        plot_plan(pset, traj, t, tau9, tau4, png)
        summary["files"].append(str(png))
    return summary


# (parameter set, criterion) of the shipped trajectories
DEFAULTS = (("dextar_like", "ts"), ("dextar_like", "wd"), ("vertical_like", "ts"))


def write_defaults(plot: bool = False) -> list[dict]:
    """Regenerate the shipped trajectories of DEFAULTS in controller/data/."""
    return [write(pl.default_trajectory(c, name), load(name), tf.default_path(c, name), plot=plot)
            for name, c in DEFAULTS]


def plot_plan(pset: ParameterSet, traj: pl.Trajectory, t: np.ndarray, tau9: np.ndarray, tau4: np.ndarray,
              out: Path) -> Path:
    """Path over the workspace (locus, crossings) and feed-forward torques with the planned crossings."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = pset.model
    x = traj.sample(t)[0]
    fig = plt.figure(figsize=(13, 6))
    gs = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.25))
    ax = fig.add_subplot(gs[:, 0])
    try:
        from plant.plots import draw_workspace
        handles = draw_workspace(ax, p, traj.working_modes, grid=250, legend=False, show_robot=False)["handles"]
        ax.legend(handles=handles[:4], loc="upper left", fontsize=7, framealpha=0.9)
    except ImportError:  # plant.plots is optional here: draw kappa's sign ourselves
        _draw_kappa(ax, p, traj.working_modes)
    ax.plot(x[:, 0], x[:, 1], "k-", lw=1.6, zorder=8, label="path")
    ax.plot(*traj.start, "go", ms=8, zorder=9)
    ax.annotate("A", traj.start, xytext=(6, 4), textcoords="offset points", fontsize=11, zorder=9)
    ax.plot(*traj.goal, "bs", ms=8, zorder=9)
    ax.annotate("B", traj.goal, xytext=(6, -12), textcoords="offset points", fontsize=11, zorder=9)
    for i, c in enumerate(traj.crossings):
        ax.plot(*c.x, "r*", ms=13, zorder=10)
        ax.arrow(c.x[0], c.x[1], 0.1 * c.v[0], 0.1 * c.v[1], width=4e-4, color="r", zorder=10)
    span = np.ptp(x, axis=0).max()
    mid = 0.5 * (x.min(axis=0) + x.max(axis=0))
    half = 0.5 * span + 0.03
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_title(f"{p.name}, working modes {traj.working_modes}, criterion {traj.criterion}")

    a1 = fig.add_subplot(gs[0, 1])
    a1.plot(t, tau9[:, 0], "C0", label="tau1 eq. (9)")
    a1.plot(t, tau9[:, 1], "C1", label="tau2 eq. (9)")
    a1.plot(t, tau4[:, 0], "C0--", lw=0.8, label="tau1 eq. (4)")
    a1.plot(t, tau4[:, 1], "C1--", lw=0.8, label="tau2 eq. (4)")
    lim = 1.3 * max(np.max(np.abs(tau9)), 1e-3)
    a1.set_ylim(-lim, lim)  # eq. (4) may blow up at a crossing without the criterion: clip the view
    a1.set_ylabel("feed-forward torque [N m]")
    a1.legend(fontsize=7, ncol=2, loc="upper right")
    a2 = fig.add_subplot(gs[1, 1], sharex=a1)
    from plant import workspace
    k = workspace.kappa_grid(p, x[:, 0], x[:, 1], traj.working_modes)  # vectorised: ~300x path_measures' loop
    a2.plot(t, k, "k", label="kappa")
    a2.plot(t, 10 * np.hypot(*traj.sample(t)[1].T), "C2", label="speed x 10 [m/s]")
    a2.axhline(0, color="0.6", lw=0.6)
    a2.set_xlabel("t [s]")
    a2.legend(fontsize=7, loc="upper right")
    for axx in (a1, a2):
        for c in traj.crossings:
            axx.axvline(c.t, color="r", lw=0.9, ls=":")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _draw_kappa(ax, p, wm) -> None:
    xs = np.linspace(-0.2, 0.2, 160)
    ys = np.linspace(-0.1, 0.2, 120)
    K = np.full((ys.size, xs.size), np.nan)
    for i, y in enumerate(ys):
        for j, xv in enumerate(xs):
            try:
                K[i, j] = pl.pose_kappa(p, np.array([xv, y]), wm)
            except Exception:
                pass
    ax.contourf(xs, ys, np.sign(K), levels=[-1.5, 0, 1.5], colors=["#fdd0a2", "#9ecae1"])
    ax.contour(xs, ys, K, levels=[0], colors="r")
    ax.set_aspect("equal")


def run(args: argparse.Namespace) -> int:
    if args.gains_for:
        try:
            path = lqr.write_for(args.gains_for)
        except tf.TrajectoryFileError as exc:
            print(f"fivebar plan: {exc}", file=sys.stderr)
            return exc.exit_status
        print(f"wrote {path}")
        return 0
    if args.write_defaults:
        from build_scripts import locations
        locations.require_sources("--write-defaults rewrites controller/data/")  # never site-packages
        sums = write_defaults(plot=not args.no_plot)
        _print(sums, args.json)
        return 0
    if args.out is None:
        print("fivebar plan: --out FILE is required (or --write-defaults)", file=sys.stderr)
        return 2
    pset = load(args.params)
    d_start, d_goal = pl.default_request(pset.model.name)
    start = args.start or d_start
    goal = args.goal or d_goal
    try:
        traj = pl.plan(pset, start, goal, args.working_modes, via=args.via, return_trip=args.return_trip,
                       via_back=args.via_back, criterion=args.criterion, objective=args.objective,
                       move_time=args.move_time, optimise=not args.no_optimise, grid_dt=args.dt)
    except pl.PlanningError as exc:  # a request this robot cannot fly (bad input: status 2), nothing written
        if args.debug:
            raise
        from plant import exit_codes
        from plant.params import label
        print(f"fivebar plan: robot {label(pset)}: {' '.join(str(exc).split())}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    out = args.out if args.out.suffix == ".csv" else args.out.with_suffix(".csv")
    _print([write(traj, pset, out, args.dt, plot=not args.no_plot)], args.json)
    return 0


def _print(summaries: list[dict], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summaries if len(summaries) > 1 else summaries[0], indent=2))
        return
    for s in summaries:
        print(f"wrote {', '.join(s['files'])}")
        print(f"  {s['params']}, working modes {tuple(s['working_modes'])}, criterion {s['criterion']}, "
              f"objective {s.get('objective', '-')}, "
              f"duration {s['duration']:g} s, dt {s['dt'] * 1e3:g} ms, {s['rows']} rows")
        for i, c in enumerate(s["crossings"]):
            print(f"  crossing {i + 1}: t = {c['t']:.4f} s at ({c['x'] * 1e3:.3f}, {c['y'] * 1e3:.3f}) mm, "
                  f"speed {c['speed']:.4f} m/s ({c['speed_along_ts']:+.4f} along t_s), assembly mode "
                  f"{c['assembly_mode_before']:+d} -> {c['assembly_mode_after']:+d}")
        ff = s.get("feedforward", {})
        if ff:
            print(f"  peak feed-forward torque: {ff['peak_tau_eq9']:.4g} N m (eq. 9), "
                  f"{ff['peak_tau_eq4']:.4g} N m (eq. 4); tau_max {ff['tau_max']:g} N m")
