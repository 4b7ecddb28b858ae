"""``fivebar study``: comparison tables of laws x pose estimators on the closed loop (design sections 9, 11).

    fivebar study estimators [--json] [--quick] [--jobs N]   law x estimator on the default trajectories
    fivebar study robustness [--json] [--quick]              our estimator under mismatch, delay, payload, offset
    fivebar study speeds [--json] [--quick]                  slow (0.025 m/s) and fast (0.25 m/s) crossings,
                                                             planned on the fly (about 40 s of planning)

The runner is pluggable: ``run_rows(rows, controller_factory, plant_factory)`` takes the factories of
controller.closed_loop, so the same table runs on the Python reference now and on the FMUs later.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

from controller import closed_loop as cl
from controller import laws
from controller import trajectory as trj

# estimator column -> (est.method, est.pose_source)
ESTIMATORS: dict[str, tuple[int, int]] = {
    "paper-dgm": (0, 0),  # the paper's DGM from the 2^17 encoders
    "ours-ekf": (1, 0),  # our EKF from the same encoders
    "external-fd": (0, 1),  # exact pose input, filtered finite-difference velocity
    "external-ekf": (1, 1),  # exact pose input, model-based (EKF) velocity
}


@dataclass(frozen=True)
class Row:
    label: dict[str, str]
    scenario: cl.Scenario


def estimator_rows(quick: bool = False) -> list[Row]:
    """Every law x estimator on the t_s-criterion trajectory, plus every law x ours on the w_d = 0 one."""
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    rows = []
    for law, lname in laws.LAW_NAMES.items():
        for ename, (m, ps) in ESTIMATORS.items():
            rows.append(Row({"law": lname, "estimator": ename, "trajectory": "ts"},
                            base.with_(law=law, method=m, pose_source=ps, ref_file=str(trj.default_path("ts")))))
    wd = trj.default_path("wd")
    if wd.is_file():
        for law, lname in laws.LAW_NAMES.items():
            rows.append(Row({"law": lname, "estimator": "ours-ekf", "trajectory": "wd"},
                            base.with_(law=law, method=1, pose_source=0, ref_file=str(wd))))
    return rows


def mass_mismatch(factor: float = 1.1) -> dict[str, float]:
    """Controller-side model with every mass and inertia scaled by factor (a "masses 10 % off" controller)."""
    from plant.params import dextar_like
    return {k: v * factor for k, v in dextar_like().to_dict().items() if k.endswith((".m", ".Izz"))}


def robustness_rows(quick: bool = False) -> list[Row]:
    """The paper's law with ours and with the paper's DGM under the perturbations of design section 9."""
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    cases = {"nominal": {}, "masses +10 %": {"mismatch": mass_mismatch()}, "one-step delay": {"delay": 1},
             "50 g payload": {"payload": 0.05}, "1 mm initial offset": {"init_offset": (1e-3, 0.0)},
             "all four": {"mismatch": mass_mismatch(), "delay": 1, "payload": 0.05, "init_offset": (1e-3, 0.0)}}
    rows = []
    for ename in ("ours-ekf", "paper-dgm"):
        m, ps = ESTIMATORS[ename]
        for cname, kw in cases.items():
            rows.append(Row({"law": "paper", "estimator": ename, "case": cname},
                            base.with_(method=m, pose_source=ps, **kw)))
    return rows


# crossing-speed variants of the default A -> B -> A (planner options)
SPEED_CASES: dict[str, dict[str, Any]] = {
    "slow 0.025 m/s": {"speed_bounds": (0.015, 0.025), "speed_guess": 0.02, "move_time": 2.5},
    "fast 0.25 m/s": {"speed_bounds": (0.2, 0.3), "speed_guess": 0.25, "move_time": 0.7},
}


def speed_rows(quick: bool = False, workdir: str | None = None) -> list[Row]:
    """Paper and classic laws x ours and the paper's DGM on slower and faster planned crossings."""
    import tempfile
    from pathlib import Path

    from controller import planner
    out = Path(workdir or tempfile.mkdtemp(prefix="fivebar-study-"))
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    rows = []
    for i, (cname, opts) in enumerate(SPEED_CASES.items()):
        tr = planner.plan("dextar_like", planner.DEFAULT_START, planner.DEFAULT_GOAL,
                          planner.DEFAULT_WORKING_MODES, return_trip=True, **opts)
        csv, _ = trj.save(tr, out / f"speed_case_{i}.csv")
        for law in (laws.LAW_PAPER, laws.LAW_CLASSIC):
            for ename in ("ours-ekf", "paper-dgm"):
                m, ps = ESTIMATORS[ename]
                rows.append(Row({"law": laws.LAW_NAMES[law], "estimator": ename, "case": cname},
                                base.with_(law=law, method=m, pose_source=ps, ref_file=str(csv))))
    return rows


