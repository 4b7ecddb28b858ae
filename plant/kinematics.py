"""Five-bar kinematics in the conventions of design section 3 (the paper's A_r, B, J_inv, t_s, kappa).

Points: A11 = (-d/2, 0), A21 = (d/2, 0); elbows A_i2 = A_i1 + l_ip u(q_i1); end effector A13 = x.
Angles are absolute from the x axis. u(a) = (cos a, sin a), n(a) = (-sin a, cos a).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

# Tolerances of classify(); normalised measures, so they do not depend on the robot's size.
TYPE2_TOL = 1e-3  # |kappa| below this: Type 2
TYPE1_TOL = 1e-3  # |sin(p_i - q_i1)| below this: Type 1
DEGENERATE_TOL = 1e-6  # elbow distance / l_d below this: coincident elbows
# When noise makes the two DGM circles miss each other by less than this (relative to l_d), the
# discriminant is clamped to zero; beyond it the joints cannot belong to any assembly.
DGM_CLAMP_TOL = 1e-3


class KinematicsError(ValueError):
    """A pose or joint configuration the five-bar cannot take; the message names it."""


class UnreachableError(KinematicsError):
    """A pose outside a leg's reach, or joints whose DGM circles do not meet."""


class DegenerateError(KinematicsError):
    """The elbows coincide (possible with equal distal lengths): the DGM has infinitely many solutions."""


class Configuration(str, Enum):
    REGULAR = "regular"
    TYPE1 = "type1"
    TYPE2 = "type2"
    DEGENERATE = "degenerate"


# ---------------------------------------------------------------------------------------------- scalars
# The functions on the planner's path (u, n, igm, passive_angles, A_r, B, J_inv, b_vec, kappa, the Type 1
# measures and the dynamics built on them) take numbers or CasADi symbols (numpy object arrays of them): with
# numbers they compute exactly as before (math.*, float); with symbols they build the expression the
# trajectory optimiser differentiates (controller/planner.py), so the model exists once.

def is_number(a) -> bool:
    """A plain number (float, int, numpy scalar), not a symbol."""
    return isinstance(a, (float, int, np.floating, np.integer))


def num(a):
    """float(a) for a number; a symbol as it is."""
    return float(a) if is_number(a) else a


def _cos(a):
    return math.cos(a) if is_number(a) else np.cos(a)


def _sin(a):
    return math.sin(a) if is_number(a) else np.sin(a)


def _atan2(y, x):
    return math.atan2(y, x) if is_number(y) and is_number(x) else np.arctan2(y, x)


def _acos(a):
    return math.acos(a) if is_number(a) else np.arccos(a)


def _sqrt(a):
    return math.sqrt(a) if is_number(a) else np.sqrt(a)


def tanh(a):
    return math.tanh(a) if is_number(a) else np.tanh(a)


def as_vector(x) -> Vec:
    """np.asarray(x, float) for numbers; an object array for symbols."""
    x = np.asarray(x)
    return x if x.dtype == object else np.asarray(x, dtype=float)


def u(a: float) -> Vec:
    return np.array([_cos(a), _sin(a)])


def n(a: float) -> Vec:
    return np.array([-_sin(a), _cos(a)])


def cross(a: Vec, b: Vec) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def base_points(p: FiveBarParams) -> tuple[Vec, Vec]:
    """A11, A21."""
    return np.array([-p.d / 2.0, 0.0]), np.array([p.d / 2.0, 0.0])


def elbows(p: FiveBarParams, qa: Vec) -> tuple[Vec, Vec]:
    """A12, A22 from the actuated angles."""
    a11, a21 = base_points(p)
    return a11 + p.leg1.lp * u(qa[0]), a21 + p.leg2.lp * u(qa[1])


