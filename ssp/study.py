"""``fivebar study``: comparison tables of laws x pose estimators on the closed loop (design sections 9, 11).

    fivebar study estimators [--json] [--quick] [--jobs N]   law x estimator on the default trajectories
    fivebar study robustness [--json] [--quick]              our estimator under mismatch, delay, payload, offset
    fivebar study speeds [--json] [--quick]                  slow (0.025 m/s) and fast (0.25 m/s) crossings,
                                                             planned on the fly (about 40 s of planning)
    fivebar study joint [--json] [--quick]                   law 3 with its model along the reference and at the
                                                             estimate vs the paper law, both robots, with and
                                                             without a step of delay (docs/joint_space_ctc.md)
    ... --backend fmu                                        the same table on the FMUs (FiveBarController +
                                                             FiveBarPlant, FMI 2, through FMPy; `fivebar build`)

The runner is pluggable: ``run_rows(rows, controller_factory, plant_factory)`` takes the factories of
controller.closed_loop; ``fmu_controller_factory`` / ``fmu_plant_factory`` are the FMU ones (same loop, same
Gauss-Seidel timing and metrics; the FMU has no raw-torque output, so "raw |tau| @t*" is the limited torque there).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

from fivebar.controller import closed_loop as cl
from fivebar.controller import laws, pose_sources
from fivebar.controller import trajectory as trj
from fivebar.ssp import scenario

# estimator column: the pose-source names -> (est.method, est.pose_source), the scenario's one table
ESTIMATORS = scenario.ESTIMATORS
# what the Python closed loop can run: its plant (plant.simulation) has no external sensor, so the pose sources
# that need one (fused) are compared in the co-simulation campaigns (ssp.campaign), not here
LOOP_ESTIMATORS: dict[str, tuple[int, int]] = {n: c for n, c in ESTIMATORS.items() if n not in pose_sources.CAMERA_ON}


@dataclass(frozen=True)
class Row:
    label: dict[str, str]
    scenario: cl.Scenario


def estimator_rows(quick: bool = False) -> list[Row]:
    """Every law x estimator on the t_s-criterion trajectory, plus every law x ours on the w_d = 0 one."""
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    rows = []
    for law, lname in laws.LAW_NAMES.items():
        for ename, (m, ps) in LOOP_ESTIMATORS.items():
            rows.append(Row({"law": lname, "estimator": ename, "trajectory": "ts"},
                            base.with_(law=law, method=m, pose_source=ps, ref_file=str(trj.default_path("ts")))))
    wd = trj.default_path("wd")
    if wd.is_file():
        for law, lname in laws.LAW_NAMES.items():
            rows.append(Row({"law": lname, "estimator": "ekf", "trajectory": "wd"},
                            base.with_(law=law, method=1, pose_source=0, ref_file=str(wd))))
    return rows


def mass_mismatch(factor: float = 1.1) -> dict[str, float]:
    """Controller-side model with every mass and inertia scaled by factor (a "masses 10 % off" controller)."""
    from fivebar.plant.params import dextar_like
    return {k: v * factor for k, v in dextar_like().to_dict().items() if k.endswith((".m", ".Izz"))}


def robustness_rows(quick: bool = False) -> list[Row]:
    """The paper's law with ours and with the paper's DGM under the perturbations of design section 9."""
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    cases = {"nominal": {}, "masses +10 %": {"mismatch": mass_mismatch()}, "one-step delay": {"delay": 1},
             "50 g payload": {"payload": 0.05}, "1 mm initial offset": {"init_offset": (1e-3, 0.0)},
             "all four": {"mismatch": mass_mismatch(), "delay": 1, "payload": 0.05, "init_offset": (1e-3, 0.0)}}
    rows = []
    for ename in ("ekf", "dgm"):
        m, ps = ESTIMATORS[ename]
        for cname, kw in cases.items():
            rows.append(Row({"law": "paper", "estimator": ename, "case": cname},
                            base.with_(method=m, pose_source=ps, **kw)))
    return rows


# crossing-speed variants of the default A -> B -> A (planner options)
SPEED_CASES: dict[str, dict[str, Any]] = {
    "slow 0.025 m/s": {"speed_bounds": (0.015, 0.025), "move_time": 2.5},
    "fast 0.25 m/s": {"speed_bounds": (0.2, 0.3), "move_time": 0.7},
}


def speed_rows(workdir: str, quick: bool = False) -> list[Row]:
    """Paper and classic laws x ours and the paper's DGM on slower and faster planned crossings; the planned
    trajectories are written to `workdir`, which must outlive the rows' runs."""
    from pathlib import Path

    from fivebar.controller import planner
    out = Path(workdir)
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    rows = []
    for i, (cname, opts) in enumerate(SPEED_CASES.items()):
        tr = planner.plan("dextar_like", planner.DEFAULT_START, planner.DEFAULT_GOAL,
                          planner.DEFAULT_WORKING_MODES, return_trip=True, **opts)
        csv, _ = trj.save(tr, out / f"speed_case_{i}.csv")
        for law in (laws.LAW_PAPER, laws.LAW_CLASSIC):
            for ename in ("ekf", "dgm"):
                m, ps = ESTIMATORS[ename]
                rows.append(Row({"law": laws.LAW_NAMES[law], "estimator": ename, "case": cname},
                                base.with_(law=law, method=m, pose_source=ps, ref_file=str(csv))))
    return rows


