"""`fivebar summary`: the model summary of a parameter set (parameters with units, workspace, loci, masses,
a sample configuration's kappa and mass-matrix condition)."""

from __future__ import annotations


import numpy as np

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant import params as params_mod
from fivebar.plant import workspace as ws
from fivebar.plant.params import FiveBarParams

UNITS: dict[str, str] = {
    "base.d": "m", "lp": "m", "ld": "m", "prox.m": "kg", "prox.c": "m", "prox.Izz": "kg m^2", "dist.m": "kg",
    "dist.c": "m", "dist.Izz": "kg m^2", "Ia": "kg m^2", "fv": "N m s/rad", "fc": "N m", "ee.m": "kg",
    "gravity.x": "m/s^2", "gravity.y": "m/s^2", "encoder.counts_per_rev": "1/rev", "encoder.noise_std": "rad",
    "ctrl.tau_max": "N m", "ctrl.period": "s", "ctrl.Kp": "1/s^2", "ctrl.Kd": "1/s", "ctrl.Ki": "1/s^3",
    "ctrl.eps_sing": "1", "solver.h_max": "s",
}


def unit_of(key: str) -> str:
    """The SI unit of an FMU parameter name."""
    if key in UNITS:
        return UNITS[key]
    return UNITS.get(key.split(".", 1)[1] if key.startswith("leg") else key, "")


def sample_pose(p: FiveBarParams, working_modes: tuple[int, int]) -> np.ndarray:
    """A pose in the middle of the workspace, on the side of the base where the sample robot stands."""
    (xmin, xmax), (ymin, ymax) = ws.bounding_box(p)
    return np.array([0.5 * (xmin + xmax), 0.6 * ymax])


def summarize(pset: params_mod.ParameterSet, working_modes: tuple[int, int] = (-1, 1)) -> dict:
    """Everything the summary prints, as plain data."""
    p = pset.model
    flat = pset.flat()
    parameters = {k: {"value": v, "unit": unit_of(k)} for k, v in flat.items()}
    masses = {
        "leg1": p.leg1.m_p + p.leg1.m_d, "leg2": p.leg2.m_p + p.leg2.m_d, "ee": p.m_e,
        "total_moving": p.leg1.m_p + p.leg1.m_d + p.leg2.m_p + p.leg2.m_d + p.m_e,
    }
    loci = {}
    for wm in ws.WORKING_MODES:
        curves = ws.type2_locus(p, wm)
        ext = ws.curves_extent(curves)
        loci[f"{wm[0]:+d},{wm[1]:+d}"] = {
            "curves": len(curves), "length_m": ws.curves_length(curves),
            "x_range_m": list(ext[0]) if ext else None, "y_range_m": list(ext[1]) if ext else None,
            "degenerate_arcs": sum(len(d.arcs) for d in ws.degenerate_configurations(p, wm)),
        }
    degen = [d.elbow.tolist() for d in ws.degenerate_configurations(p)]
    x = sample_pose(p, working_modes)
    sample: dict = {"x_m": x.tolist(), "working_modes": list(working_modes)}
    try:
        s = dyn.State.from_pose(p, x, np.zeros(2), working_modes)
        q, _ = s.full(p)
        Mz, _ = dyn.z_dynamics(p, s)
        sample.update({
            "qa_rad": s.qa.tolist(), "kappa": kin.kappa(p, s.qa, x),
            "assembly_mode": kin.assembly_mode(p, s.qa, x),
            "configuration": kin.classify(p, s.qa, x).value,
            "cond_M_full": float(np.linalg.cond(dyn.mass_matrix(p, q))),
            "cond_M_z": float(np.linalg.cond(Mz)),
            "cond_J_inv": float(np.linalg.cond(kin.J_inv(p, s.qa, x))),
        })
    except kin.KinematicsError as exc:
        sample["error"] = str(exc)
    (bx, by) = ws.bounding_box(p)
    return {
        "name": p.name, "path": str(pset.path) if pset.path else None, "parameters": parameters,
        "workspace": {"area_m2": ws.reachable_area(p), "bounding_box_m": [list(bx), list(by)],
                      "type1_radii_m": [[r0, r1] for _, r0, r1 in ws.annuli(p)]},
        "type2_locus": loci, "degenerate_elbow_points_m": degen, "masses_kg": masses, "sample": sample,
    }