def _run_one(args: tuple[Row, Callable[..., Any], Callable[..., Any]]) -> dict[str, Any]:
    row, cf, pf = args
    r = cl.run(row.scenario, cf, pf)
    m = r.metrics
    return {**row.label, "crossed": m["crossed"], "modes": m["actual_modes"], "planned": m["planned_modes"],
            "peak_error_mm": m["peak_error_mm"], "rms_error_mm": m["rms_error_mm"],
            "final_error_mm": m["final_error_mm"], "peak_tau": m["peak_tau"],
            "peak_tau_raw_near_crossing": m["peak_tau_raw_near_crossing"],
            "longest_saturation_s": m["longest_saturation_s"], "peak_est_error_mm": m["peak_est_error_mm"]}


def run_rows(rows: list[Row], controller_factory: Callable[..., Any] = cl.python_controller_factory,
             plant_factory: Callable[..., Any] = cl.python_plant_factory, jobs: int = 1) -> list[dict[str, Any]]:
    """Run every row's scenario with the given factories; one result dict per row, in order."""
    work = [(r, controller_factory, plant_factory) for r in rows]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            return list(ex.map(_run_one, work))
    return [_run_one(w) for w in work]


def format_table(results: list[dict[str, Any]], keys: tuple[str, ...]) -> str:
    """Plain-text table: label columns, then the verdict and the section-11 numbers."""
    head = list(keys) + ["crossed", "modes", "peak err mm", "RMS err mm", "final mm", "peak |tau| N m",
                         "raw |tau| @t* N m", "est. peak err mm"]
    lines = []
    for r in results:
        lines.append([str(r[k]) for k in keys] + [
            "yes" if r["crossed"] else "NO", "".join("+" if m > 0 else "-" for m in r["modes"]),
            f"{r['peak_error_mm']:.4f}", f"{r['rms_error_mm']:.4f}", f"{r['final_error_mm']:.4f}",
            f"{r['peak_tau']:.3f}", f"{r['peak_tau_raw_near_crossing']:.3g}", f"{r['peak_est_error_mm']:.4f}"])
    widths = [max(len(h), *(len(l[i]) for l in lines)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*l) for l in lines]
    return "\n".join(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("estimators", "robustness", "speeds"), help="which comparison to run")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument("--quick", action="store_true", help="plant at h_max = 5e-4 s, shorter settling")
    parser.add_argument("--jobs", type=int, default=1, help="parallel runs (processes)")


def run(args: argparse.Namespace) -> int:
    if args.which == "estimators":
        rows, keys = estimator_rows(args.quick), ("law", "estimator", "trajectory")
    elif args.which == "robustness":
        rows, keys = robustness_rows(args.quick), ("law", "estimator", "case")
    else:
        rows, keys = speed_rows(args.quick), ("law", "estimator", "case")
    results = run_rows(rows, jobs=max(1, args.jobs))
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(format_table(results, keys))
        print("crossed = true assembly modes as planned, saturated <= 5 ms in a row, settled within 0.1 mm "
              "(design section 11); 2^17 counts/rev, 1 kHz, dextar_like.")
    return 0


__all__ = ["ESTIMATORS", "SPEED_CASES", "Row", "estimator_rows", "robustness_rows", "speed_rows", "run_rows", "format_table",
           "add_arguments", "run", "mass_mismatch"]