def igm(p: FiveBarParams, x: Vec, working_modes: tuple[int, int] = (1, 1)) -> Vec:
    """Inverse geometric model: actuated angles (q11, q21) for pose x in the given working modes.

    Working mode of leg i is sign(sin(p_i - q_i1)) (design section 3).
    """
    x = as_vector(x)
    out = []
    for i, (a, leg, mode) in enumerate(zip(base_points(p), p.legs, working_modes)):
        if mode not in (1, -1):
            raise KinematicsError(f"igm: working mode of leg {i + 1} = {mode} must be +1 or -1")
        r = x - a
        if x.dtype == object:  # symbols: no checks (the optimiser's constraints keep the poses reachable)
            rho = _sqrt(r[0] * r[0] + r[1] * r[1])
            cb = (rho * rho + leg.lp ** 2 - leg.ld ** 2) / (2.0 * leg.lp * rho)
            out.append(_atan2(r[1], r[0]) - mode * _acos(cb))
            continue
        rho = float(np.hypot(*r))
        if rho == 0.0:
            raise UnreachableError(f"igm: pose ({x[0]:g}, {x[1]:g}) is on base joint A{i + 1}1")
        cb = (rho * rho + leg.lp ** 2 - leg.ld ** 2) / (2.0 * leg.lp * rho)
        if abs(cb) > 1.0:
            raise UnreachableError(
                f"igm: pose ({x[0]:g}, {x[1]:g}) is out of reach of leg {i + 1} "
                f"(distance {rho:g} m from A{i + 1}1, reach [{abs(leg.lp - leg.ld):g}, {leg.lp + leg.ld:g}] m)")
        # sin(p_i - q_i1) has the sign of cross(u(q), r) = rho sin(phi - q): q = phi - mode * beta.
        out.append(math.atan2(r[1], r[0]) - mode * math.acos(cb))
    return np.array(out)


def passive_angles(p: FiveBarParams, qa: Vec, x: Vec) -> tuple[float, float]:
    """p1, p2: absolute angles of the distal links A12->A13, A22->A13."""
    e1, e2 = elbows(p, qa)
    r1, r2 = np.asarray(x) - e1, np.asarray(x) - e2
    return _atan2(r1[1], r1[0]), _atan2(r2[1], r2[0])


@dataclass(frozen=True)
class DGMResult:
    x: Vec
    clamped: bool  # the circles missed by less than DGM_CLAMP_TOL and the discriminant was clamped
    h2: float = 0.0  # the discriminant h^2 = l1d^2 - a^2 before the clamp (negative where the circles miss) [m^2]


def dgm(p: FiveBarParams, qa: Vec, assembly_mode: int, miss_tol: float | None = None,
        h2_shift: float = 0.0) -> DGMResult:
    """Direct geometric model: the intersection of circles (A12, l1d), (A22, l2d) with sign(kappa) = mode.

    Circles that miss by up to miss_tol (default DGM_CLAMP_TOL min(l1d, l2d)) meet at their closest point
    (discriminant clamped at 0); beyond it, UnreachableError. h2_shift is subtracted from the discriminant
    before the clamp (the DGM estimator's correction of a model whose circles missed: 0 is the plain DGM)."""
    if assembly_mode not in (1, -1):
        raise KinematicsError(f"dgm: assembly mode = {assembly_mode} must be +1 or -1")
    e1, e2 = elbows(p, qa)
    l1, l2 = p.leg1.ld, p.leg2.ld
    de = e2 - e1
    e = float(np.hypot(*de))
    if e < DEGENERATE_TOL * min(l1, l2):
        raise DegenerateError(
            f"dgm: elbows coincide at ({e1[0]:g}, {e1[1]:g}) for q = ({qa[0]:g}, {qa[1]:g}): "
            "the end effector can be anywhere on a circle")
    a = (l1 * l1 - l2 * l2 + e * e) / (2.0 * e)
    h2_raw = l1 * l1 - a * a
    h2 = h2_raw - h2_shift
    clamped = False
    if h2_raw < 0.0:
        # distance by which the circles miss each other
        miss = max(e - (l1 + l2), abs(l1 - l2) - e)
        if miss > (DGM_CLAMP_TOL * min(l1, l2) if miss_tol is None else miss_tol):
            raise UnreachableError(
                f"dgm: q = ({qa[0]:g}, {qa[1]:g}) puts the elbows {e:g} m apart: the distal links "
                f"({l1:g}, {l2:g} m) cannot meet")
        clamped = True
    h2 = max(h2, 0.0)
    eh = de / e
    # kappa = sin(p2 - p1) has the sign of cross(x - A12, x - A22) = s h e: x = M + mode h e_perp.
    x = e1 + a * eh + assembly_mode * math.sqrt(h2) * np.array([-eh[1], eh[0]])
    return DGMResult(x, clamped, h2_raw)


def A_r(p: FiveBarParams, qa: Vec, x: Vec) -> Vec:
    """A_r = [(x - A12)^T; (x - A22)^T] (eq. 2)."""
    e1, e2 = elbows(p, qa)
    return np.vstack((np.asarray(x) - e1, np.asarray(x) - e2))


def B(p: FiveBarParams, qa: Vec, x: Vec) -> Vec:
    """B = -diag(l1p (x - A12).n(q11), l2p (x - A22).n(q21)) (eq. 2)."""
    e1, e2 = elbows(p, qa)
    x = np.asarray(x)
    return -np.diag([p.leg1.lp * num((x - e1) @ n(qa[0])), p.leg2.lp * num((x - e2) @ n(qa[1]))])


