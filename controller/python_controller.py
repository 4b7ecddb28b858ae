"""Python reference of FiveBarController.fmu (design sections 6 and 7): estimator -> Cartesian CTC -> limit.

The C port mirrors ``PythonController.do_step`` line by line. One step, at communication point t with step H
(inputs set before the call are the measurements at t; tau is held over [t, t + H)):

  0. latched fault (status != 0): tau = 0, nothing else is computed (reset with ``reset()``).
  1. check inputs: any non-finite one used by the configuration -> status 1; |q_i| > Q_MAX, |dq_i| > DQ_MAX,
     a joint reading's age q11_meas_age, q21_meas_age outside [0, estimators.MEAS_AGE_MAX], or
     (est.pose_source = 1) a pose out of the legs' reach -> status 2. Fault: tau = 0, status latched, logged.
     (The fused estimator's sensor inputs x_cam, y_cam, cam_valid, cam_age are no fault: a malformed sample
     is rejected, counted in cam_rejected and logged, and the encoders carry on.) Then the encoder offsets
     encoder.offset1/2 are subtracted from q11_meas, q21_meas.
  2. reference: ref.source = 0 -> ReferencePlayer.sample(t) (linear interpolation, last row held);
     ref.source = 1 -> the *_ref inputs.
     With ctrl.actuation_delay = d > 0 (a Jacobi master applies this step's torque from t + H: d = H) steps 2-10
     run at the controller's time tc = t + d: the reference of tc (the *_ref inputs brought forward, x + d v +
     d^2/2 a, v + d a), the LQR's gains of tc, the estimator updated at tc with every joint reading's age and the
     camera sample's (a valid one's) grown by d, law 3's e_q on the readings brought to tc (readings_now). The
     outputs stay of time t: x_des, y_des the reference of t, x_est, y_est the estimate brought back by -d v_est,
     err their distance (kappa_est and criterion are the law's, of tc). d = 0 is exactly the step without it.
  3. first step only: working modes and assembly mode (see "Initialization"), the start check (status 6,
     not latched: retried next step), estimator.initialize; otherwise estimator.update(measurements at t)
     (controller.estimators; its fault codes 2/3/4 latch).
  4. consistent estimated state: qa = IGM(x_est), qa' = J_inv(x_est) v_est (State.from_pose).
  5. outer loop: e = x_d - x_est, u = x_d'' + Kd (x_d' - v_est) + Kp e + Ki xi.
  6. law ctrl.law (controller.laws): w_b = Wb u + wb0, w_u = Wd u + wd0 (wbd_affine, eq. 10 + 12), then
     0 paper (eq. 9 with the blended projection of w_u into Im(A_r^T)), 1 classic (eq. 4, guarded),
     2 multimodel (w_d = 0 in the band). criterion = t_s^T w_u before projection; projecting = s(kappa) > 0.
     3 joint: steps 5-6 with the joint errors instead: q_d, q_d' from the reference (State.from_pose in the
     working modes; out of reach -> status 2), e_q = wrap(q_d - q) on the encoders (offsets removed),
     e_q' = J_inv (x_d' - v_est), mapped by laws.joint_errors at the model state (the reference for
     ctrl.joint_model = 0, the estimate for 1, the default; B singular there -> status 5);
     u = x_d'' + Kd J^+ e_q' + Kp J^+ e_q + Ki xi (xi integrates J^+ e_q); then law 0's torque at the model
     state. err stays |x_d - x_est|, kappa_est the estimate's.
     4 lqr: tau = tau_ff - K(t) (x_est - x_d, v_est - v_d), tau_ff eq. (9) at the reference state
     (qa_d = IGM(x_d)) with u = x_d'', K(t) the gain schedule beside ref.file (controller.lqr, played as the
     table: grid_sample); criterion and projecting those of tau_ff, kappa_est that of the estimate.
  7. non-finite tau -> status 5 (latched, tau = 0).
  8. limit: each component clipped to [-ctrl.tau_max, ctrl.tau_max]; saturated = any clipped.
  9. anti-windup: xi += H (e - s (t_s^T e) t_s) unless saturated (laws.integrate_error).
 10. estimator.predict(tau_sat, H): the prior for t + H from the model and the torque actually applied.
 11. outputs.

Initialization (first do_step): the working modes are ``init.working_mode1/2`` (same names as the plant)
when +-1; 0 (the default) takes the pair, in the order (1,1), (1,-1), (-1,1), (-1,-1), whose IGM of the first
reference pose is nearest q_meas (sum of wrapped angle differences); the trajectory sidecar's
``working_modes`` is only cross-checked (a warning is logged), so the C port needs no JSON. The assembly mode
is ``init.assembly_mode`` when +-1; 0 (default) takes the DGM branch nearest the first reference pose
(pose_source 0, and 2: fused starts from the encoders), or sign(kappa(x_meas)) (pose_source 1). Encoders
cannot tell the assembly mode of a robot at rest (both DGM branches fit q): the default assumes the robot
starts in the plan's mode near the plan's start; set init.assembly_mode otherwise. Every decision is logged. v_est starts at the reference velocity.

Start check (status 6): a master may step the controller before any plant output reached it (FMPy's
``fmpy.ssp.simulate_ssp`` starts every connector at 0.0 and exchanges nothing before the first step), so the
first measurement can be q = (0, 0): valid-looking but wrong. At the initialization step the initial pose
(the DGM branch nearest the reference pose, whatever init.assembly_mode says, or x_meas for
est.pose_source = 1) must lie within ``est.init_tol`` (default 5 mm) of the reference pose x_d(t) of that step.
Otherwise: zero torque, status 6 ("waiting for a measurement consistent with the reference start"), logged once,
NOT latched; nothing is initialized (no estimator, no integral) and the whole initialization (working modes,
assembly mode, check) is retried at the next step. A DGM that fails at that step is status 3 as before.

Status codes: 0 ok; 1 non-finite measurement; 2 out-of-range measurement; 3 no consistent assembly (the DGM
circles miss); 4 estimator divergence (EKF innovation or estimate out of the workspace); 5 non-finite torque;
6 waiting for a measurement consistent with the reference start (see "Start check"; not latched).
Faults 1-5 give zero torque, are logged once and latch until ``reset()``.

Outputs after ``initialize()`` (the FMU's exitInitializationMode), before the first step: x_des, y_des the
reference at the start time; x_est, y_est the pose of the current measurement (the DGM branch nearest the
reference pose, or x_meas) when the inputs are valid and within est.init_tol of it, else the reference pose;
kappa_est there (working modes as the first step decides them); assembly_mode_est init.assembly_mode, or the
first step's decision, or sign(kappa_est); err = |x_des - x_est|; torque, velocities, criterion and status 0.

``ref.file`` empty means the shipped default trajectory (data/default_crossing.csv; in the FMU the copy in its
resources/).

ctrl.law = 4 (lqr) reads the gain schedule ``<ref.file stem>.lqr.csv`` at ``initialize()`` and checks it against
the trajectory (rows, dt, the trajectory's bytes, the robot of the sidecar: controller.lqr.check); a schedule
that does not match, or holds a non-finite gain, raises ControllerError with the reason. It needs ref.source = 0.

Parameter errors (negative gain, unknown law, ...) raise ControllerError at ``initialize()`` naming the
parameter and value, like the FMU's fmi2ExitInitializationMode.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from fivebar.controller import estimators as est
from fivebar.controller import laws, lqr
from fivebar.controller.controller_parameters import ControllerError, check_parameters
from fivebar.controller.reference_player import ReferencePlayer, grid_sample
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import load

Vec = np.ndarray

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_OUT_OF_RANGE = 2
STATUS_NO_ASSEMBLY = 3
STATUS_DIVERGED = 4
STATUS_BAD_TORQUE = 5
STATUS_WAITING = 6  # not a fault: not latched (see "Start check")
STATUS_TEXT = {0: "ok", 1: "non-finite measurement", 2: "out-of-range measurement",
               3: "no consistent assembly (DGM circles miss)", 4: "estimator divergence", 5: "non-finite torque",
               6: "waiting for a measurement consistent with the reference start"}

Q_MAX = 4.0 * math.pi  # rad: an encoder reading beyond two turns is not a five-bar's
DQ_MAX = 1.0e3  # rad/s

DEFAULT_REF_FILE = str(Path(__file__).resolve().parent / "data" / "default_crossing.csv")

INPUTS: tuple[str, ...] = ("q11_meas", "q21_meas", "dq11_meas", "dq21_meas", "x_meas", "y_meas",
                           "x_ref", "y_ref", "vx_ref", "vy_ref", "ax_ref", "ay_ref",
                           "x_cam", "y_cam", "cam_valid", "cam_age",  # the delayed external sensor (fused)
                           "q11_meas_age", "q21_meas_age")  # s: each joint reading's age at t (issue 23)
OUTPUTS: tuple[str, ...] = ("tau1", "tau2", "x_est", "y_est", "vx_est", "vy_est", "x_des", "y_des", "err",
                            "kappa_est", "assembly_mode_est", "criterion", "projecting", "saturated", "status",
                            "cam_used", "cam_rejected", "cam_dropped", "cam_std_est")

# Controller parameters beyond the model (defaults; the data file's [control]/[sensors] override these).
CONTROL_DEFAULTS: dict[str, float | str] = {
    "ctrl.law": 0,  # controller.laws.LAW_NAMES: 0 paper, 1 classic, 2 multimodel, 3 joint, 4 lqr
    "ctrl.joint_model": 1,  # law 3's model state: 0 along the reference, 1 at the estimate (laws.JOINT_MODEL_*)
    "ctrl.Kp": 900.0,  # 1/s^2
    "ctrl.Kd": 60.0,  # 1/s
    "ctrl.Ki": 0.0,  # 1/s^3
    "ctrl.tau_max": 4.0,  # N m
    "ctrl.eps_sing": 0.05,  # singular band half-width in |kappa|
    "ctrl.joint_eps_sing": 0.02,  # law 3's own band (laws.singular_band; docs/joint_space_ctc.md: measured)
    "ctrl.actuation_delay": 0.0,  # s: the torque of step t first acts at t + this (one step in a Jacobi master)
    "est.method": 1,  # 0 the paper's DGM, 1 ours (EKF)
    "est.pose_source": 0,  # 0 encoders, 1 external pose input
    "est.accel_std": 0.2,  # m/s^2, EKF process noise (model error as white acceleration)
    "est.model_std": 0.0,  # rad, EKF: joint-space uncertainty of the kinematic model (calibration; 0 = exact)
    "est.pose_std": 1e-6,  # m, external pose sensor noise (EKF measurement noise)
    "est.cam_std": 2e-5,  # m, the delayed external sensor's noise (fused; the plant's cam.noise_std default)
    "est.cam_gate": 25.0,  # Mahalanobis gate r^T S^-1 r of a sensor sample (fused; chi^2 2 dof: P(> 25) = 4e-6)
    "est.cam_offset_x": 0.0,  # m, the sensor frame's origin in the base frame, as the controller knows it (fused)
    "est.cam_offset_y": 0.0,  # m
    "est.cam_rotation": 0.0,  # rad, the sensor frame's axes from the base frame's
    "est.cam_max_age": 0.25,  # s, oldest sample the history takes (a vision pipeline's 150 ms with margin)
    "est.cam_adapt": 50.0,  # samples: window of the innovation-based noise estimate (0: est.cam_std as told)
    "est.fc": 50.0,  # Hz, cutoff of the finite-difference velocity filter (est.method 0)
    "est.eps": 0.2,  # |kappa| band of the DGM's branch rule (nearest the reference pose; docs/dgm_near_locus.md)
    "est.hysteresis": 0.01,  # |kappa| hysteresis of the logged assembly-mode decision
    "est.init_tol": 5e-3,  # m, start check: initial pose within this of the reference pose (else status 6)
    "encoder.counts_per_rev": 131072.0,  # same name as the plant; 0 = ideal
    "encoder.noise_std": 0.0,  # rad
    "encoder.offset1": 0.0,  # rad, encoder offset of q11 (reading minus true angle, a calibration's): subtracted
    "encoder.offset2": 0.0,  # rad, the same for q21
    "ref.source": 0,  # 0 trajectory table, 1 reference inputs
    "ref.file": DEFAULT_REF_FILE,
    "init.working_mode1": 0,  # +-1, or 0: from the sidecar / the first measurement
    "init.working_mode2": 0,
    "init.assembly_mode": 0,  # +-1, or 0: the DGM branch nearest the first reference pose
}



def _nearest_working_modes(p, x_d, q) -> tuple[int, int] | None:
    """The working-mode pair whose IGM of x_d is nearest the encoder angles q (ties: first listed; any pair
    when q is not finite yet), or None when x_d is out of reach in every pair."""
    best = None
    for cand in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        try:
            qa = kin.igm(p, x_d, cand)
        except kin.KinematicsError:
            continue
        dist = (abs(est.wrap_angle(qa[0] - q[0])) + abs(est.wrap_angle(qa[1] - q[1]))
                if np.all(np.isfinite(q)) else 0.0)
        if best is None or dist < best[0]:
            best = (dist, cand)
    return None if best is None else best[1]

class PythonController:
    """FiveBarController.fmu in Python: ``set`` parameters, ``initialize``, then ``set_inputs``/``do_step``."""

    def __init__(self, params: Mapping[str, float | str] | None = None, parameter_set: str = "dextar_like",
                 log: Callable[[str], None] | None = None):
        pset = load(parameter_set)
        self.parameters: dict[str, float | str] = {**pset.model.to_dict(), **CONTROL_DEFAULTS}
        for k, v in {**pset.sensors, **pset.control}.items():
            if k in self.parameters:
                self.parameters[k] = v
        self.inputs: dict[str, float] = {name: 0.0 for name in INPUTS}
        if params:
            for k, v in params.items():
                self.set(k, v)
        self.log_messages: list[str] = []
        self._log_cb = log
        self.initialized = False
        self._out = {name: 0.0 for name in OUTPUTS}

    # ------------------------------------------------------------------ FMU-like variable access
    def set(self, name: str, value: float | str) -> None:
        """Set a parameter or an input by its FMU name (parameters take effect at ``initialize``)."""
        if name in self.inputs:
            self.inputs[name] = float(value)
        elif name in self.parameters:
            self.parameters[name] = value
        else:
            raise ControllerError(f"set: unknown variable {name}")

    def get(self, name: str) -> float | str:
        if name in self._out:
            return self._out[name]
        if name in self.inputs:
            return self.inputs[name]
        return self.parameters[name]

    def set_inputs(self, **values: float) -> None:
        for k, v in values.items():
            if k not in self.inputs:
                raise ControllerError(f"set_inputs: unknown input {k}")
            self.inputs[k] = float(v)

    def outputs(self) -> dict[str, float]:
        return dict(self._out)

    def log(self, msg: str) -> None:
        self.log_messages.append(msg)
        if self._log_cb:
            self._log_cb(msg)

    # ------------------------------------------------------------------ initialization
    def initialize(self, start_time: float = 0.0) -> None:
        """Validate the parameters and load the reference (fmi2ExitInitializationMode)."""
        self.start_time = float(start_time)
        P = self.parameters
        self.model, num = check_parameters(P)
        self.num = num
        self.law = int(P["ctrl.law"])
        ref_file = str(P["ref.file"]) or DEFAULT_REF_FILE
        self.player = ReferencePlayer(ref_file) if P["ref.source"] == 0 else None
        self.gains = None
        if self.law == laws.LAW_LQR:
            if self.player is None:
                raise ControllerError("ctrl.law = 4 (lqr) needs ref.source = 0: its gain schedule is computed "
                                      "along the trajectory table")
            robot = (self.player.meta.get("robot") or {}).get("name") or self.player.meta.get("params")
            try:
                self.gains = lqr.load_for(ref_file, self.player.n, self.player.dt, robot)
            except lqr.GainScheduleError as exc:
                raise ControllerError(f"ctrl.law = 4 (lqr): {exc}") from None
        self.reset()

    def reset(self) -> None:
        """Back to the state after initialize(): the next do_step re-initializes the estimator."""
        self.status = STATUS_OK
        self.started = False
        self.waiting_logged = False
        self.xi = np.zeros(2)
        self.estimator: est.PoseEstimator | None = None
        self.initialized = True
        self._out = {name: 0.0 for name in OUTPUTS}
        self._out.update(self._initial_outputs())

    def _initial_outputs(self) -> dict[str, float]:
        """The outputs after initialization (module docstring): the first step's decisions, no side effects."""
        P, p, i = self.parameters, self.model, self.inputs
        x_d, _, _ = self._reference(getattr(self, "start_time", 0.0))
        q = np.array([i["q11_meas"] - self.num["encoder.offset1"], i["q21_meas"] - self.num["encoder.offset2"]])
        wm = (int(P["init.working_mode1"]), int(P["init.working_mode2"]))
        if 0 in wm:
            wm = _nearest_working_modes(p, x_d, q) or (1, 1)
        mode = int(P["init.assembly_mode"])
        x0 = None
        if self._check_inputs(0.0)[0] == STATUS_OK:
            if P["est.pose_source"] == 1:
                x0 = np.array([i["x_meas"], i["y_meas"]])
                if mode == 0:
                    try:
                        mode = 1 if est.pose_kappa(p, x0, wm)[1] >= 0 else -1
                    except kin.KinematicsError:
                        pass
            else:
                cands = []
                for m in (1, -1):
                    try:
                        xm = kin.dgm(p, q, m).x
                    except kin.KinematicsError:
                        continue
                    cands.append((float(np.sum((xm - x_d) ** 2)), m, xm))
                if cands:
                    _, m0, x0 = min(cands, key=lambda c: (c[0], c[1]))
                    if mode == 0:
                        mode = m0
            if x0 is not None and math.hypot(x0[0] - x_d[0], x0[1] - x_d[1]) > self.num["est.init_tol"]:
                x0 = None
        if x0 is None:
            x0 = np.array(x_d, dtype=float)
        try:
            kappa = float(est.pose_kappa(p, x0, wm)[1])
        except kin.KinematicsError:
            kappa = 0.0
        if mode == 0:
            mode = 1 if kappa >= 0 else -1
        return {"x_des": float(x_d[0]), "y_des": float(x_d[1]), "x_est": float(x0[0]), "y_est": float(x0[1]),
                "err": float(math.hypot(x0[0] - x_d[0], x0[1] - x_d[1])), "kappa_est": kappa,
                "assembly_mode_est": float(mode)}

    def _reference(self, t: float, lead: float = 0.0) -> tuple[Vec, Vec, Vec]:
        """The reference at t: the table's, or the reference inputs (of t - lead) brought forward by lead."""
        if self.player is not None:
            return self.player.sample(t)
        i = self.inputs
        x, v, a = (np.array([i["x_ref"], i["y_ref"]]), np.array([i["vx_ref"], i["vy_ref"]]),
                   np.array([i["ax_ref"], i["ay_ref"]]))
        if lead == 0.0:
            return x, v, a
        return x + lead * v + (0.5 * lead * lead) * a, v + lead * a, a

    def _start(self, t: float, meas: est.Measurement, x_d: Vec, v_d: Vec) -> est.Estimate:
        P, p = self.parameters, self.model
        wm = (P["init.working_mode1"], P["init.working_mode2"])
        if 0 in wm:
            # The pair whose IGM of the first reference pose is nearest the encoders (ties: first listed).
            # Deliberately not read from the sidecar, so the C port needs no JSON: the sidecar is only
            # cross-checked below.
            best = _nearest_working_modes(p, x_d, meas.q)
            if best is None:  # a fault like any other at run time (the C port cannot raise)
                return est.Estimate(np.zeros(2), np.zeros(2), 0.0, 0, STATUS_OUT_OF_RANGE,
                                    f"reference pose ({x_d[0]:g}, {x_d[1]:g}) is out of reach in every working mode")
            wm, why = best, "IGM of the first reference pose nearest the encoders"
        else:
            why = "from init.working_mode1/2"
        side = self.player.meta.get("working_modes") if self.player is not None else None
        if side and tuple(int(w) for w in side) != tuple(int(w) for w in wm):
            self.log(f"t = {t:.4f} s: warning: working modes {tuple(wm)} differ from the sidecar's {tuple(side)}")
        self.wm = (int(wm[0]), int(wm[1]))
        why_wm = why
        mode = int(P["init.assembly_mode"])
        if mode == 0:
            if P["est.pose_source"] == 1:
                _, k = est.pose_kappa(p, meas.x_ext, self.wm)
                mode, why = (1 if k >= 0 else -1), "sign(kappa) of the external pose"
            else:
                cands = []
                for m in (1, -1):
                    try:
                        cands.append((float(np.sum((kin.dgm(p, meas.q, m).x - x_d) ** 2)), m))
                    except kin.KinematicsError:
                        pass
                mode = min(cands)[1] if cands else 1
                why = "DGM branch nearest the first reference pose"
        else:
            why = "from init.assembly_mode"
        # start check (status 6, not latched): the initial pose must be near the reference pose
        x0 = None
        if P["est.pose_source"] == 1:
            x0 = np.array(meas.x_ext, dtype=float)
        else:
            best_d = math.inf
            for m in (1, -1):  # the DGM branch nearest the reference pose, whatever init.assembly_mode says
                try:
                    xm = kin.dgm(p, meas.q, m).x
                except kin.KinematicsError:
                    continue  # no branch at all: the estimator's initialize reports status 3
                dm = float(np.sum((xm - x_d) ** 2))
                if dm < best_d:
                    best_d, x0 = dm, xm
        if x0 is not None:
            dist = math.hypot(x0[0] - x_d[0], x0[1] - x_d[1])
            if dist > self.num["est.init_tol"]:
                return est.Estimate(x0, np.zeros(2), 0.0, mode, STATUS_WAITING,
                                    f"initial pose ({x0[0]:g}, {x0[1]:g}) is {dist:g} m from the reference pose "
                                    f"({x_d[0]:g}, {x_d[1]:g}) (est.init_tol = {self.num['est.init_tol']:g} m)")
        self.log(f"t = {t:.4f} s: working modes {self.wm} ({why_wm})")
        self.log(f"t = {t:.4f} s: initial assembly mode {mode:+d} ({why})")
        n = self.num
        self.estimator = est.make_estimator(int(P["est.method"]), int(P["est.pose_source"]), p, self.wm, n,
                                            log=self.log)
        self.log(f"t = {t:.4f} s: estimator {self.estimator.name}, law {laws.LAW_NAMES[self.law]}")
        self.started = True
        return self.estimator.initialize(t, meas, v_d, mode)

    # ------------------------------------------------------------------ the step
    def _fault(self, t: float, code: int, msg: str) -> int:
        if self.status == STATUS_OK:
            self.log(f"t = {t:.4f} s: status {code} ({STATUS_TEXT[code]}): {msg}; torque set to zero")
        self.status = code
        self._out.update(tau1=0.0, tau2=0.0, status=float(code), saturated=0.0, projecting=0.0)
        return code

    def _wait(self, t: float, msg: str) -> int:
        # status 6: zero torque, logged once, not latched (the initialization is retried next step)
        if not self.waiting_logged:
            self.log(f"t = {t:.4f} s: status 6 ({STATUS_TEXT[6]}): {msg}; torque set to zero, retrying each step")
            self.waiting_logged = True
        self._out.update(tau1=0.0, tau2=0.0, status=float(STATUS_WAITING), saturated=0.0, projecting=0.0)
        return STATUS_WAITING

    def _check_inputs(self, t: float) -> tuple[int, str]:
        i = self.inputs
        names = ["q11_meas", "q21_meas", "dq11_meas", "dq21_meas"]
        if self.parameters["est.pose_source"] == 1:
            names += ["x_meas", "y_meas"]
        if self.parameters["ref.source"] == 1:
            names += ["x_ref", "y_ref", "vx_ref", "vy_ref", "ax_ref", "ay_ref"]
        for k in names + ["q11_meas_age", "q21_meas_age"]:
            if not math.isfinite(i[k]):
                return STATUS_NONFINITE, f"input {k} = {i[k]}"
        for k in ("q11_meas", "q21_meas"):
            if abs(i[k]) > Q_MAX:
                return STATUS_OUT_OF_RANGE, f"input {k} = {i[k]:g} rad beyond +-{Q_MAX:g}"
        for k in ("dq11_meas", "dq21_meas"):
            if abs(i[k]) > DQ_MAX:
                return STATUS_OUT_OF_RANGE, f"input {k} = {i[k]:g} rad/s beyond +-{DQ_MAX:g}"
        for k in ("q11_meas_age", "q21_meas_age"):
            if not 0.0 <= i[k] <= est.MEAS_AGE_MAX:
                return STATUS_OUT_OF_RANGE, (f"input {k} = {i[k]:g} s: a joint reading's age must be in [0, "
                                             f"{est.MEAS_AGE_MAX:g}] s (the oldest the estimators take)")
        if self.parameters["est.pose_source"] == 1:
            x = np.array([i["x_meas"], i["y_meas"]])
            for j, (a, leg) in enumerate(zip(kin.base_points(self.model), self.model.legs)):
                rho = float(np.hypot(*(x - a)))
                if not abs(leg.lp - leg.ld) <= rho <= leg.lp + leg.ld:
                    return STATUS_OUT_OF_RANGE, (f"external pose (x_meas, y_meas) = ({x[0]:g}, {x[1]:g}) out of reach "
                                                 f"of leg {j + 1}")
        return STATUS_OK, ""

    def do_step(self, t: float, H: float) -> int:
        """One communication step: tau_k from the measurements at t, held over [t, t + H). Returns status."""
        if not self.initialized:
            raise ControllerError("do_step before initialize()")
        if self.status != STATUS_OK:
            return self._fault(t, self.status, "")
        code, msg = self._check_inputs(t)
        if code:
            return self._fault(t, code, msg)
        i = self.inputs
        # The controller's time tc: its torque first acts at t + ctrl.actuation_delay (one step in a Jacobi master),
        # so the reference, the gains and the estimate are those of tc, and every reading is d older at tc.
        d = self.num["ctrl.actuation_delay"]
        tc = t + d
        cam_age = i["cam_age"]
        if math.isfinite(cam_age) and cam_age >= 0.0:  # a malformed sample stays as it came, for its rejection
            cam_age = cam_age + d
        # the encoder offsets the controller knows (a calibration's) come off the readings before anything else
        q = np.array([i["q11_meas"] - self.num["encoder.offset1"], i["q21_meas"] - self.num["encoder.offset2"]])
        x_d, v_d, a_d = self._reference(tc, d)
        meas = est.Measurement(q, np.array([i["dq11_meas"], i["dq21_meas"]]),
                               np.array([i["x_meas"], i["y_meas"]]), np.array([i["x_cam"], i["y_cam"]]),
                               int(i["cam_valid"]) if math.isfinite(i["cam_valid"]) else -1, cam_age, x_d,
                               np.array([i["q11_meas_age"] + d, i["q21_meas_age"] + d]))
        e_hat = self._start(tc, meas, x_d, v_d) if not self.started else self.estimator.update(tc, meas)
        if e_hat.status == STATUS_WAITING:
            return self._wait(t, e_hat.message)
        if e_hat.status:
            return self._fault(t, e_hat.status, e_hat.message)
        n, p = self.num, self.model
        try:
            s = dyn.State.from_pose(p, e_hat.x, e_hat.v, self.wm)
        except kin.KinematicsError as exc:
            return self._fault(t, STATUS_DIVERGED, f"estimate out of the workspace: {exc}")
        kappa_est = None
        band = laws.singular_band(self.law, n["ctrl.eps_sing"], n["ctrl.joint_eps_sing"])
        if self.law == laws.LAW_JOINT:
            try:
                ref = dyn.State.from_pose(p, x_d, v_d, self.wm)
            except (kin.KinematicsError, np.linalg.LinAlgError) as exc:  # unreachable, or on Type 1 (B singular)
                return self._fault(t, STATUS_OUT_OF_RANGE, f"reference pose out of reach: {exc}")
            model = ref if self.parameters["ctrl.joint_model"] == laws.JOINT_MODEL_REFERENCE else s
            try:
                # the encoders' errors of tc: each reading brought there as the estimators bring it
                e_x, de_x = laws.joint_errors(p, ref, est.readings_now(meas.q, meas.q_age, meas.dq), e_hat.v, model,
                                              band)
            except np.linalg.LinAlgError:
                return self._fault(t, STATUS_BAD_TORQUE, f"B is singular at the model state ({model.x[0]:g}, "
                                                         f"{model.x[1]:g}) (Type 1)")
            # the Cartesian outer loop on the mapped errors: u = x_d'' + Kd J^+ e_q' + Kp J^+ e_q + Ki xi
            u, e, _ = laws.auxiliary_control(e_x, de_x, a_d, np.zeros(2), np.zeros(2), self.xi, n["ctrl.Kp"],
                                             n["ctrl.Kd"], n["ctrl.Ki"])
            if model is not s:  # kappa_est stays the estimate's
                kappa_est = float(kin.kappa(p, s.qa, s.x))
        else:
            model = s
            u, e, _ = laws.auxiliary_control(x_d, v_d, a_d, e_hat.x, e_hat.v, self.xi, n["ctrl.Kp"], n["ctrl.Kd"],
                                             n["ctrl.Ki"])
        if self.law == laws.LAW_LQR:
            try:
                s_ref = dyn.State.from_pose(p, x_d, v_d, self.wm)
            except kin.KinematicsError as exc:
                return self._fault(t, STATUS_OUT_OF_RANGE, f"reference out of the model's reach: {exc}")
            K = grid_sample(self.gains.rows, 0.0, self.player.dt, tc)
            Ar = kin.A_r(p, s.qa, s.x)  # kappa of the estimate, closed form as laws.computed_torque's
            kappa = (Ar[0, 0] * Ar[1, 1] - Ar[0, 1] * Ar[1, 0]) / (p.leg1.ld * p.leg2.ld)
            res = laws.lqr_torque(p, s_ref, a_d, e_hat.x, e_hat.v, K, kappa, band)
        else:
            res = laws.computed_torque(p, self.law, model, u, band)
        if not (math.isfinite(res.tau[0]) and math.isfinite(res.tau[1])):
            return self._fault(t, STATUS_BAD_TORQUE, f"tau = ({res.tau[0]}, {res.tau[1]})")
        tau, sat = laws.saturate(res.tau, n["ctrl.tau_max"])
        self.xi = laws.integrate_error(self.xi, e, res, H, sat)
        self.estimator.predict(tau, H)
        self.tau_raw = res.tau
        # the outputs are of time t (a tool plots them against the plant's): the reference of t, the estimate
        # brought back from tc along its velocity (kappa_est, criterion: those of the law's state, tc)
        x_o = e_hat.x
        if d != 0.0:
            x_d, _, _ = self._reference(t)
            x_o = e_hat.x - d * e_hat.v
        self._out = {
            "tau1": float(tau[0]), "tau2": float(tau[1]),
            "x_est": float(x_o[0]), "y_est": float(x_o[1]),
            "vx_est": float(e_hat.v[0]), "vy_est": float(e_hat.v[1]),
            "x_des": float(x_d[0]), "y_des": float(x_d[1]),
            "err": float(math.hypot(x_d[0] - x_o[0], x_d[1] - x_o[1])),
            "kappa_est": float(res.kappa) if kappa_est is None else kappa_est,
            "assembly_mode_est": float(e_hat.assembly_mode),
            "criterion": float(res.criterion), "projecting": float(res.weight > 0.0),
            "saturated": float(sat), "status": float(STATUS_OK),
            "cam_used": float(getattr(self.estimator, "cam_used", 0)),
            "cam_rejected": float(getattr(self.estimator, "cam_rejected", 0)),
            "cam_dropped": float(getattr(self.estimator, "cam_dropped", 0)),
            "cam_std_est": math.sqrt(self.estimator.cam_variance()) if hasattr(self.estimator, "cam_variance") else 0.0,
        }
        return STATUS_OK


__all__ = ["PythonController", "ControllerError", "replay", "INPUTS", "OUTPUTS", "CONTROL_DEFAULTS", "STATUS_TEXT",
           "STATUS_OK", "STATUS_NONFINITE", "STATUS_OUT_OF_RANGE", "STATUS_NO_ASSEMBLY", "STATUS_DIVERGED",
           "STATUS_BAD_TORQUE", "STATUS_WAITING"]


def replay(params: Mapping[str, float | str], t: Vec, inputs: Mapping[str, Vec], H: float) -> dict[str, Vec]:
    """Feed logged inputs (arrays keyed by input name, sampled at t) to a fresh controller; outputs per sample.

    This is the comparison harness for the C port: the FMU fed the same log must give the same outputs.
    """
    c = PythonController(params)
    c.initialize(float(t[0]) if len(t) else 0.0)
    out = {name: np.zeros(len(t)) for name in OUTPUTS}
    for k, tk in enumerate(t):
        c.set_inputs(**{name: float(inputs[name][k]) for name in inputs})
        c.do_step(float(tk), H)
        for name, v in c.outputs().items():
            out[name][k] = v
    return out
