"""The single variable table of the FMUs: names, value references, causality, variability, units, start
values and descriptions. ``generate.py`` turns it into both modelDescription.xml files, the C header of value
references and start values (``model_variables.h/.c``) and ``documentation/index.html``, so XML and C cannot
drift.

Model-parameter start values come from the one parameter data file (``plant/data/dextar_like.toml``, read
through ``plant.params.load``); so do the sensor and solver defaults. Value references are assigned densely
in table order, 0 being ``time``.

Adding an FMU: write ``<name>_variables(pset) -> list[Var]`` and register an ``FmuSpec`` in ``FMUS``
(``FiveBarController`` will reuse ``model_parameters``, so a parameter set feeds both FMUs).
"""

from __future__ import annotations

from pathlib import Path

import hashlib
import math
import uuid
from dataclasses import dataclass, field, replace
from typing import Callable

from fivebar.plant.params import MODEL_KEYS, ParameterSet, load

# unit -> SI base-unit exponents (FMI UnitDefinitions)
UNITS: dict[str, dict[str, int]] = {
    "s": {"s": 1},
    "Hz": {"s": -1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
}


@dataclass(frozen=True)
class Var:
    """One scalar variable of an FMU."""

    name: str
    type: str  # "Float64" | "Int32" | "Boolean" | "String"
    causality: str  # parameter | calculatedParameter | input | output | local | independent
    variability: str  # constant | fixed | tunable | discrete | continuous
    description: str
    unit: str | None = None
    start: float | int | None = None
    min: float | None = None  # checked by the FMU on every set (inclusive unless min_exclusive)
    max: float | None = None
    min_exclusive: bool = False
    accept_nonfinite: bool = False  # NaN/Inf are set and left to the model (else an FMI error)
    # outputs, at initialization (ModelStructure/InitialUnknowns, generate.py): the inputs whose values set in
    # initialization mode the output's value after it depends on, and whether it depends on the parameters
    # (False: a constant start value, e.g. a torque that is 0 until the first doStep)
    init_inputs: tuple[str, ...] = ()
    init_from_parameters: bool = True
    vr: int = -1  # assigned by FmuSpec

    @property
    def c_name(self) -> str:
        return self.name.replace(".", "_")


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: identity, variables, model source file and default experiment."""

    model_identifier: str
    description: str
    model_source: str  # path under fmu_src/
    variables_of: Callable[[ParameterSet], list[Var]]
    default_experiment: dict[str, float] = field(default_factory=dict)
    extra_sources: tuple[str, ...] = ()  # more C files of this model, under fmu_src/
    extra_headers: tuple[str, ...] = ()  # its headers, under fmu_src/ (shipped in sources/)
    resources: tuple[str, ...] = ()  # files (relative to the repository root) shipped in resources/
    doc_html: str = ""  # the documentation page's model section (str.format: {de}, {log_categories}); "" = plant's

    def variables(self, pset: ParameterSet | None = None) -> list[Var]:
        """The table with value references assigned (dense, in order)."""
        pset = pset or load()
        out = []
        for i, v in enumerate(self.variables_of(pset)):
            out.append(Var(**{**v.__dict__, "vr": i}))
        names = [v.name for v in out]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"{self.model_identifier}: duplicate variable names {sorted(dup)}")
        inputs = {v.name for v in out if v.causality == "input"}
        for v in out:
            if v.init_inputs and v.causality != "output" or set(v.init_inputs) - inputs:
                raise ValueError(f"{self.model_identifier}: {v.name}.init_inputs {v.init_inputs} must name inputs "
                                 "of an output")
        return out

    def token(self, pset: ParameterSet | None = None) -> str:
        """Instantiation token (FMI 2 guid): a hash of the table, so a stale binary is rejected."""
        h = hashlib.sha256(self.model_identifier.encode())
        for v in self.variables(pset):
            h.update(repr(sorted(v.__dict__.items())).encode())
        return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=4)) + "}"


# ---------------------------------------------------------------------------------------------- shared blocks

_MODEL_PARAM_META: dict[str, tuple[str, str, dict]] = {
    "base.d": ("m", "distance between the base joints A11 and A21", {"min": 0.0, "min_exclusive": True}),
    "lp": ("m", "proximal link length A_i1-A_i2", {"min": 0.0, "min_exclusive": True}),
    "ld": ("m", "distal link length A_i2-A13", {"min": 0.0, "min_exclusive": True}),
    "prox.m": ("kg", "proximal link mass", {"min": 0.0, "min_exclusive": True}),
    "prox.c": ("m", "proximal CoM distance from the base joint, along the link", {"min": 0.0}),
    "prox.Izz": ("kg.m2", "proximal link inertia about its CoM", {"min": 0.0}),
    "dist.m": ("kg", "distal link mass", {"min": 0.0, "min_exclusive": True}),
    "dist.c": ("m", "distal CoM distance from the elbow, along the link", {"min": 0.0}),
    "dist.Izz": ("kg.m2", "distal link inertia about its CoM", {"min": 0.0}),
    "Ia": ("kg.m2", "rotor inertia on the actuated joint", {"min": 0.0}),
    "fv": ("N.m.s/rad", "viscous friction on the actuated joint", {"min": 0.0}),
    "fc": ("N.m", "Coulomb friction on the actuated joint (smoothed: fc tanh(dq / 0.01 rad/s))", {"min": 0.0}),
    "ee.m": ("kg", "end-effector point mass at A13 (end effector + payload)", {"min": 0.0}),
    "gravity.x": ("m/s2", "in-plane gravity, x component", {}),
    "gravity.y": ("m/s2", "in-plane gravity, y component", {}),
}


def model_parameters(pset: ParameterSet) -> list[Var]:
    """The five-bar model parameters (design section 6), start values from the parameter data file."""
    values = pset.model.to_dict()
    out = []
    for key in MODEL_KEYS:
        suffix = key.split(".", 1)[1] if key.startswith("leg") else key
        unit, desc, rng = _MODEL_PARAM_META[suffix]
        if key.startswith("leg"):
            desc = f"leg {key[3]}: {desc}"
        out.append(Var(key, "Float64", "parameter", "fixed", desc, unit, float(values[key]), **rng))
    return out


# ---------------------------------------------------------------------------------------------- FiveBarPlant

# Default initial pose: the start of the shipped default trajectory (elbows outward, the DexTAR's usual
# posture), so that both FMUs with their start values alone form the default scenario: a tool that ignores
# the SSP's parameter bindings (FMPy's simulate_ssp) still runs the A -> B -> A crossing.
def _default_init() -> dict[str, float | int]:
    import json
    meta = json.loads((Path(__file__).resolve().parent.parent / "controller" / "data"
                       / "default_crossing.json").read_text())
    wm = meta["working_modes"]
    return {"init.x": float(meta["start"][0]), "init.y": float(meta["start"][1]),
            "init.working_mode1": int(wm[0]), "init.working_mode2": int(wm[1])}


PLANT_INIT = _default_init()


def _default_experiment() -> dict[str, float]:
    """Both FMUs' DefaultExperiment: the default experiment's (controller.experiment: the shipped trajectory plus
    the settling time, the communication step, which ssp.scenario.Scenario defaults to as well), so a tool that
    runs an FMU alone runs the scenario's span."""
    from fivebar.controller import experiment
    return {"startTime": 0.0, "stopTime": experiment.stop_time(), "stepSize": experiment.STEP}


def plant_variables(pset: ParameterSet) -> list[Var]:
    s, solver = pset.sensors, pset.solver
    F, I = "Float64", "Int32"
    v = [Var("time", F, "independent", "continuous", "simulation time", "s")]
    v += model_parameters(pset)
    v += [
        Var("encoder.counts_per_rev", I, "parameter", "fixed",
            "encoder resolution of the actuated joints, counts per revolution (0 = ideal)", None,
            int(s.get("encoder.counts_per_rev", 0)), min=0),
        Var("encoder.noise_std", F, "parameter", "fixed",
            "standard deviation of the Gaussian noise added to the encoder readings", "rad",
            float(s.get("encoder.noise_std", 0.0)), min=0.0),
        Var("seed", I, "parameter", "fixed",
            "seed of the instance's noise generator (same seed, same noise)", None, 1),
        Var("init.x", F, "parameter", "fixed", "initial end-effector position x", "m", PLANT_INIT["init.x"]),
        Var("init.y", F, "parameter", "fixed", "initial end-effector position y", "m", PLANT_INIT["init.y"]),
        Var("init.vx", F, "parameter", "fixed",
            "initial end-effector velocity x (addition to design section 6: launches a free coast)", "m/s", 0.0),
        Var("init.vy", F, "parameter", "fixed",
            "initial end-effector velocity y (addition to design section 6: launches a free coast)", "m/s", 0.0),
        Var("init.working_mode1", I, "parameter", "fixed",
            "initial working mode of leg 1, sign(sin(p1 - q11)): +1 or -1", None,
            PLANT_INIT["init.working_mode1"], min=-1, max=1),
        Var("init.working_mode2", I, "parameter", "fixed",
            "initial working mode of leg 2, sign(sin(p2 - q21)): +1 or -1", None,
            PLANT_INIT["init.working_mode2"], min=-1, max=1),
        Var("solver.h_max", F, "parameter", "fixed",
            "largest internal step (RK4 + projection); each communication step is split into equal substeps",
            "s", float(solver.get("solver.h_max", 1e-4)), min=0.0, min_exclusive=True),
        Var("solver.tol", F, "parameter", "fixed",
            "0: fixed RK4 substeps of at most solver.h_max; > 0 (>= 1e-13): Dormand-Prince 5(4) with error control, "
            "steps of at most solver.h_max, error <= tol (1 + |y|) per step (addition to design section 6)",
            None, float(solver.get("solver.tol", 0.0)), min=0.0),
        Var("tau1", F, "input", "continuous", "motor torque on q11, held over the communication step", "N.m", 0.0),
        Var("tau2", F, "input", "continuous", "motor torque on q21, held over the communication step", "N.m", 0.0),
        Var("q11", F, "output", "continuous",
            "actuated angle of leg 1 as the encoder reads it (quantized, plus noise), absolute from the x axis", "rad"),
        Var("q21", F, "output", "continuous",
            "actuated angle of leg 2 as the encoder reads it (quantized, plus noise), absolute from the x axis", "rad"),
        Var("dq11", F, "output", "continuous", "true rate of q11", "rad/s"),
        Var("dq21", F, "output", "continuous", "true rate of q21", "rad/s"),
        Var("x", F, "output", "continuous", "true end-effector position x (A13)", "m"),
        Var("y", F, "output", "continuous", "true end-effector position y (A13)", "m"),
        Var("vx", F, "output", "continuous", "true end-effector velocity x", "m/s"),
        Var("vy", F, "output", "continuous", "true end-effector velocity y", "m/s"),
        Var("p1", F, "output", "continuous", "passive angle of distal link A12->A13, absolute (not wrapped)", "rad"),
        Var("p2", F, "output", "continuous", "passive angle of distal link A22->A13, absolute (not wrapped)", "rad"),
        Var("kappa", F, "output", "continuous",
            "normalised Type 2 measure det(A_r)/(l1d l2d) = sin(p2 - p1); 0 at a Type 2 singularity"),
        Var("assembly_mode", I, "output", "discrete", "sign(kappa): +1, -1 (0 exactly at kappa = 0)"),
        Var("constraint_error", F, "output", "continuous",
            "loop-closure error |Phi(q)| = |A13 via leg 1 - A13 via leg 2|", "m"),
        Var("energy", F, "output", "continuous",
            "kinetic (links, rotors, end effector) plus potential energy of in-plane gravity", "J"),
    ]
    v += external_sensor_variables()
    v += encoder_offset_variables("plant")
    v += camera_mount_variables()
    return v


def encoder_offset_variables(side: str) -> list[Var]:
    """encoder.offset1/2: the plant's constant encoder offsets, or the ones the controller assumes (a
    calibration's, subtracted from q11_meas/q21_meas); same names on both sides (controller.calibration.OFFSETS)."""
    what = ("constant offset of the {q} encoder: reading minus true angle (the encoder's zero off the kinematic "
            "zero), added before quantization" if side == "plant" else
            "offset of the {q} encoder the controller assumes (same name as the plant's; a calibration's, `fivebar "
            "calibrate`): subtracted from {q}_meas before estimation")
    return [Var(f"encoder.offset{i}", "Float64", "parameter", "fixed", what.format(q=q), "rad", 0.0,
                min=-0.1, max=0.1) for i, q in ((1, "q11"), (2, "q21"))]


# The external pose sensor (a camera or a laser tracker), appended so the value references before it keep theirs.
CAM_DEFAULTS = {"cam.enabled": 0, "cam.rate": 200.0, "cam.latency": 5e-3, "cam.noise_std": 2e-5,
                "cam.dropout": 0.0, "cam.seed": 2}
CAM_QUEUE = 512  # measurements in flight (taken, not yet delivered): cam.latency * cam.rate must stay below it
# (the calibration samples at 1 kHz: a 150 ms vision pipeline keeps 150 in flight)


def external_sensor_variables() -> list[Var]:
    """The plant's external pose sensor: parameters and outputs (off by default)."""
    F, I = "Float64", "Int32"
    d = CAM_DEFAULTS
    return [
        Var("cam.enabled", I, "parameter", "fixed",
            "external pose sensor: 1 on, 0 off (x_cam, y_cam hold 0, cam_valid = 0)", None, d["cam.enabled"],
            min=0, max=1),
        Var("cam.rate", F, "parameter", "fixed",
            "external sensor sample rate: the true pose is sampled at start + j / cam.rate", "Hz", d["cam.rate"],
            min=0.0, min_exclusive=True),
        Var("cam.latency", F, "parameter", "fixed",
            "external sensor latency: a sample taken at t_j is output from t_j + cam.latency on "
            f"(cam.latency * cam.rate < {CAM_QUEUE - 2})", "s", d["cam.latency"], min=0.0),
        Var("cam.noise_std", F, "parameter", "fixed",
            "standard deviation of the Gaussian noise on each coordinate of a sample", "m", d["cam.noise_std"],
            min=0.0),
        Var("cam.dropout", F, "parameter", "fixed",
            "probability that a sample is lost (never output; the previous one is held and ages)", None,
            d["cam.dropout"], min=0.0, max=1.0),
        Var("cam.seed", I, "parameter", "fixed",
            "seed of the external sensor's noise and dropouts (its own generator: the encoders' draws do not "
            "change when the sensor is switched on)", None, d["cam.seed"]),
        Var("x_cam", F, "output", "discrete", "external sensor: the latest delivered sample of x (0 before the "
            "first)", "m"),
        Var("y_cam", F, "output", "discrete", "external sensor: the latest delivered sample of y (0 before the "
            "first)", "m"),
        Var("cam_valid", I, "output", "discrete",
            "1 when x_cam, y_cam hold a delivered sample, 0 before the first one or with cam.enabled = 0"),
        Var("cam_age", F, "output", "discrete",
            "age of the sample in x_cam, y_cam: t - t_j (>= cam.latency; grows through dropouts; 0 when "
            "cam_valid = 0)", "s"),
    ]


# The camera as mounted (issue 23), appended after the encoder offsets so every value reference before keeps its.
# The frame: the camera's origin at (cam.offset_x, cam.offset_y) in the base frame, its axes turned by
# cam.rotation; the sample is the pose in that frame, R(-cam.rotation) (x - offset), plus the noise.
CAM_MOUNT = ("cam.offset_x", "cam.offset_y", "cam.rotation")


def camera_mount_variables() -> list[Var]:
    """The plant camera's registration and its timestamp errors (all 0: the ideal camera of before)."""
    F = "Float64"
    return [
        Var("cam.offset_x", F, "parameter", "fixed", "external sensor frame: x of its origin in the base frame",
            "m", 0.0, min=-1.0, max=1.0),
        Var("cam.offset_y", F, "parameter", "fixed", "external sensor frame: y of its origin in the base frame",
            "m", 0.0, min=-1.0, max=1.0),
        Var("cam.rotation", F, "parameter", "fixed", "external sensor frame: angle of its axes from the base "
            "frame's; x_cam, y_cam = R(-cam.rotation) (x - offset) + noise", "rad", 0.0, min=-math.pi,
            max=math.pi),
        Var("cam.age_jitter", F, "parameter", "fixed", "external sensor: standard deviation of each sample's "
            "timestamp error (Gaussian, its own generator): cam_age is the age the sensor reports, not the truth",
            "s", 0.0, min=0.0),
        Var("cam.age_bias", F, "parameter", "fixed", "external sensor: constant error of the reported age "
            "(cam_age = true age + cam.age_bias + the jitter)", "s", 0.0, min=-1.0, max=1.0),
    ]


# ---------------------------------------------------------------------------------------------- FiveBarController

# Trajectories shipped in the controller FMU's resources/ (ref.file = "" plays the first).
CONTROLLER_RESOURCES = ("controller/data/default_crossing.csv", "controller/data/default_crossing.json",
                        "controller/data/default_crossing.lqr.csv",
                        "controller/data/default_crossing_wd.csv", "controller/data/default_crossing_wd.json",
                        "controller/data/default_crossing_wd.lqr.csv")


def controller_variables(pset: ParameterSet) -> list[Var]:
    """FiveBarController (design section 6): the model parameters, the controller's, inputs and outputs.

    Start values of the controller parameters: controller.python_controller.CONTROL_DEFAULTS, overridden by the
    data file's [sensors] and [control] (exactly as the Python reference builds its defaults).
    """
    from fivebar.controller import laws, pose_sources
    from fivebar.controller.python_controller import CONTROL_DEFAULTS

    d = dict(CONTROL_DEFAULTS)
    for k, val in {**pset.sensors, **pset.control}.items():
        if k in d:
            d[k] = val
    F, I, B, S = "Float64", "Int32", "Boolean", "String"
    par = "parameter"

    def pf(name, desc, unit=None, **rng):
        return Var(name, F, par, "fixed", desc, unit, float(d[name]), **rng)

    def pi(name, desc, lo, hi):
        return Var(name, I, par, "fixed", desc, None, int(d[name]), min=lo, max=hi)

    v = [Var("time", F, "independent", "continuous", "simulation time", "s")]
    v += model_parameters(pset)
    v += [
        pi("ctrl.law", "control law: 0 the paper's (eq. 9 with the projection of w_u into Im(A_r^T)), "
           "1 classic (eq. 4 everywhere), 2 multimodel (w_d = 0 near the singularity), 3 joint (feedback on the "
           "actuated-joint errors through the pseudo-inverse of J_inv, then the paper's eq. 9), 4 lqr (time-varying "
           "LQR: eq. 9 feed-forward along the reference minus the gain schedule <ref.file stem>.lqr.csv)", 0,
           max(laws.LAW_NAMES)),
        pi("ctrl.joint_model", "law 3 (joint): where the model is evaluated: 0 along the reference, 1 at the "
           "estimate", 0, 1),
        pf("ctrl.Kp", "outer-loop position gain of u = x_d'' + Kd e' + Kp e + Ki int e", None, min=0.0),
        pf("ctrl.Kd", "outer-loop velocity gain", None, min=0.0),
        pf("ctrl.Ki", "outer-loop integral gain (anti-windup: not integrated while saturated or along t_s)", None,
           min=0.0),
        pf("ctrl.tau_max", "torque limit of each actuator; each component is clipped to +-tau_max", "N.m",
           min=0.0, min_exclusive=True),
        pf("ctrl.eps_sing", "singular band in |kappa|: projection weight 1 below eps/2, C1 blend to 0 at eps "
           "(must be < 1)", None, min=0.0),
        pi("est.method", pose_sources.fmu_doc("est.method"), 0, 1),
        pi("est.pose_source", pose_sources.fmu_doc("est.pose_source"), 0, 2),
        pf("est.accel_std", "EKF process noise: white acceleration error (model error, friction, payload)", "m/s2",
           min=0.0),
        pf("est.model_std", "EKF: joint-space uncertainty of the controller's kinematic model (calibration), "
           "added to the encoder noise; near kappa = 0 it lets the model carry the estimate", "rad", min=0.0),
        pf("est.pose_std", "EKF measurement noise of the external pose (est.pose_source = 1)", "m", min=0.0),
        pf("est.cam_std", "fused (est.pose_source = 2): noise std of each coordinate of the delayed external "
           "sensor's samples (x_cam, y_cam)", "m", min=0.0),
        pf("est.cam_gate", "fused: Mahalanobis gate; a sensor sample with r^T S^-1 r above it is rejected as an outlier "
           "(counted in cam_rejected, logged)", None, min=0.0, min_exclusive=True),
        pf("est.fc", "cutoff of the finite-difference velocity filter (est.method = 0: the external pose, and the DGM "
           "until its 10-pose velocity fit is full)", None, min=0.0),
        pf("est.eps", "|kappa| band of the DGM's branch rule (the branch nearest the reference pose; "
           "docs/dgm_near_locus.md)", None,
           min=0.0),
        pf("est.hysteresis", "|kappa| hysteresis of the assembly-mode decision assembly_mode_est", None, min=0.0),
        pf("est.init_tol", "start check: the initial pose must be within this of the reference pose, else zero "
           "torque and status 6 (retried every step)", "m", min=0.0, min_exclusive=True),
        Var("encoder.counts_per_rev", I, par, "fixed",
            "encoder resolution the estimator assumes (same name as the plant's); 0 = ideal", None,
            int(d["encoder.counts_per_rev"]), min=0),
        pf("encoder.noise_std", "encoder noise the estimator assumes (same name as the plant's)", "rad", min=0.0),
        *encoder_offset_variables("controller"),
        pi("ref.source", "reference: 0 the trajectory table ref.file, 1 the inputs x_ref ... ay_ref", 0, 1),
        Var("ref.file", S, par, "fixed",
            "trajectory CSV (t,x,y,vx,vy,ax,ay on a uniform grid); empty = the default shipped in resources/; "
            "a relative path is looked up in resources/ first, then in the working directory", None, ""),
        pi("init.working_mode1", "working mode of leg 1 (+1, -1) or 0: the pair whose IGM of the first reference "
           "pose is nearest the encoders", -1, 1),
        pi("init.working_mode2", "working mode of leg 2 (+1, -1) or 0: chosen with init.working_mode1", -1, 1),
        pi("init.assembly_mode", "initial assembly mode (+1, -1) or 0: the DGM branch nearest the first reference "
           "pose (est.pose_source = 0), sign(kappa(x_meas)) (est.pose_source = 1)", -1, 1),
        Var("ctrl.warn_on_fault", B, par, "fixed",
            "the doStep where a fault (status 1-5) appears returns Warning (true) or OK (false, for importers that "
            "stop at any Warning: fmusim, OMSimulator); the fault is logged and zeroes the torque either way", None,
            True),
    ]
    for name, desc, unit in (("q11_meas", "encoder reading of q11", "rad"), ("q21_meas", "encoder reading of q21", "rad"),
                             ("dq11_meas", "rate of q11, sampled with it (range-checked; the DGM estimator "
                              "brings an aged q11_meas to t with it)", "rad/s"),
                             ("dq21_meas", "rate of q21, sampled with it (as dq11_meas)", "rad/s"),
                             ("x_meas", "external end-effector pose x (est.pose_source = 1)", "m"),
                             ("y_meas", "external end-effector pose y (est.pose_source = 1)", "m"),
                             ("x_ref", "reference x (ref.source = 1)", "m"), ("y_ref", "reference y (ref.source = 1)", "m"),
                             ("vx_ref", "reference velocity x (ref.source = 1)", "m/s"),
                             ("vy_ref", "reference velocity y (ref.source = 1)", "m/s"),
                             ("ax_ref", "reference acceleration x (ref.source = 1)", "m/s2"),
                             ("ay_ref", "reference acceleration y (ref.source = 1)", "m/s2")):
        # non-finite values are accepted: a run-time fault (status 1, zero torque) at the next doStep
        v.append(Var(name, F, "input", "continuous", f"{desc}, sampled at the start of the step", unit, 0.0,
                     accept_nonfinite=True))
    # The delayed external sensor (est.pose_source = 2, fused), named as the plant's outputs they are wired to
    # (ssp.system.CONNECTIONS). A malformed sample (non-finite, negative age, cam_valid not 0/1) is not a fault:
    # the estimator rejects it (cam_rejected, logged) and carries the pose on the encoders.
    v += [Var("x_cam", F, "input", "discrete", "delayed external sensor: the latest sample of x (fused)", "m", 0.0,
              accept_nonfinite=True),
          Var("y_cam", F, "input", "discrete", "delayed external sensor: the latest sample of y (fused)", "m", 0.0,
              accept_nonfinite=True),
          Var("cam_valid", I, "input", "discrete", "delayed external sensor: 1 when x_cam, y_cam hold a sample, "
              "0 when none (fused)", None, 0),
          Var("cam_age", F, "input", "discrete", "delayed external sensor: the age of the sample, t - t_sample "
              "(fused)", "s", 0.0, accept_nonfinite=True)]
    out = "output"
    v += [
        Var("tau1", F, out, "discrete", "torque command on q11, held over [t, t + H) (after the limit)", "N.m"),
        Var("tau2", F, out, "discrete", "torque command on q21, held over [t, t + H) (after the limit)", "N.m"),
        Var("x_est", F, out, "discrete", "estimated end-effector position x at t", "m"),
        Var("y_est", F, out, "discrete", "estimated end-effector position y at t", "m"),
        Var("vx_est", F, out, "discrete", "estimated end-effector velocity x at t", "m/s"),
        Var("vy_est", F, out, "discrete", "estimated end-effector velocity y at t", "m/s"),
        Var("x_des", F, out, "discrete", "reference position x at t", "m"),
        Var("y_des", F, out, "discrete", "reference position y at t", "m"),
        Var("err", F, out, "discrete", "|x_des - x_est| at t", "m"),
        Var("kappa_est", F, out, "discrete", "kappa = det(A_r)/(l1d l2d) at the estimated pose"),
        Var("assembly_mode_est", I, out, "discrete", "estimated assembly mode (+1, -1)"),
        Var("criterion", F, out, "discrete", "t_s^T w_u before the projection (eq. 5): must vanish at kappa = 0",
            "N"),
        Var("projecting", B, out, "discrete", "the projection weight s(kappa_est) is > 0 (inside the band)"),
        Var("saturated", B, out, "discrete", "a torque component was clipped to +-ctrl.tau_max"),
        Var("status", I, out, "discrete", "0 ok; faults (zero torque, latched until reset): 1 non-finite "
            "measurement, 2 out-of-range measurement, 3 no consistent assembly, 4 estimator divergence, "
            "5 non-finite torque; 6 waiting for a measurement consistent with the reference start (not latched)"),
        Var("cam_used", I, out, "discrete", "fused: external sensor samples used so far (0 for the other pose "
            "sources)"),
        Var("cam_rejected", I, out, "discrete", "fused: external sensor samples rejected so far (Mahalanobis gate "
            "est.cam_gate, or malformed); each is logged (the first 20)"),
    ]
    # The camera as mounted (issue 23), appended so every value reference before keeps its.
    from fivebar.controller.estimators import CAM_MAX_AGE_LIMIT
    v += [
        pf("est.cam_offset_x", "fused: x of the external sensor frame's origin in the base frame, as the controller "
           "knows it (the plant's cam.offset_x; `fivebar calibrate` identifies it)", "m", min=-1.0, max=1.0),
        pf("est.cam_offset_y", "fused: y of the external sensor frame's origin (the plant's cam.offset_y)", "m",
           min=-1.0, max=1.0),
        pf("est.cam_rotation", "fused: angle of the external sensor frame's axes from the base frame's (the plant's "
           "cam.rotation): a sample is h = R(-est.cam_rotation) (x - offset)", "rad", min=-math.pi, max=math.pi),
        pf("est.cam_max_age", "fused: oldest sample the history takes (its sample time t - cam_age); an older one "
           f"is dropped (cam_dropped, logged); at most {CAM_MAX_AGE_LIMIT:g} s (the history's capacity at 1 kHz)",
           "s", min=0.0, min_exclusive=True, max=CAM_MAX_AGE_LIMIT),
        pf("est.cam_adapt", "fused: window, in samples, of the innovation-based estimate of the sensor's noise "
           "(the variance used is the larger of est.cam_std^2 and that estimate); 0: est.cam_std as told", None,
           min=0.0),
        Var("cam_dropped", I, out, "discrete", "fused: external sensor samples dropped for their age (older than "
            "est.cam_max_age or the history, or than the last sample used); each is logged (the first 20)"),
        Var("cam_std_est", F, out, "discrete", "fused: the noise std of the external sensor the filter uses "
            "(est.cam_std, or the innovation-based estimate when larger, est.cam_adapt > 0)", "m"),
    ]
    # Drive feedback at its own time (issue 23 item 4), appended so every value reference before keeps its: the age
    # of each joint reading at the step's time (a drive samples its encoder on its own clock); every estimator
    # takes the reading as of t - age. Non-finite: status 1; negative or beyond MEAS_AGE_MAX: status 2.
    from fivebar.controller.estimators import MEAS_AGE_MAX
    for q in ("q11", "q21"):
        v.append(Var(f"{q}_meas_age", F, "input", "discrete",
                     f"age of {q}_meas (and d{q}_meas) at the step's time t: the reading was sampled at t - "
                     f"{q}_meas_age; in [0, {MEAS_AGE_MAX:g}] s (else status 2, non-finite status 1); 0 = sampled at t",
                     "s", 0.0, accept_nonfinite=True))
    # Law 3's own singular band (issue 24), appended after the ages so every value reference before keeps its.
    v += [
        pf("ctrl.joint_eps_sing", "law 3 (joint): its singular band in |kappa|, used for its projection and its "
           "filtered pseudo-inverse instead of ctrl.eps_sing (which the other laws keep; must be < 1)", None,
           min=0.0),
    ]
    # The master's timing, told (issue 24: law 3 in a Jacobi master), appended so every value reference before keeps
    # its: the torque of doStep(t) is first applied at t + ctrl.actuation_delay, so the controller computes it for
    # that time (reference, gains and estimate of t + delay; each reading's age grows by the delay).
    v += [
        pf("ctrl.actuation_delay", "time from the step's inputs to the first application of its torque: 0 in a "
           "Gauss-Seidel master that steps the controller before the plant (this project's engines), one "
           "communication step in a Jacobi master (OMSimulator, libcosim, fmpy.ssp), the transport time on a bench; "
           "the controller computes its torque for t + ctrl.actuation_delay: the reference and gains of that time, "
           "the estimate brought forward by the model, each reading (and camera sample) that much older; needs "
           f"the encoders (est.pose_source 0 or 2 when > 0); in [0, {MEAS_AGE_MAX:g}] s", "s", min=0.0,
           max=MEAS_AGE_MAX),
    ]
    # After exitInitializationMode (controller_start.c, ctrl_model_initial_outputs): x_des, y_des are the reference
    # at the start time (the *_ref inputs when ref.source = 1); the pose, kappa and assembly mode come from the
    # measurement inputs and are compared with that reference; the rest is 0 until the first doStep.
    ref = ("x_ref", "y_ref")
    pose = ("q11_meas", "q21_meas", "x_meas", "y_meas", "x_ref", "y_ref")
    deps = {"x_des": ref, "y_des": ref, "x_est": pose, "y_est": pose, "err": pose, "kappa_est": pose,
            "assembly_mode_est": pose}
    return [replace(x, init_inputs=deps[x.name]) if x.name in deps
            else replace(x, init_from_parameters=False) if x.causality == "output" else x for x in v]


CONTROLLER_DOC = """<h2>Model</h2>
<p>One step (the Python reference <code>controller/python_controller.py</code> is the specification; the FMU
equals it to 1e-9 on logged inputs): check the inputs; the reference (the table <code>ref.file</code>, linear
interpolation on its grid, last row held; or the <code>*_ref</code> inputs); the pose estimate
(<code>est.method</code> 0: the paper's DGM with branch continuity and filtered finite differences; 1: an EKF on
(x, x') driven by the model's forward dynamics with the torque actually commanded; with
<code>est.pose_source</code> = 2, "fused", that EKF also takes the delayed external sensor x_cam, y_cam, cam_valid,
cam_age at the time each sample was taken, seen in the sensor's frame (<code>est.cam_offset_x</code>,
<code>est.cam_offset_y</code>, <code>est.cam_rotation</code>), from a history of 512 steps re-propagated to now
(samples older than <code>est.cam_max_age</code> dropped, counted in cam_dropped), with a Mahalanobis gate
<code>est.cam_gate</code>, an innovation-based estimate of the sensor's noise (<code>est.cam_adapt</code>,
cam_std_est) and the kinematic model's joint-space bias in its state); the outer loop
u = x_d'' + Kd (x_d' - x') + Kp (x_d - x) + Ki int e; the law (<code>ctrl.law</code> 0: eq. 9 with the projection
of w_u into Im(A_r^T) blended over |kappa| &lt; ctrl.eps_sing; 1: eq. 4; 2: w_d = 0 near the singularity; 3: the
joint-space CTC, feedback on the encoders' errors, eq. 9 with its own band ctrl.joint_eps_sing; 4: the time-varying
LQR, eq. 9 at the reference state minus K(t) (x_est - x_d, v_est - v_d), K(t) the gain schedule
<code>&lt;ref.file stem&gt;.lqr.csv</code> beside the trajectory, read at exitInitializationMode and refused with the
reason when its rows, dt or trajectory fingerprint do not match the table or a gain is not finite); each
torque clipped to +-ctrl.tau_max; the estimator's prediction for the next step.</p>
<p>Initialization (first step): working modes <code>init.working_mode1/2</code>, or (0) the pair whose IGM of the
reference pose is nearest the encoders; assembly mode <code>init.assembly_mode</code>, or (0) the DGM branch
nearest the reference pose / sign(kappa(x_meas)). The trajectory's JSON sidecar is not read (decisions come from
the measurements). Start check: an initial pose farther than <code>est.init_tol</code> from the reference pose
(e.g. q_meas = (0, 0) from a master that steps before exchanging any output, as fmpy.ssp.simulate_ssp does) gives
zero torque and status 6, logged once, retried every step.</p>
<p><code>ref.file</code>: empty = resources/default_crossing.csv; a bare name is looked up in resources/ first
(default_crossing_wd.csv ships too), then in the working directory; read once at exitInitializationMode (a missing
or malformed file is an error naming file and line). The table is owned by the instance and not part of the FMU
state; setFMUstate reads the state's table again when the instance holds another one or none.</p>
<p>Status: 0 ok; 1 non-finite measurement; 2 out-of-range measurement; 3 no consistent assembly; 4 estimator
divergence; 5 non-finite torque (zero torque, logged once, latched until reset; that doStep returns Warning, or OK
with <code>ctrl.warn_on_fault</code> = false for importers that stop at any Warning: fmusim and OMSimulator stop,
FMUChecker and FMPy carry on); 6 waiting for a measurement consistent with the reference start (not latched;
doStep returns OK and logs it once as an event: waiting is normal operation).
After exitInitializationMode the outputs hold the reference at the start time (x_des, y_des), the pose of the
current measurement when it is consistent with it, else the reference pose (x_est, y_est), kappa_est there and
assembly_mode_est (init.assembly_mode, or the first step's decision); torque 0, status 0. Measurement and reference inputs accept NaN/Inf
(a run-time fault, never an FMI error that would leave the last torque applied); a malformed sensor sample
(x_cam, y_cam, cam_age non-finite, cam_age &lt; 0, cam_valid not 0 or 1) is rejected by the fused estimator
(cam_rejected, logged), not a fault. Parameter errors, wrong call
order and bad files return Error with one sentence naming function, variable and value. Log categories:
{log_categories}.</p>
<p>Timing (design section 7): doStep(t, H) samples the inputs set before it and computes tau held over [t, t + H);
the outputs after the doStep are those of time t. With the project's Gauss-Seidel master (controller first) tau_k
drives the plant over [t_k, t_k+1); a Jacobi master (libcosim, fmpy.ssp) adds one step of delay. Nothing is
allocated in doStep. Default experiment: start {de[startTime]:g} s, stop {de[stopTime]:g} s, step
{de[stepSize]:g} s.</p>"""


FMUS: dict[str, FmuSpec] = {
    "FiveBarPlant": FmuSpec(
        "FiveBarPlant",
        "Five-bar parallel robot (DexTAR-like): full-coordinate DAE, valid through Type 2 singularities",
        "plant/plant_model.c",
        plant_variables,
        _default_experiment(),
    ),
    "FiveBarController": FmuSpec(
        "FiveBarController",
        "Cartesian computed-torque controller of the five-bar through Type 2 singularities (Six et al. 2016): "
        "pose estimator, control law, trajectory player",
        "controller/controller_step.c",
        controller_variables,
        _default_experiment(),
        extra_sources=("controller/controller_variables.c", "controller/controller_files.c",
                       "controller/controller_init.c", "controller/controller_start.c",
                       "controller/controller_inputs.c", "controller/reference.c", "controller/estimators.c",
                       "controller/estimator_ekf.c", "controller/estimator_fused.c", "controller/laws.c",
                       "controller/lqr.c"),
        extra_headers=("controller/controller_model.h", "controller/reference.h", "controller/estimators.h",
                       "controller/estimators_internal.h", "controller/laws.h", "controller/lqr.h"),
        resources=CONTROLLER_RESOURCES,
        doc_html=CONTROLLER_DOC,
    ),
}

__all__ = ["Var", "FmuSpec", "FMUS", "UNITS", "model_parameters", "plant_variables", "controller_variables"]