def J_inv(p: FiveBarParams, qa: Vec, x: Vec) -> Vec:
    """J_inv = -B^-1 A_r: qa' = J_inv x' (eq. 8)."""
    Bm, Ar = B(p, qa, x), A_r(p, qa, x)
    if Ar.dtype == object or Bm.dtype == object:  # B is diagonal
        return -Ar / np.diag(Bm)[:, None]
    return -np.linalg.solve(Bm, Ar)


def b_vec(p: FiveBarParams, qa: Vec, x: Vec, dqa: Vec, dx: Vec) -> Vec:
    """b = A_r' x' + B' qa' of eq. (11): A_r x'' + B qa'' + b = 0."""
    e1, e2 = elbows(p, qa)
    out = []
    for i, (e, leg) in enumerate(((e1, p.leg1), (e2, p.leg2))):
        r = np.asarray(x) - e
        de = leg.lp * n(qa[i]) * dqa[i]
        dr = np.asarray(dx) - de
        out.append(leg.lp * num(r @ u(qa[i])) * dqa[i] ** 2 + num(dr @ dr))
    return np.array(out)


def kappa(p: FiveBarParams, qa: Vec, x: Vec) -> float:
    """kappa = det(A_r) / (l1d l2d) = sin(p2 - p1): the normalised Type 2 measure."""
    Ar = A_r(p, qa, x)
    if Ar.dtype == object:
        return (Ar[0, 0] * Ar[1, 1] - Ar[0, 1] * Ar[1, 0]) / (p.leg1.ld * p.leg2.ld)
    return float(np.linalg.det(Ar)) / (p.leg1.ld * p.leg2.ld)


def t_s(Ar: Vec) -> Vec:
    """Unit direction of the (near-)uncontrollable motion: A_r's right singular vector of least singular value.

    At kappa = 0 it spans ker(A_r) (= +-n(p1)); the sign is fixed so that it points along +n of the first
    distal link, which keeps it continuous along a crossing.
    """
    _, _, vt = np.linalg.svd(Ar)
    ts = vt[-1]
    ref = np.array([-Ar[0, 1], Ar[0, 0]])  # l1d n(p1)
    return ts if ts @ ref >= 0 else -ts


def assembly_mode(p: FiveBarParams, qa: Vec, x: Vec) -> int:
    """sign(kappa); 0 exactly at a Type 2 singularity."""
    return int(np.sign(kappa(p, qa, x)))


def leg_type1_measures(p: FiveBarParams, qa: Vec, x: Vec) -> tuple[float, float]:
    """sin(p_i - q_i1) for each leg: 0 where the leg is stretched or folded (Type 1)."""
    p1, p2 = passive_angles(p, qa, x)
    return _sin(p1 - qa[0]), _sin(p2 - qa[1])


def working_modes(p: FiveBarParams, qa: Vec, x: Vec) -> tuple[int, int]:
    """sign(sin(p_i - q_i1)) for each leg."""
    s1, s2 = leg_type1_measures(p, qa, x)
    return int(np.sign(s1)), int(np.sign(s2))


def classify(p: FiveBarParams, qa: Vec, x: Vec, type1_tol: float = TYPE1_TOL, type2_tol: float = TYPE2_TOL,
             degenerate_tol: float = DEGENERATE_TOL) -> Configuration:
    """Regular, Type 1 (a leg stretched/folded), Type 2 (distal links aligned) or degenerate (elbows coincide)."""
    e1, e2 = elbows(p, qa)
    if float(np.hypot(*(e2 - e1))) < degenerate_tol * min(p.leg1.ld, p.leg2.ld):
        return Configuration.DEGENERATE
    s1, s2 = leg_type1_measures(p, qa, x)
    if min(abs(s1), abs(s2)) < type1_tol:
        return Configuration.TYPE1
    if abs(kappa(p, qa, x)) < type2_tol:
        return Configuration.TYPE2
    return Configuration.REGULAR


def full_coordinates(p: FiveBarParams, qa: Vec, x: Vec) -> Vec:
    """(q11, p1, q21, p2)."""
    p1, p2 = passive_angles(p, qa, x)
    return np.array([qa[0], p1, qa[1], p2])


def end_effector(p: FiveBarParams, q: Vec) -> Vec:
    """A13 from full coordinates, through leg 1."""
    a11, _ = base_points(p)
    return a11 + p.leg1.lp * u(q[0]) + p.leg1.ld * u(q[1])
