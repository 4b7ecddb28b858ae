"""`fivebar plot workspace`: the reachable workspace, Type 1 boundary, Type 2 locus and degenerate points.

``draw_workspace(ax, p, working_modes)`` is the reusable piece (the planner's plots draw their paths on it).
Regions are shaded by the assembly mode sign(kappa) (one colour per mode) for the chosen working modes.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Circle, Patch  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from fivebar.plant import params as params_mod  # noqa: E402
from fivebar.plant.cli_args import parse_working_modes  # noqa: E402,F401  (its home; re-exported)
from fivebar.plant import workspace as ws  # noqa: E402
from fivebar.plant.params import FiveBarParams  # noqa: E402

# One colour per assembly mode (sign kappa), and for the loci.
COLOR_KAPPA_POS = "#9ecae1"  # assembly mode +1
COLOR_KAPPA_NEG = "#fdd0a2"  # assembly mode -1
COLOR_TYPE1 = "#555555"
COLOR_TYPE2 = "#d62728"
COLOR_DEGENERATE = "#6a3d9a"


def draw_workspace(ax, p: FiveBarParams, working_modes: tuple[int, int] = (1, 1), grid: int = 400,
                   legend: bool = True, show_robot: bool = True, scale: float = 1.0) -> dict:
    """Draw the workspace of working modes wm on ax; returns the traced loci (type2 curves, degenerate sets).

    Coordinates are drawn multiplied by ``scale`` (1: metres, 1e3: millimetres); the returned curves stay in m.
    """
    (xmin, xmax), (ymin, ymax) = ws.bounding_box(p)
    pad = 0.05 * max(xmax - xmin, ymax - ymin)
    X, Y = np.meshgrid(np.linspace(xmin - pad, xmax + pad, grid), np.linspace(ymin - pad, ymax + pad, grid))
    K = ws.kappa_grid(p, X, Y, working_modes)
    S = np.where(np.isnan(K), np.nan, np.sign(K))
    k = scale
    ax.pcolormesh(k * X, k * Y, np.ma.masked_invalid(S), cmap=ListedColormap([COLOR_KAPPA_NEG, COLOR_KAPPA_POS]),
                  vmin=-1, vmax=1, shading="auto", rasterized=True, zorder=0)
    # |kappa| iso-lines: how close to the Type 2 locus
    ax.contour(k * X, k * Y, np.abs(np.nan_to_num(K, nan=1.0)), levels=[0.05, 0.2, 0.5], colors="k", linewidths=0.4,
               alpha=0.35, zorder=1)
    for a, rin, rout in ws.annuli(p):
        for r in (rin, rout):
            if r > 0:
                ax.add_patch(Circle(k * a, k * r, fill=False, color=COLOR_TYPE1, lw=1.0, ls="--", zorder=2))
    curves = ws.type2_locus(p, working_modes)
    for c in curves:
        ax.plot(k * c[:, 0], k * c[:, 1], color=COLOR_TYPE2, lw=2.0, zorder=3)
    degen = ws.degenerate_configurations(p, working_modes)
    for dset in degen:
        for arc in dset.arcs:
            ax.plot(k * arc[:, 0], k * arc[:, 1], color=COLOR_DEGENERATE, lw=2.0, ls=(0, (2, 1.5)), zorder=3)
        ax.plot(*(k * dset.elbow), marker="X", color=COLOR_DEGENERATE, ms=9, zorder=4, ls="none")
    a11, a21 = p.base
    ax.plot([k * a11[0], k * a21[0]], [k * a11[1], k * a21[1]], "ks-", ms=6, lw=2.5, zorder=5)
    if show_robot:
        _draw_sample_robot(ax, p, working_modes, k)
    ax.set_aspect("equal")
    ax.set_xlim(k * (xmin - pad), k * (xmax + pad))
    ax.set_ylim(k * (ymin - pad), k * (ymax + pad))
    unit = {1.0: "m", 1e3: "mm", 1e2: "cm"}.get(float(scale), f"m x {scale:g}")
    ax.set_xlabel(f"x [{unit}]")
    ax.set_ylabel(f"y [{unit}]")
    ax.set_title(f"{p.name}: working modes ({working_modes[0]:+d}, {working_modes[1]:+d})")
    handles = [Patch(color=COLOR_KAPPA_POS, label="assembly mode +1 (kappa > 0)"),
                   Patch(color=COLOR_KAPPA_NEG, label="assembly mode -1 (kappa < 0)"),
                   Line2D([], [], color=COLOR_TYPE2, lw=2, label="Type 2 locus (kappa = 0)"),
                   Line2D([], [], color=COLOR_TYPE1, lw=1, ls="--", label="Type 1 boundary"),
               Line2D([], [], color="k", lw=0.4, label="|kappa| = 0.05, 0.2, 0.5")]
    if degen:
        handles.append(Line2D([], [], color=COLOR_DEGENERATE, marker="X", ls=(0, (2, 1.5)),
                              label="degenerate (elbows coincide): kappa = 0, not crossable"))
    if legend:
        ax.legend(handles=handles, loc="lower left", fontsize=7, framealpha=0.9)
    return {"type2": curves, "degenerate": degen, "handles": handles}


def _draw_sample_robot(ax, p: FiveBarParams, working_modes: tuple[int, int], k: float = 1.0) -> None:
    """The robot at a reachable pose well inside the workspace, for scale."""
    from fivebar.plant import kinematics as kin
    (xmin, xmax), (ymin, ymax) = ws.bounding_box(p)
    best = None
    for y in np.linspace(ymin, ymax, 41):
        x = np.array([0.5 * (xmin + xmax), y])
        if ws.type1_margin(p, x) > 0:
            qa = kin.igm(p, x, working_modes)
            kap = abs(kin.kappa(p, qa, x))
            if best is None or kap > best[0]:
                best = (kap, x, qa)
    if best is None:
        return
    _, x, qa = best
    e1, e2 = kin.elbows(p, qa)
    a11, a21 = kin.base_points(p)
    for a, e in ((a11, e1), (a21, e2)):
        ax.plot([k * a[0], k * e[0], k * x[0]], [k * a[1], k * e[1], k * x[1]], "-o", color="#333333", lw=1.5,
                ms=3, zorder=6)
    ax.plot(k * x[0], k * x[1], "o", color="k", ms=5, zorder=7)


def plot_workspace(p: FiveBarParams, working_modes: tuple[int, int] | None, out: Path) -> Path:
    """Write the workspace PNG: the given working modes, or all four in a 2x2 figure when None."""
    modes = [working_modes] if working_modes is not None else list(ws.WORKING_MODES)
    ncol = 1 if len(modes) == 1 else 2
    nrow = math.ceil(len(modes) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.5 * ncol, 6.0 * nrow), squeeze=False)
    for ax, wm in zip(axes.flat, modes):
        handles = draw_workspace(ax, p, wm, legend=False)["handles"]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.1 / nrow, 1, 1))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def write_workspace_plot(out: Path | str, params: FiveBarParams | str = params_mod.DEFAULT_SET,
                         working_modes: tuple[int, int] | None = None) -> Path:
    """plot_workspace() for a parameter set given by name/path or as a model (what `fivebar demo` calls)."""
    p = params if isinstance(params, FiveBarParams) else params_mod.load(params).model
    return plot_workspace(p, tuple(working_modes) if working_modes is not None else None, Path(out))


__all__ = ["draw_workspace", "plot_workspace", "write_workspace_plot", "parse_working_modes"]