# law 3's two model states, against the paper's law (docs/joint_space_ctc.md)
JOINT_CASES: dict[str, tuple[int, dict[str, Any]]] = {
    "paper": (laws.LAW_PAPER, {}),
    "joint, model along the reference": (laws.LAW_JOINT, {"ctrl.joint_model": laws.JOINT_MODEL_REFERENCE}),
    "joint, model at the estimate": (laws.LAW_JOINT, {"ctrl.joint_model": laws.JOINT_MODEL_ESTIMATE}),
}


def joint_rows(quick: bool = False, robots: tuple[str, ...] = ("dextar_like", "vertical_like"),
               estimators: tuple[str, ...] = ("ekf", "dgm"), delays: tuple[int, ...] = (0, 1)) -> list[Row]:
    """JOINT_CASES x pose source x robot (each on its shipped crossing) x delay (0 Gauss-Seidel, 1 a step of
    feedback delay, as a Jacobi master)."""
    base = cl.Scenario(h_max=5e-4 if quick else 1e-4, settle_time=0.3 if quick else 0.5)
    rows = []
    for robot in robots:
        ref = trj.default_path("ts", robot)
        for ename in estimators:
            m, ps = ESTIMATORS[ename]
            for delay in delays:
                for cname, (law, extra) in JOINT_CASES.items():
                    rows.append(Row({"law": cname, "estimator": ename,
                                     "case": robot + (", one-step delay" if delay else "")},
                                    base.with_(law=law, method=m, pose_source=ps, ref_file=str(ref), delay=delay,
                                               parameter_set=robot, controller_params=extra)))
    return rows


def _run_one(args: tuple[Row, Callable[..., Any], Callable[..., Any]]) -> dict[str, Any]:
    row, cf, pf = args
    r = cl.run(row.scenario, cf, pf)
    m = r.metrics
    return {**row.label, "crossed": m["crossed"], "reason": m["reason"], "modes": m["actual_modes"],
            "planned": m["planned_modes"], "peak_error_mm": m["peak_error_mm"], "rms_error_mm": m["rms_error_mm"],
            "crossing_error_mm": m["crossing_error_mm"],
            "final_error_mm": m["final_error_mm"], "peak_tau": m["peak_tau"],
            "peak_tau_raw_near_crossing": m["peak_tau_raw_near_crossing"],
            "longest_saturation_s": m["longest_saturation_s"], "peak_est_error_mm": m["peak_est_error_mm"]}


