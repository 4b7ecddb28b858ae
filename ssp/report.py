"""The demo's figures (the paper's Fig. 4 for every law) and one HTML page that shows them together."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Sequence

import numpy as np

from fivebar.ssp.run import ScenarioRun


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _label(run: ScenarioRun) -> str:
    return f"{run.scenario.label} ({Path(run.scenario.trajectory).stem})"


def _crossing_times(run: ScenarioRun) -> list[float]:
    return [float(c["t"]) for c in run.scenario.meta["crossings"]]


def plot_paths(runs: Sequence[ScenarioRun], out: Path) -> Path:
    """The path of every law over the workspace, with the Type 2 locus and the planned crossing points."""
    plt = _plt()
    from fivebar.plant import params as parameters
    meta = runs[0].scenario.meta
    p = runs[0].scenario.robot.model
    wm = tuple(int(w) for w in meta["working_modes"])
    fig, ax = plt.subplots(figsize=(7, 6))
    try:
        from fivebar.plant.plots import draw_workspace
        draw_workspace(ax, p, wm, scale=1e3)
    except ImportError:  # the workspace drawing is optional for the path plot
        pass
    from fivebar.controller.trajectory import load as load_traj
    ref = load_traj(runs[0].scenario.trajectory)
    ax.plot(ref.x[:, 0] * 1e3, ref.x[:, 1] * 1e3, "k--", lw=1, label="planned")
    for r in runs:
        s = r.result.signals
        ax.plot(s["plant.x"] * 1e3, s["plant.y"] * 1e3, lw=1.2, label=_label(r))
    for c in meta["crossings"]:
        ax.plot(c["x"] * 1e3, c["y"] * 1e3, "r*", ms=12)
    lo, hi = ref.x.min(axis=0) * 1e3 - 25, ref.x.max(axis=0) * 1e3 + 25  # zoom on the motion
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title("End-effector paths; red stars: planned Type 2 crossings")
    ax.set_aspect("equal", adjustable="box")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = out / "paths.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_fig4(runs: Sequence[ScenarioRun], out: Path, name: str = "fig4_all_laws") -> Path:
    """The paper's Fig. 4 (b) for every run: torques; the true tracking error |x - x_d|, the estimated one
    |x_est - x_d| (what the paper plots: its controller knew only its estimate) and the estimate's own error;
    kappa; the planned crossings t* as dotted lines."""
    plt = _plt()
    fig, axes = plt.subplots(3, len(runs), figsize=(4.2 * len(runs), 8), sharex=True, squeeze=False)
    for j, r in enumerate(runs):
        s, t = r.result.signals, r.result.time
        tc = _crossing_times(r)
        a0, a1, a2 = axes[0, j], axes[1, j], axes[2, j]
        a0.plot(t, s["controller.tau1"], label="tau1")
        a0.plot(t, s["controller.tau2"], label="tau2")
        a0.set_ylabel("torque [N m]")
        a0.set_title(f"{_label(r)}: {'crossed' if r.metrics.crossed else 'FAILED'}", fontsize=10)
        err = np.hypot(s["plant.x"] - s["controller.x_des"], s["plant.y"] - s["controller.y_des"])
        est = np.hypot(s["plant.x"] - s["controller.x_est"], s["plant.y"] - s["controller.y_est"])
        err_est = np.hypot(s["controller.x_est"] - s["controller.x_des"], s["controller.y_est"] - s["controller.y_des"])
        a1.semilogy(t, np.maximum(err * 1e3, 1e-6), label="tracking |x - x_d| (true)")
        a1.semilogy(t, np.maximum(err_est * 1e3, 1e-6), label="tracking |x_est - x_d| (estimated)", alpha=0.8)
        a1.semilogy(t, np.maximum(est * 1e3, 1e-6), label="estimate |x_est - x|", alpha=0.6)
        a1.set_ylabel("error [mm]")
        a2.plot(t, s["plant.kappa"], label="kappa (plant)")
        if "controller.kappa_est" in s:
            a2.plot(t, s["controller.kappa_est"], "--", label="kappa_est")
        a2.axhline(0, color="k", lw=0.5)
        a2.set_ylabel("kappa")
        a2.set_xlabel("t [s]")
        for ax in (a0, a1, a2):
            for tt in tc:
                ax.axvline(tt, color="r", lw=0.8, ls=":")
            ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = out / f"{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_html(table: str, figures: Sequence[Path], out: Path, title: str = "fivebar-fmi demo") -> Path:
    """One page with the result table and every figure."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1400px} pre{background:#f4f4f4;padding:1em}"
             " img{max-width:100%;border:1px solid #ddd;margin:1em 0}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             "<p>Five-bar robot crossing a Type 2 singularity twice (A &rarr; B &rarr; A), co-simulated with the "
             "plant and controller FMUs through FMPy. Red lines and stars: the planned crossings.</p>",
             f"<pre>{html.escape(table)}</pre>"]
    for f in figures:
        parts.append(f"<h2>{html.escape(f.stem.replace('_', ' '))}</h2><img src='{html.escape(f.name)}' "
                     f"alt='{html.escape(f.stem)}'>")
    parts.append("</body></html>")
    path = out / "index.html"
    path.write_text("\n".join(parts))
    return path


def animate_crossing(run: ScenarioRun, out: Path, frames: int = 90, name: str = "crossing.gif") -> Path:
    """A GIF of the mechanism (true plant pose) through the whole run, over the Type 2 locus."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    from fivebar.plant import kinematics as kin
    from fivebar.plant import params as parameters
    from fivebar.plant import workspace as ws
    p = run.scenario.robot.model
    wm = tuple(int(w) for w in run.scenario.meta["working_modes"])
    s, t = run.result.signals, run.result.time
    a11, a21 = kin.base_points(p)
    fig, ax = plt.subplots(figsize=(5, 5))
    for curve in ws.type2_locus(p, wm):
        ax.plot(curve[:, 0] * 1e3, curve[:, 1] * 1e3, color="#d62728", lw=1.5)
    ax.plot(s["plant.x"] * 1e3, s["plant.y"] * 1e3, color="0.7", lw=0.8)
    legs, = ax.plot([], [], "o-", color="k", lw=2.5, ms=5)
    trace, = ax.plot([], [], color="#1f77b4", lw=1.5)
    label = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9)
    ax.set_xlim(-125, 125)
    ax.set_ylim(-25, 185)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(f"{_label(run)}; red: Type 2 locus", fontsize=9)
    idx = np.linspace(0, len(t) - 1, frames).astype(int)

    def draw(i):
        k = idx[i]
        e1 = a11 + p.leg1.lp * kin.u(s["plant.q11"][k])
        e2 = a21 + p.leg2.lp * kin.u(s["plant.q21"][k])
        x = np.array([s["plant.x"][k], s["plant.y"][k]])
        pts = np.array([a11, e1, x, e2, a21]) * 1e3
        legs.set_data(pts[:, 0], pts[:, 1])
        trace.set_data(s["plant.x"][:k + 1] * 1e3, s["plant.y"][:k + 1] * 1e3)
        kap = s["plant.kappa"][k]
        label.set_text(f"t = {t[k]:.2f} s   kappa = {kap:+.3f}   assembly mode {'+1' if kap > 0 else '-1'}")
        return legs, trace, label

    anim = FuncAnimation(fig, draw, frames=frames, blit=True)
    path = out / name
    anim.save(path, writer=PillowWriter(fps=15))
    plt.close(fig)
    return path
