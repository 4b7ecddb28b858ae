"""The controller's parameter checks (PythonController.initialize; the FMU's are build_scripts/variables.py's
ranges, checked at set time, and controller_init.c's, at exitInitializationMode): every error names the parameter
and its value."""

from __future__ import annotations

import math

from fivebar.controller import estimators as est
from fivebar.controller import laws
from fivebar.plant.params import MODEL_KEYS, FiveBarParams, ParameterError

# the integer parameters (stored as int once checked)
INT_PARAMS = ("ctrl.law", "ctrl.joint_model", "est.method", "est.pose_source", "ref.source", "init.working_mode1",
              "init.working_mode2", "init.assembly_mode")


class ControllerError(ValueError):
    """A controller parameter that makes no sense; the message names it and its value."""


def check_parameters(P: dict) -> tuple[FiveBarParams, dict[str, float]]:
    """The controller's model and its numeric parameters (ref.file aside), each checked; P's integer parameters
    are stored as int. Raises ControllerError naming the first parameter refused."""
    for k, v in P.items():
        if k == "ref.file":
            continue
        try:
            float(v)
        except (TypeError, ValueError):
            raise ControllerError(f"{k} = {v!r} is not a number") from None
    try:
        model = FiveBarParams.from_dict({k: float(P[k]) for k in MODEL_KEYS}, "controller")
    except ParameterError as exc:
        raise ControllerError(str(exc)) from None
    for k in INT_PARAMS:
        v = float(P[k])
        if v != int(v):
            raise ControllerError(f"{k} = {v:g} must be an integer")
        P[k] = int(v)
    num = {k: float(v) for k, v in P.items() if k != "ref.file"}
    for k, v in num.items():
        if not math.isfinite(v):
            raise ControllerError(f"{k} = {v} must be finite")
    for k in ("ctrl.Kp", "ctrl.Kd", "ctrl.Ki", "est.accel_std", "est.model_std", "est.pose_std", "est.cam_std", "est.fc",
              "est.eps", "est.hysteresis", "encoder.counts_per_rev", "encoder.noise_std", "ctrl.eps_sing",
              "ctrl.joint_eps_sing"):
        if num[k] < 0:
            raise ControllerError(f"{k} = {num[k]:g} must be >= 0")
    if not num["est.init_tol"] > 0:
        raise ControllerError(f"est.init_tol = {num['est.init_tol']:g} must be > 0")
    for k in ("encoder.offset1", "encoder.offset2"):
        if not -0.1 <= num[k] <= 0.1:
            raise ControllerError(f"{k} = {num[k]:g} must be within +-0.1 rad")
    if not num["est.cam_gate"] > 0:
        raise ControllerError(f"est.cam_gate = {num['est.cam_gate']:g} must be > 0")
    if not 0 < num["est.cam_max_age"] <= est.CAM_MAX_AGE_LIMIT:
        raise ControllerError(f"est.cam_max_age = {num['est.cam_max_age']:g} s must be > 0 and <= "
                              f"{est.CAM_MAX_AGE_LIMIT:g} s (what the history holds at 1 kHz)")
    if not abs(num["est.cam_rotation"]) <= math.pi:
        raise ControllerError(f"est.cam_rotation = {num['est.cam_rotation']:g} must be within +-pi")
    for k in ("est.cam_offset_x", "est.cam_offset_y"):
        if not abs(num[k]) <= 1.0:
            raise ControllerError(f"{k} = {num[k]:g} must be within +-1 m")
    if num["est.cam_adapt"] < 0:
        raise ControllerError(f"est.cam_adapt = {num['est.cam_adapt']:g} must be >= 0")
    if 0 < num["est.cam_adapt"] < 1:
        raise ControllerError(f"est.cam_adapt = {num['est.cam_adapt']:g} must be 0 (off) or >= 1 (samples)")
    if not 0.0 <= num["ctrl.actuation_delay"] <= est.MEAS_AGE_MAX:
        raise ControllerError(f"ctrl.actuation_delay = {num['ctrl.actuation_delay']:g} s must be in [0, "
                              f"{est.MEAS_AGE_MAX:g}] s")
    if num["ctrl.actuation_delay"] > 0 and int(P["est.pose_source"]) == 1:
        raise ControllerError("ctrl.actuation_delay > 0 needs the encoders (est.pose_source 0 or 2): the external "
                              "pose input has no age to bring forward")
    if not num["ctrl.tau_max"] > 0:
        raise ControllerError(f"ctrl.tau_max = {num['ctrl.tau_max']:g} must be > 0")
    for k in ("ctrl.eps_sing", "ctrl.joint_eps_sing"):
        if not num[k] < 1:
            raise ControllerError(f"{k} = {num[k]:g} must be < 1 (a band in |kappa|)")
    if P["ctrl.law"] not in laws.LAW_NAMES:
        raise ControllerError(f"ctrl.law = {P['ctrl.law']} must be one of {laws.describe()}")
    checks = (("ctrl.joint_model", (laws.JOINT_MODEL_REFERENCE, laws.JOINT_MODEL_ESTIMATE)),
              ("est.method", (0, 1)), ("est.pose_source", (0, 1, 2)), ("ref.source", (0, 1)),
              ("init.working_mode1", (-1, 0, 1)), ("init.working_mode2", (-1, 0, 1)),
              ("init.assembly_mode", (-1, 0, 1)))
    for k, allowed in checks:
        if P[k] not in allowed:
            raise ControllerError(f"{k} = {P[k]} must be one of {', '.join(map(str, allowed))}")
    if P["est.pose_source"] == 2 and P["est.method"] != 1:
        raise ControllerError(f"est.pose_source = 2 (fused) needs est.method = 1 (the EKF), not {P['est.method']}")
    return model, num
