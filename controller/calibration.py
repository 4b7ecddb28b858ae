"""Kinematic calibration (``fivebar calibrate``): the robot's base distance, link lengths and encoder offsets,
and the external pose sensor's registration (its frame in the base frame) and the error of the age it reports,
identified from a recorded excitation run, the joint readings beside the sensor's samples.

The model (design section 3): A11 = (-d/2, 0), A21 = (d/2, 0), elbow A_i2 = A_i1 + lp_i u(q_i1 - o_i), and
the loop closure |A13 - A_i2| = ld_i, where q_i1 is the encoder reading and o_i its offset (reading minus true
angle). Every sensor sample z is A13 in the sensor's frame (origin c, axes turned by phi: the plant's
cam.offset_x/y, cam.rotation), x = R(phi) z + c in the base frame, taken at the instant the sensor reports
(t - cam_age) plus its age error delta (the plant's cam.age_bias): the encoder readings there are
q + delta q' (q, q' interpolated at the reported instant; first order: delta q'' / 2 is ~1e-5 rad for 2 ms).
The residuals

    r_i(theta) = |R(phi) z + c - A_i2(q + delta q', theta)| - ld_i,   i = 1, 2,
    theta = (d, l1p, l1d, l2p, l2d, o1, o2, c_x, c_y, phi, delta),

need no branch choice (no DGM). scipy.optimize.least_squares minimises sum r^2; the standard errors are
sqrt(diag((J^T J)^-1) s^2), s^2 = sum r^2 / (m - 11) at the solution. All eleven are identifiable from one
excitation: the base joints A11, A21 on the x axis fix the base frame (no rigid motion of the sensor's frame
leaves every residual unchanged), the joints' sweep separates lp_i from o_i, and the speed's changes over the
loops separate delta from the geometry (at rest delta has no effect). The timestamp jitter is noise to the fit.

The excitation (``excitation``) loops round a closed path through both arms of the assembly mode's region, at
rest at both ends, kept away from Type 2 (|kappa| >= KAPPA_MIN) and Type 1 singularities so that every sample is
well conditioned and the joints sweep a wide range (which separates lp_i from o_i, and the lengths from the
camera's rigid motion).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, NamedTuple

import numpy as np

from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams, load

LENGTHS = ("base.d", "leg1.lp", "leg1.ld", "leg2.lp", "leg2.ld")
OFFSETS = ("encoder.offset1", "encoder.offset2")  # rad: reading minus true angle
# the sensor's registration under the controller's names; the plant's are CAMERA_PLANT
CAMERA = ("est.cam_offset_x", "est.cam_offset_y", "est.cam_rotation")
CAMERA_PLANT = dict(zip(CAMERA, ("cam.offset_x", "cam.offset_y", "cam.rotation")))
UNKNOWNS = LENGTHS + OFFSETS + CAMERA  # what the calibrated parameter file gives the controller
# identified too (so it biases nothing else) and reported, not given to the controller (no such parameter)
AGE_BIAS = "cam.age_bias"
FITTED = UNKNOWNS + (AGE_BIAS,)
KAPPA_MIN = 0.3  # the excitation keeps |kappa| above this (away from Type 2)
TYPE1_MIN = 0.2  # and |sin(p_i - q_i1)| above this (away from Type 1)
# The calibration run samples the sensor at 1 kHz (a laser tracker's rate; latency and noise at the defaults,
# 5 ms and 0.02 mm).
CAM_SETTINGS = {"cam.enabled": 1, "cam.rate": 1000.0}
# The excitation: a closed path through WAYPOINTS (a periodic cubic spline, dextar_like's workspace), 8 loops in
# 48 s. Where the path goes decides what the fit can tell apart: the cap of the workspace above the Type 2 locus
# alone (the Lissajous loops about (0, 0.125) of issue 23: x within +-0.05 m, y 0.10-0.15 m) leaves the camera's
# rigid motion nearly confounded with base.d and the distal lengths (their standard errors 6-8.5 um at 0.02 mm of
# noise, 1 kHz, 48 s); down both arms of the assembly mode's region beside the locus (x ~ +-0.1 m, y down to
# 0.026 m) the joints sweep 2-3 times wider and the same noise gives 1.0-1.6 um (the Fisher information of the
# residuals at the nominal robot, tests/test_calibration.py). Slow (0.11 m/s mean), so that a vision pipeline's
# timestamp jitter (1 ms at 0.1 m/s is 0.1 mm) costs little; the speed's changes identify the age error.
WAYPOINTS = ((0.0, 0.15), (-0.045, 0.135), (-0.072, 0.11), (-0.09, 0.08), (-0.1, 0.05), (-0.105, 0.026),
             (-0.09, 0.035), (-0.078, 0.07), (-0.06, 0.097), (-0.03, 0.11), (0.0, 0.113), (0.03, 0.11),
             (0.06, 0.097), (0.078, 0.07), (0.09, 0.035), (0.105, 0.026), (0.1, 0.05), (0.09, 0.08), (0.072, 0.11),
             (0.045, 0.135))  # m, the first is the start
EXCITATION_DURATION = 48.0  # s
EXCITATION_LOOPS = 8


@dataclass(frozen=True)
class Calibration:
    values: dict[str, float]  # FITTED -> identified value (m, rad, s)
    std_errors: dict[str, float]
    nominal: dict[str, float]  # the starting point (the model the controller had)
    residual_rms: float  # m
    samples: int
    sensor_noise: float = 0.0  # m: the sensor's noise std the weighted fit found (sigma_z)
    jitter: float = 0.0  # s: its timestamp jitter std (sigma_t)

    def controller_parameters(self) -> dict[str, float]:
        """The identified lengths, encoder offsets and sensor registration under the controller FMU's names."""
        return {k: self.values[k] for k in UNKNOWNS}

    def as_dict(self) -> dict:
        return {"controller": self.controller_parameters(),
                "identified": {k: {"value": self.values[k], "std_error": self.std_errors[k],
                                   "nominal": self.nominal[k]} for k in FITTED},
                "residual_rms_m": self.residual_rms, "samples": self.samples,
                "sensor_noise_std_m": self.sensor_noise, "timestamp_jitter_std_s": self.jitter}