class _FmuInstance:
    """One FMI 2 co-simulation instance (controller.fmu_instance), variables by name; freed when garbage collected."""

    _unpacked: dict[str, Any] = {}  # per process: FMU path -> its Unpacked folder, shared by the study's instances

    def __init__(self, fmu: str, log: Callable[[str], None] | None = None):
        import weakref

        from fivebar.controller.fmu_instance import FmuInstance, Unpacked
        if fmu not in self._unpacked:  # kept by the class: removed when the process ends
            self._unpacked[fmu] = Unpacked(fmu, "study")
        self.inst = FmuInstance(fmu, "study", unpacked=self._unpacked[fmu])
        self.vars, self.slave, self.log = self.inst.variables, self.inst.fmu, self.inst.log
        self._fin = weakref.finalize(self, self.inst.free)
        self.t = 0.0

    def set(self, values: dict[str, Any]) -> None:
        for name, value in values.items():
            if name not in self.vars:
                raise KeyError(name)
            try:
                self.inst.set({name: value})
            except Exception as exc:
                raise RuntimeError(f"set {name}={value} failed: {self.log.reason()}") from exc

    def initialize(self, values: dict[str, Any]) -> None:
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.set(values)  # the study's values go in initialization mode (the start values of its inputs too)
        self.slave.exitInitializationMode()

    def get_all(self, names: tuple[str, ...]) -> dict[str, float]:
        return {n: float(v) for n, v in self.inst.get_many(names).items()}


_CTRL_OUT = ("tau1", "tau2", "x_est", "y_est", "vx_est", "vy_est", "x_des", "y_des", "err", "kappa_est",
             "assembly_mode_est", "criterion", "projecting", "saturated", "status")
_PLANT_OUT = ("q11", "q21", "dq11", "dq21", "x", "y", "vx", "vy", "kappa", "assembly_mode")


class FmuController(_FmuInstance):
    """FiveBarController.fmu with the closed loop's controller interface (set_inputs, do_step, outputs)."""

    def __init__(self, params: dict[str, Any], fmu: str | None = None, log: Callable[[str], None] | None = None):
        from fivebar.ssp import system
        super().__init__(str(fmu or system.fmu_path(system.CONTROLLER)), log)
        self.initialize({k: v for k, v in params.items() if k in self.vars})

    def set_inputs(self, **values: float) -> None:
        self.set(values)

    def do_step(self, t: float, H: float) -> int:
        self.slave.doStep(t, H)
        self._out = self.get_all(_CTRL_OUT)
        return int(self._out["status"])

    def outputs(self) -> dict[str, float]:
        return dict(self._out)


class FmuPlant(_FmuInstance):
    """FiveBarPlant.fmu with the closed loop's plant interface (outputs, step)."""

    def __init__(self, model, x0, working_modes, counts_per_rev: float, h_max: float, fmu: str | None = None):
        from fivebar.ssp import system
        super().__init__(str(fmu or system.fmu_path(system.PLANT)))
        self.initialize({**model.to_dict(), "init.x": float(x0[0]), "init.y": float(x0[1]),
                         "init.working_mode1": int(working_modes[0]), "init.working_mode2": int(working_modes[1]),
                         "encoder.counts_per_rev": int(counts_per_rev), "solver.h_max": float(h_max)})

    def outputs(self) -> dict[str, float]:
        return self.get_all(_PLANT_OUT)

    def step(self, tau, H: float) -> None:
        self.set({"tau1": float(tau[0]), "tau2": float(tau[1])})
        self.slave.doStep(self.t, H)
        self.t += H


def fmu_controller_factory(params: dict[str, Any], log: Callable[[str], None] | None = None) -> FmuController:
    """The controller FMU (build/fmu/FiveBarController.fmu), initialized with params."""
    return FmuController(dict(params), log=log)


def fmu_plant_factory(model, x0, working_modes, counts_per_rev: float, h_max: float) -> FmuPlant:
    """The plant FMU (build/fmu/FiveBarPlant.fmu) at rest at x0."""
    return FmuPlant(model, x0, working_modes, counts_per_rev, h_max)


BACKENDS: dict[str, tuple[Callable[..., Any], Callable[..., Any]]] = {
    "python": (cl.python_controller_factory, cl.python_plant_factory),
    "fmu": (fmu_controller_factory, fmu_plant_factory),
}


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


__all__ = ["ESTIMATORS", "LOOP_ESTIMATORS", "SPEED_CASES", "Row", "BACKENDS", "FmuController", "FmuPlant", "fmu_controller_factory",
           "fmu_plant_factory", "estimator_rows", "robustness_rows", "speed_rows", "run_rows", "format_table", "mass_mismatch", "JOINT_CASES", "joint_rows"]
