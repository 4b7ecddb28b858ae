"""A planned trajectory written out: the CSV + JSON sidecar (the controller FMU's format), the gain schedule of
ctrl.law = 4 beside it, the feed-forward torques and the PNG of the path and torques (what `fivebar plan`
writes; ``write_defaults`` regenerates the shipped files)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fivebar.controller import lqr
from fivebar.controller import planner as pl
from fivebar.controller import trajectory as tf
from fivebar.plant.params import ParameterSet, load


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
        from fivebar.plant.plots import draw_workspace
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
    from fivebar.plant import workspace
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
    fig.savefig(out, dpi=110, pil_kwargs={"compress_level": 1})  # the same pixels as level 6, ~0.1 s less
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