# ---------------------------------------------------------------------------------------------- excitation

def excitation(path: str | Path, set_name: str = "dextar_like",
               waypoints: tuple[tuple[float, float], ...] = WAYPOINTS, working_modes: tuple[int, int] = (-1, 1),
               loops: int = EXCITATION_LOOPS, duration: float = EXCITATION_DURATION,
               dt: float = 5e-4) -> tuple[Path, Path]:
    """Write the excitation trajectory (CSV + sidecar): `loops` times round the closed path through `waypoints`,
    from the first, at rest at both ends.

    The path is the periodic cubic spline through the waypoints (parametrised by chord length u, period L), the
    time law u(t) = L loops s(t / T), s the quintic 0 -> 1 with zero rate and acceleration at both ends. Raises
    ValueError if a pose comes within KAPPA_MIN of Type 2 or TYPE1_MIN of Type 1, or is out of reach.
    """
    from scipy.interpolate import CubicSpline

    from fivebar.controller import trajectory as trj
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2 or w.shape[1] != 2 or len(w) < 3 or not np.all(np.isfinite(w)):
        raise ValueError("excitation: waypoints must be at least 3 finite (x, y) poses")
    closed = np.vstack((w, w[:1]))
    knots = np.r_[0.0, np.cumsum(np.hypot(*np.diff(closed, axis=0).T))]
    if np.any(np.diff(knots) <= 0):
        raise ValueError("excitation: two consecutive waypoints coincide")
    spline = CubicSpline(knots, closed, bc_type="periodic")
    period = knots[-1]
    p = load(set_name).model
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    tau = t / duration
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    ds = (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4) / duration
    dds = (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / duration ** 2
    k = period * loops
    u, du, ddu = np.mod(k * s, period), k * ds, k * dds
    u[-1] = 0.0  # the path ends where it starts (k s(1) is a whole number of periods)
    d1 = spline(u, 1)
    x = spline(u)
    v = d1 * du[:, None]
    acc = spline(u, 2) * (du ** 2)[:, None] + d1 * ddu[:, None]
    kap = []
    for xi in x[::10]:
        qa = kin.igm(p, xi, working_modes)  # raises when out of reach
        kap.append(kin.kappa(p, qa, xi))
        t1 = min(abs(m) for m in kin.leg_type1_measures(p, qa, xi))
        if abs(kap[-1]) < KAPPA_MIN or t1 < TYPE1_MIN:
            raise ValueError(f"excitation: pose ({xi[0]:.4f}, {xi[1]:.4f}) has kappa = {kap[-1]:.3f}, "
                             f"min |sin(p_i - q_i1)| = {t1:.3f} (need |kappa| >= {KAPPA_MIN}, >= {TYPE1_MIN})")
    start = w[0]
    path = Path(path).with_suffix(".csv")
    path.parent.mkdir(parents=True, exist_ok=True)
    trj.write_csv(path, t, x, v, acc)
    mode = 1 if kap[0] > 0 else -1
    meta = {"format": trj.FORMAT, "version": trj.VERSION, "csv": path.name, "columns": list(trj.COLUMNS),
            "units": trj.UNITS, "params": load(set_name).model.name,
            "robot": trj.robot_meta(set_name), "working_modes": list(working_modes), "criterion": "none",
            "duration": float(t[-1]), "dt": dt, "rows": len(t), "start": [float(v) for v in start],
            "goal": [float(v) for v in start], "return_trip": True, "initial_assembly_mode": mode,
            "final_assembly_mode": mode, "crossings": [], "purpose": "calibration excitation (fivebar calibrate)"}
    side = trj.sidecar_path(path)
    side.write_text(json.dumps(meta, indent=2) + "\n")
    return path, side


# ---------------------------------------------------------------------------------------------- samples

class Samples(NamedTuple):
    q: np.ndarray  # (m, 2) encoder readings at each sample's reported instant [rad]
    z: np.ndarray  # (m, 2) the sensor's samples, in its frame [m]
    dq: np.ndarray  # (m, 2) the readings' rate there [rad/s] (the age error's effect, delta q' + delta^2 q'' / 2)
    ddq: np.ndarray  # (m, 2) their second derivative there [rad/s^2]


def samples(time: np.ndarray, q: np.ndarray, z: np.ndarray, valid: np.ndarray, age: np.ndarray) -> Samples:
    """(q at each sensor sample's instant, the sample, q', q'') from a run's series: one per delivered sample.

    time (N,), q (N, 2) encoder readings at the communication points; z (N, 2), valid (N,), age (N,) the
    sensor's outputs. The readings at the sample instant t - age are interpolated linearly between the
    communication points (exact when the sample falls on one, as at 200 Hz with a 1 ms step); their rate and its
    rate are central differences of the readings, interpolated the same way (the second over 2 ms: half a count
    of encoder noise is ~15 rad/s^2 in it, 2e-5 rad at delta = 1.5 ms, random; the term it carries is not: at the
    excitation's 6 m/s^2, delta^2 q'' / 2 is ~7e-5 rad, 6 um at the tip, which the first order left as a bias of
    base.d of 5 of its standard errors).
    """
    time, q, z = np.asarray(time, float), np.asarray(q, float), np.asarray(z, float)
    ok = np.asarray(valid) > 0.5
    ts = (time - np.asarray(age, float))[ok]
    zs = z[ok]
    keep = np.r_[True, np.abs(np.diff(ts)) > 1e-12]  # one row per sample (it is held until the next)
    ts, zs = ts[keep], zs[keep]
    inside = (ts >= time[0]) & (ts <= time[-1])
    ts, zs = ts[inside], zs[inside]
    qs = np.column_stack([np.interp(ts, time, q[:, i]) for i in (0, 1)])
    dq = np.gradient(q, time, axis=0) if len(time) > 1 else np.zeros_like(q)
    ddq = np.gradient(dq, time, axis=0) if len(time) > 1 else np.zeros_like(q)
    dqs = np.column_stack([np.interp(ts, time, dq[:, i]) for i in (0, 1)])
    ddqs = np.column_stack([np.interp(ts, time, ddq[:, i]) for i in (0, 1)])
    return Samples(qs, zs, dqs, ddqs)


MAX_START_WAIT = 0.5  # [s] a controller waiting longer for a consistent start did not run the excitation


def check_tracked(time, status) -> None:
    """Raise ValueError when the excitation was not run as planned: the controller faulted (status 1-5), or it
    waited (status 6) more than MAX_START_WAIT for a measurement consistent with the excitation's start. A robot
    that did not move along the path holds too little information, and the fit would say so only as a failure to
    converge or as wrong lengths."""
    status, time = np.asarray(status), np.asarray(time)
    fault = (status >= 1) & (status <= 5)
    if fault.any():
        k = int(np.argmax(fault))
        raise ValueError(f"the excitation run faulted: controller status {int(status[k])} from t = {time[k]:.3f} s "
                         f"({int(fault.sum())} of {len(status)} steps); nothing to identify from")
    wait = status == 6
    if wait.any() and float(time[wait].max() - time[0]) > MAX_START_WAIT:
        raise ValueError(f"the excitation run waited {float(time[wait].max() - time[0]):.3f} s for a measurement "
                         "consistent with its start: the robot was not placed at the excitation's start")


def samples_from_result(result) -> Samples:
    """The (q, z, q') samples of an ssp.master.RunResult (or a mapping with the same 'plant.*' series)."""
    s = result.signals if hasattr(result, "signals") else result
    time = result.time if hasattr(result, "time") else s["time"]
    missing = [n for n in ("plant.q11", "plant.q21", "plant.x_cam", "plant.y_cam", "plant.cam_valid",
                           "plant.cam_age") if n not in s]
    if missing:
        raise KeyError(f"the run has no {', '.join(missing)}: record it with the plant's external sensor on "
                       "(cam.enabled = 1)")
    if "controller.status" in s:
        check_tracked(time, s["controller.status"])
    return samples(time, np.column_stack((s["plant.q11"], s["plant.q21"])),
                   np.column_stack((s["plant.x_cam"], s["plant.y_cam"])), s["plant.cam_valid"], s["plant.cam_age"])


# ---------------------------------------------------------------------------------------------- identification

def _in_base_frame_at_true_instant(registration, q, z, dq, ddq):
    """(z', q'): the samples in the base frame, z' = R(phi) z + (cx, cy), and the readings at the sensor's true
    instant, q' = q + delta q' + delta^2 q'' / 2 (q unchanged without rates; first order without ddq)."""
    cx, cy, phi, delta = registration
    c, s = math.cos(phi), math.sin(phi)
    z = np.column_stack((c * z[:, 0] - s * z[:, 1] + cx, s * z[:, 0] + c * z[:, 1] + cy))
    if dq is not None:
        q = q + delta * dq + (0.5 * delta * delta * ddq if ddq is not None else 0.0)
    return z, q


def residuals(theta: np.ndarray, q: np.ndarray, z: np.ndarray, dq: np.ndarray | None = None,
              ddq: np.ndarray | None = None) -> np.ndarray:
    """Loop-closure residuals |x - A_i2| - ld_i of every sample, legs stacked: (2 m,) [m]; theta = FITTED (the
    first 7 alone: the sensor in the base frame, its age exact); the readings taken at the true instant,
    q + delta q' + delta^2 q'' / 2 (without ddq, first order)."""
    d, l1p, l1d, l2p, l2d, o1, o2 = theta[:7]
    if len(theta) > 7:
        z, q = _in_base_frame_at_true_instant(theta[7:], q, z, dq, ddq)
    e1 = np.column_stack((-0.5 * d + l1p * np.cos(q[:, 0] - o1), l1p * np.sin(q[:, 0] - o1)))
    e2 = np.column_stack((0.5 * d + l2p * np.cos(q[:, 1] - o2), l2p * np.sin(q[:, 1] - o2)))
    return np.concatenate((np.hypot(*(z - e1).T) - l1d, np.hypot(*(z - e2).T) - l2d))


def jacobian(theta: np.ndarray, q: np.ndarray, z: np.ndarray, dq: np.ndarray | None = None,
             ddq: np.ndarray | None = None) -> np.ndarray:
    """d residuals / d theta, (2 m, len(FITTED)), theta all of FITTED: in closed form, because a finite-difference
    Jacobian of ~10^5 residuals in 11 unknowns was most of a calibration's time (each residual is a distance
    |z' - e_i| - ld_i, so its gradient is the unit vector u_i = (z' - e_i) / |z' - e_i| against each point's
    derivative)."""
    d, l1p, l1d, l2p, l2d, o1, o2, cx, cy, phi, delta = theta
    c, s = math.cos(phi), math.sin(phi)
    dz_dphi = np.column_stack((-s * z[:, 0] - c * z[:, 1], c * z[:, 0] - s * z[:, 1]))
    rate = np.zeros_like(q) if dq is None else dq + (delta * ddq if ddq is not None else 0.0)  # d q' / d delta
    zc, q = _in_base_frame_at_true_instant(theta[7:], q, z, dq, ddq)
    m = len(q)
    J = np.zeros((2 * m, len(FITTED)))
    legs = ((-0.5, l1p, o1, 1, 2, 5), (0.5, l2p, o2, 3, 4, 6))
    for i, (side, lp, off, ilp, ild, ioff) in enumerate(legs):
        a = q[:, i] - off
        ca, sa = np.cos(a), np.sin(a)
        e = np.column_stack((side * d + lp * ca, lp * sa))
        u = zc - e
        u /= np.hypot(u[:, 0], u[:, 1])[:, None]
        de_dq = np.column_stack((-lp * sa, lp * ca))  # d e / d q_i (= - d e / d offset_i)
        rows = slice(i * m, (i + 1) * m)
        J[rows, 0] = -side * u[:, 0]
        J[rows, ilp] = -(u[:, 0] * ca + u[:, 1] * sa)
        J[rows, ild] = -1.0
        J[rows, ioff] = u[:, 0] * de_dq[:, 0] + u[:, 1] * de_dq[:, 1]
        J[rows, 7] = u[:, 0]
        J[rows, 8] = u[:, 1]
        J[rows, 9] = u[:, 0] * dz_dphi[:, 0] + u[:, 1] * dz_dphi[:, 1]
        J[rows, 10] = -J[rows, ioff] * rate[:, i]
    return J


def identify(q: np.ndarray, z: np.ndarray, model: FiveBarParams, dq: np.ndarray | None = None,
             ddq: np.ndarray | None = None) -> Calibration:
    """Least-squares identification of FITTED from the samples, starting from `model` (registration and age
    error 0); without the rates dq the age error is not identified (held at 0, its standard error 0)."""
    from scipy.optimize import least_squares
    q, z = np.asarray(q, float), np.asarray(z, float)
    if len(q) < 20 or not (np.all(np.isfinite(q)) and np.all(np.isfinite(z))):
        raise ValueError(f"calibration needs at least 20 finite samples (got {len(q)})")
    m = model.to_dict()
    x0 = np.array([float(m[k]) for k in LENGTHS] + [0.0] * 2 + [0.0] * 3 + [0.0])
    scale = np.array([1e-3] * 5 + [1e-3] * 2 + [1e-3] * 3 + [1e-3])  # m, rad, s: the size of what is sought
    free = np.ones(len(x0), bool)
    if dq is None:
        free[-1] = False
    else:
        dq = np.asarray(dq, float)
        ddq = None if ddq is None else np.asarray(ddq, float)

    w = np.ones(2 * len(q))

    def fun(th: np.ndarray, w: np.ndarray) -> np.ndarray:
        full = x0.copy()
        full[free] = th
        return residuals(full, q, z, dq, ddq) * w

    def jac(th: np.ndarray, w: np.ndarray) -> np.ndarray:
        full = x0.copy()
        full[free] = th
        return jacobian(full, q, z, dq, ddq)[:, free] * w[:, None]

    # Weighted least squares: the timestamp jitter moves each sample by sigma_t times its speed, so a residual's
    # variance is sigma_z^2 + sigma_t^2 g^2, g = dr/d(delta) (the age-error column of the Jacobian). Both are
    # fitted to the unweighted residuals (non-negative least squares on r^2) and the fit is repeated with the
    # weights; once more refines them (measured: a second reweighting changes the values by < 1e-3 of their
    # standard errors).
    noise = (math.sqrt(float(np.mean(residuals(x0, q, z, dq, ddq) ** 2))), 0.0)
    th = x0[free]
    for _ in range(3 if dq is not None else 1):
        sol = least_squares(fun, th, jac=jac, args=(w,), x_scale=scale[free], method="lm", xtol=1e-14, ftol=1e-14)
        if not sol.success:
            raise RuntimeError(f"least squares did not converge: {sol.message}")
        th = sol.x
        r = sol.fun / w
        if dq is None:
            noise = (math.sqrt(float(np.mean(r ** 2))), 0.0)
            break
        from scipy.optimize import nnls
        g2 = (sol.jac[:, -1] / w) ** 2
        coef, _ = nnls(np.column_stack((np.ones_like(g2), g2)), r ** 2)
        coef[0] = max(coef[0], 1e-24)  # a floor: weights stay finite with an ideal sensor
        noise = (math.sqrt(coef[0]), math.sqrt(coef[1]))
        w = 1.0 / np.sqrt(coef[0] + coef[1] * g2)
    sol = least_squares(fun, th, jac=jac, args=(w,), x_scale=scale[free], method="lm", xtol=1e-14, ftol=1e-14) \
        if dq is not None else sol
    rw = sol.fun
    dof = len(rw) - int(free.sum())
    s2 = float(rw @ rw) / dof
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError as exc:
        raise RuntimeError("the excitation does not identify every parameter (J^T J is singular)") from exc
    values, se = x0.copy(), np.zeros(len(x0))
    values[free] = sol.x
    se[free] = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    r = sol.fun / w
    return Calibration(dict(zip(FITTED, map(float, values))), dict(zip(FITTED, map(float, se))),
                       dict(zip(FITTED, map(float, x0))), float(np.sqrt(np.mean(r ** 2))), len(q),
                       sensor_noise=noise[0], jitter=noise[1])


def write(cal: Calibration, path: str | Path) -> Path:
    """The calibrated parameter file (JSON)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(cal.as_dict(), indent=2) + "\n")
    return path


def load_overrides(path: str | Path) -> dict[str, float]:
    """The controller parameters of a calibrated parameter file (names as in the controller FMU)."""
    data = json.loads(Path(path).read_text())
    ctrl = data.get("controller")
    # a file of the lengths alone (before the controller took encoder offsets, the sensor's registration) is read
    if not isinstance(ctrl, Mapping) or not set(LENGTHS) <= set(ctrl) <= set(UNKNOWNS):
        raise ValueError(f"{path}: not a calibrated parameter file (needs a 'controller' table of "
                         f"{', '.join(LENGTHS)} and optionally {', '.join(OFFSETS + CAMERA)})")
    out = {k: float(v) for k, v in ctrl.items()}
    bad = [k for k in LENGTHS if not (math.isfinite(out[k]) and out[k] > 0)]
    bad += [k for k in OFFSETS if k in out and not (math.isfinite(out[k]) and abs(out[k]) <= 0.1)]
    bad += [k for k in CAMERA if k in out and not (math.isfinite(out[k])
                                                   and abs(out[k]) <= (math.pi if k == "est.cam_rotation" else 1.0))]
    if bad:
        raise ValueError(f"{path}: {', '.join(bad)} must be finite, > 0 (lengths), within +-0.1 rad (offsets), "
                         "+-1 m or +-pi rad (the sensor's registration)")
    return out


__all__ = ["Calibration", "LENGTHS", "OFFSETS", "CAMERA", "CAMERA_PLANT", "AGE_BIAS", "FITTED", "UNKNOWNS", "Samples",
           "excitation", "samples", "samples_from_result", "residuals", "identify", "write", "load_overrides",
           "KAPPA_MIN", "TYPE1_MIN"]