def format_text(s: dict) -> str:
    """The summary as aligned text."""
    lines = [f"parameter set {s['name']}" + (f"  ({s['path']})" if s["path"] else ""), "", "parameters:"]
    for k, v in s["parameters"].items():
        lines.append(f"  {k:<24} {v['value']:>12.6g} {v['unit']}")
    w = s["workspace"]
    lines += ["", "workspace:",
              f"  reachable area          {w['area_m2'] * 1e4:10.2f} cm^2",
              f"  bounding box            x [{w['bounding_box_m'][0][0]:.4f}, {w['bounding_box_m'][0][1]:.4f}] m,"
              f" y [{w['bounding_box_m'][1][0]:.4f}, {w['bounding_box_m'][1][1]:.4f}] m",
              "  Type 1 radii            " + ", ".join(f"leg{i + 1} [{a:.4f}, {b:.4f}] m"
                                                        for i, (a, b) in enumerate(w["type1_radii_m"])),
              "", "Type 2 locus (kappa = 0, degenerate arcs excluded), per working modes:"]
    for wm, d in s["type2_locus"].items():
        if d["curves"]:
            lines.append(f"  ({wm})  {d['curves']} curve(s), length {d['length_m'] * 1e3:7.1f} mm,"
                         f" x [{d['x_range_m'][0]:+.4f}, {d['x_range_m'][1]:+.4f}] m,"
                         f" y [{d['y_range_m'][0]:+.4f}, {d['y_range_m'][1]:+.4f}] m,"
                         f" {d['degenerate_arcs']} degenerate arc(s)")
        else:
            lines.append(f"  ({wm})  none")
    if s["degenerate_elbow_points_m"]:
        lines.append("  degenerate (coincident elbows) at " + ", ".join(
            f"({a:+.4f}, {b:+.4f}) m" for a, b in s["degenerate_elbow_points_m"]))
    m = s["masses_kg"]
    lines += ["", "masses:", f"  leg1 {m['leg1']:.4f} kg, leg2 {m['leg2']:.4f} kg, end effector {m['ee']:.4f} kg,"
              f" total moving {m['total_moving']:.4f} kg"]
    sm = s["sample"]
    lines += ["", f"sample configuration: x = ({sm['x_m'][0]:+.4f}, {sm['x_m'][1]:+.4f}) m,"
              f" working modes ({sm['working_modes'][0]:+d}, {sm['working_modes'][1]:+d})"]
    if "error" in sm:
        lines.append(f"  {sm['error']}")
    else:
        lines += [f"  qa = ({sm['qa_rad'][0]:+.4f}, {sm['qa_rad'][1]:+.4f}) rad, kappa = {sm['kappa']:+.4f}"
                  f" (assembly mode {sm['assembly_mode']:+d}, {sm['configuration']})",
                  f"  cond M (full) = {sm['cond_M_full']:.3g}, cond M_z = {sm['cond_M_z']:.3g},"
                  f" cond J_inv = {sm['cond_J_inv']:.3g}"]
    return "\n".join(lines)


def model_summary(name_or_set: str | params_mod.ParameterSet = params_mod.DEFAULT_SET,
                  working_modes: tuple[int, int] = (-1, 1)) -> dict:
    """summarize() of a parameter set given by name, path or loaded set (what `fivebar demo` prints)."""
    pset = name_or_set if isinstance(name_or_set, params_mod.ParameterSet) else params_mod.load(name_or_set)
    return summarize(pset, working_modes)


format_summary = format_text


__all__ = ["summarize", "model_summary", "format_text", "format_summary", "unit_of"]
