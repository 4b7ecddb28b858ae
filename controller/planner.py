"""Trajectories that cross a Type 2 singularity under the dynamic criterion (design section 8): a trajectory
optimiser.

A move from A to B (rest to rest) is transcribed directly: the platform's x, x', x'' at the nodes of a grid,
a constant jerk on each interval between nodes (so x is a C2 piecewise cubic, rest to rest with zero velocity
and acceleration at both ends), and the loop-closure multipliers lambda at each node. The move is split into
phases at its planned crossings; each crossing is a node, the phase durations are decision variables (so the
crossing instants are), and on the node

- x(t*) is on the Type 2 locus (kappa = 0; or x(t*) = S when the user gave the point with --via);
- the criterion holds exactly: ``ts``: t_s^T w_d = 0 (eq. 5); ``wd``: w_d = 0 (Pagis et al. 2015); ``none``:
  nothing (for demonstrations of the degeneracy of eq. 4);
- the crossing is transversal (the velocity crosses the locus from the current assembly mode, with a speed in
  ``speed_bounds`` and |t_s^T x'| >= ``min_ts_cos`` |x'|);
- the jerk is continuous (elsewhere it jumps from interval to interval), so the torque's limit at t* is the
  same from both sides.

On every node the torques tau = w_b - B^T lambda with w_d = A_r^T lambda (eq. 1; on a crossing node the
component of that equation that does not duplicate the criterion, and lambda the limit of A_r^-T w_d at t*)
stay within (1 - ``tau_margin``) tau_max; the path keeps ``type1_margin`` from Type 1 singularities and
``degenerate_margin`` from the degenerate (coincident elbows) case, and stays on its side of the locus between
crossings, out of the controller's singular band: |kappa| >= band tanh(``kappa_rate`` |t - t*| / band) with band
= ``band_margin`` ctrl.eps_sing (t* the nearest crossing), so it leaves the band within tens of ms of each
crossing and never grazes it elsewhere. In the band the paper's law projects the wrench along t_s away (eq. 6):
measured on the sweep's gravity robots, a path lingering there (|kappa| 0.03-0.06 for 50-300 ms) was dropped
back across the locus by the closed loop, while the EKF's estimate stayed within 0.03 mm of the truth.

The objective is ``effort`` (integral of |tau|^2), ``jerk`` (integral of |x'''|^2) or ``time`` (the move's
duration, bounded by ``move_time``).

The dynamics are the project's one model (plant.kinematics, plant.dynamics) evaluated on CasADi symbols; IPOPT
solves the programme with exact derivatives. After the solve the crossing instants are rounded onto the output
grid (so the CSV has a sample at each t*) and the programme solved again with them fixed; then the trajectory
is checked with the numeric model (eq. 9 torque on a grid ten times finer than the nodes, the sign of kappa,
the margins), and a request that cannot be met ends in PlanningError naming the binding constraint and its
numbers.

Working modes: for ``dextar_like`` the default is (-1, +1), "elbows out" (working mode i = sign(sin(p_i -
q_i1)), design section 3). In that posture the Type 2 locus is a closed curve in front of the robot; inside it
the assembly mode is -1, outside +1; its lower part is the degenerate (folded) case, which the planner avoids.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from scipy import interpolate, optimize

from plant import dynamics as dyn
from plant import kinematics as kin
from plant.params import FiveBarParams, ParameterSet, load, resolve

Vec = np.ndarray

DEFAULT_WORKING_MODES: tuple[int, int] = (-1, 1)  # "elbows out" for dextar_like
CRITERIA = ("ts", "wd", "none")
OBJECTIVES = ("effort", "jerk", "time")

# Default A -> B -> A of the shipped demonstration (dextar_like, working modes (-1, +1)): A outside the
# Type 2 loop (assembly mode +1), B inside it (-1); the straight line A-B meets the locus at x ~ 0.02 m,
# away from the loop's symmetry axis x = 0, so the criterion is not met by symmetry.
DEFAULT_START = (0.05, 0.125)
DEFAULT_GOAL = (-0.01, 0.035)
# Per parameter set: its default request (start, goal); sets not listed use DEFAULT_START/GOAL.
# vertical_like (standing, gravity -y): on this locus t_s is nearly vertical everywhere, so the criterion asks
# for an acceleration of ~g along t_s at t*; the optimiser crosses on the loop's right flank (x ~ 67 mm)
# moving nearly level, with that acceleration turning the path (A right of the loop, B inside it).
DEFAULT_REQUESTS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "dextar_like": (DEFAULT_START, DEFAULT_GOAL),
    "vertical_like": ((0.095, 0.05), (0.03, 0.045)),
}


class PlanningError(ValueError):
    """A request the planner cannot satisfy; the message says which constraint and by how much."""


@dataclass(frozen=True)
class PlanOptions:
    """Timing, limits, margins and the objective of a plan."""

    criterion: str = "ts"
    objective: str = "jerk"
    move_time: float = 1.5  # s, each move A -> B (and B -> A); the upper bound for objective "time"
    min_move_time: float = 0.3  # s, lower bound of a move for objective "time"
    rest_start: float = 0.2  # s at A before the first move
    rest_mid: float = 0.5  # s at B between the moves of a return trip
    rest_end: float = 0.6  # s at the end, for the controller to settle
    speed_bounds: tuple[float, float] = (0.04, 0.10)  # m/s, crossing speed |x'(t*)| (design section 9: ~0.08)
    max_speed: float = 0.3  # m/s, |x'| along the whole path (the closed loop tracks it within the torque)
    min_ts_cos: float = 0.3  # |t_s^T x'(t*)| >= min_ts_cos |x'(t*)|
    min_normal_speed: float = 0.01  # m/s, speed across the locus (along its normal) at t*
    type1_margin: float = 0.2  # min |sin(p_i - q_i1)| along the path
    degenerate_margin: float = 0.3  # min |A12 A22| / l_d along the path
    # |kappa| >= band_margin eps_sing along the path away from the crossings, and at the rest poses: out of
    # the paper law's singular band (ctrl.eps_sing), where the projection (eq. 6) removes the wrench along t_s
    # and with it the law's authority there (with gravity along t_s the robot then falls across the locus)
    band_margin: float = 1.2
    # 1/s: near a crossing |kappa| >= band tanh(kappa_rate |t - t*| / band), band = band_margin eps_sing: the
    # path leaves the band at once (measured: a path grazing it re-crossed in closed loop)
    kappa_rate: float = 2.0
    tau_margin: float = 0.5  # the nodes' torques stay within (1 - tau_margin) tau_max: headroom for the feedback
    nodes_per_phase: int = 30  # intervals per phase (a phase: from a rest or crossing to the next)
    grid_dt: float = 5e-4  # s, crossing instants and durations are multiples of this (the CSV's dt)
    check_refine: int = 4  # the numeric check samples each interval this many times
    max_iter: int = 500  # IPOPT iterations per solve
    optimise: bool = True  # False: keep the phase durations of the initial guess (one solve)
    eps_sing: float | None = None  # eq. (9) band; None: ctrl.eps_sing of the parameter set
    tau_max: float | None = None  # None: ctrl.tau_max of the parameter set


# ---------------------------------------------------------------------------------------------- geometry

def pose_kappa(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> float:
    """kappa at pose x in the given working modes (raises kinematics.UnreachableError)."""
    x = np.asarray(x, dtype=float)
    return kin.kappa(p, kin.igm(p, x, working_modes), x)


def pose_margins(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> tuple[float, float, float]:
    """(kappa, Type 1 measure min_i |sin(p_i - q_i1)|, degenerate measure |A12 A22| / min l_d) at pose x."""
    x = np.asarray(x, dtype=float)
    qa = kin.igm(p, x, working_modes)
    s1, s2 = kin.leg_type1_measures(p, qa, x)
    e1, e2 = kin.elbows(p, qa)
    return (kin.kappa(p, qa, x), min(abs(s1), abs(s2)),
            float(np.hypot(*(e2 - e1))) / min(p.leg1.ld, p.leg2.ld))


def locus_normal(p: FiveBarParams, x: Vec, working_modes: tuple[int, int], h: float = 1e-7) -> Vec:
    """grad_x kappa (central differences): normal to the Type 2 locus, pointing to assembly mode +1."""
    x = np.asarray(x, dtype=float)
    g = np.empty(2)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        g[i] = (pose_kappa(p, x + e, working_modes) - pose_kappa(p, x - e, working_modes)) / (2 * h)
    return g


def project_to_locus(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> Vec:
    """The point of the Type 2 locus nearest x (Newton steps along grad kappa), to rounding."""
    x = np.asarray(x, dtype=float).copy()
    for _ in range(30):
        k = pose_kappa(p, x, working_modes)
        g = locus_normal(p, x, working_modes)
        step = k * g / float(g @ g)
        x -= step
        if float(np.hypot(*step)) < 1e-16:
            break
    return x


def crossings_on_segment(p: FiveBarParams, a: Vec, b: Vec, working_modes: tuple[int, int],
                         n: int = 400) -> list[Vec]:
    """Points where the straight segment a-b meets kappa = 0 (Type 2 or degenerate), in order from a."""
    a, b = np.asarray(a, float), np.asarray(b, float)

    def k(s: float) -> float:
        return pose_kappa(p, a + s * (b - a), working_modes)
    ss = np.linspace(0.0, 1.0, n + 1)
    ks = [k(s) for s in ss]  # a and b are checked reachable before; the segment may still leave the workspace
    out = []
    for i in range(n):
        if ks[i] == 0.0:
            out.append(a + ss[i] * (b - a))
        elif ks[i] * ks[i + 1] < 0:
            s = optimize.brentq(k, ss[i], ss[i + 1], xtol=1e-15)
            out.append(a + s * (b - a))
    return out


# ---------------------------------------------------------------------------------------------- trajectory

@dataclass(frozen=True)
class Crossing:
    """A planned Type 2 crossing: time, point S, velocity, and the assembly modes before and after."""

    t: float
    x: Vec
    v: Vec
    t_s: Vec
    normal: Vec  # unit normal of the locus at S (grad kappa, towards assembly mode +1)
    mode_before: int
    mode_after: int

    @property
    def speed(self) -> float:
        return float(np.hypot(*self.v))

    @property
    def speed_along_ts(self) -> float:
        return float(self.v @ self.t_s)


@dataclass(frozen=True)
class Trajectory:
    """x(t) piecewise cubic: x, x', x'' at the knots and a constant jerk on each interval; rest after the end."""

    knots: Vec  # (K,) s, increasing, from 0
    x: Vec  # (K, 2)
    v: Vec  # (K, 2)
    a: Vec  # (K, 2)
    jerk: Vec  # (K - 1, 2)
    crossings: tuple[Crossing, ...]
    params_name: str
    working_modes: tuple[int, int]
    criterion: str
    start: Vec
    goal: Vec
    initial_mode: int
    return_trip: bool = False
    objective: str = "jerk"
    nodes: Vec | None = None  # the optimiser's node times (the knots inside the moves)
    robot: ParameterSet | None = None  # the parameter set it was planned for (its model values go in the sidecar)

    @property
    def duration(self) -> float:
        return float(self.knots[-1])

    def sample(self, t: Vec) -> tuple[Vec, Vec, Vec]:
        """x, x', x'' at times t (array; clipped to [0, duration]), each of shape (len(t), 2)."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.knots) - 2)
        s = (t - self.knots[i])[:, None]
        j = self.jerk[i]
        a = self.a[i] + s * j
        v = self.v[i] + s * (self.a[i] + 0.5 * s * j)
        x = self.x[i] + s * (self.v[i] + s * (0.5 * self.a[i] + s * j / 6.0))
        return x, v, a

    def grid(self, dt: float) -> tuple[Vec, Vec, Vec, Vec]:
        """t, x, x', x'' on the uniform grid 0, dt, ..., duration."""
        n = int(round(self.duration / dt))
        t = np.arange(n + 1) * dt
        return (t, *self.sample(t))


# ---------------------------------------------------------------------------------------------- evaluation

def feedforward_eq9(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int],
                    eps_sing: float) -> Vec:
    """Feed-forward torque of eq. (9) (with the projection band) along sampled x, x', x''; shape (N, 2)."""
    out = np.empty((len(x), 2))
    for i in range(len(x)):
        s = dyn.State.from_pose(p, x[i], v[i], working_modes)
        out[i] = dyn.idm_eq9(p, s, a[i], eps_sing).tau
    return out


def feedforward_eq4(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int]) -> Vec:
    """Feed-forward torque of eq. (4), tau = w_b - B^T A_r^-T w_d (nan where A_r is singular to rounding,
    |kappa| < 1e-9: there eq. 4 is rounding noise over rounding noise)."""
    out = np.empty((len(x), 2))
    for i in range(len(x)):
        s = dyn.State.from_pose(p, x[i], v[i], working_modes)
        if abs(kin.kappa(p, s.qa, s.x)) < 1e-9:
            out[i] = np.nan
            continue
        try:
            out[i] = dyn.idm_eq4(p, s, a[i])
        except np.linalg.LinAlgError:
            out[i] = np.nan
    return out


def feedforward(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int],
                eps_sing: float) -> tuple[Vec, Vec]:
    """(eq. 9, eq. 4) feed-forward torques along sampled x, x', x'', shape (N, 2) each: feedforward_eq9 and
    feedforward_eq4's numbers (tests: to round-off) at the NLP's speed. The model is node_function (plant.dynamics
    run on symbols), mapped over the samples: at lambda = 0 it gives w_b (tau) and -w_d (dyn), at lambda = e_j
    the columns of A_r^T and -B^T, since both are affine in lambda; the small 2x2 solves are plant.dynamics'."""
    N = len(x)
    F = node_function(p, tuple(working_modes)).map(N)
    X, V, A = (np.ascontiguousarray(np.asarray(m, dtype=float).T) for m in (x, v, a))
    outs = [dict(zip(NODE_OUTPUTS, (np.asarray(o) for o in F(X, V, A, np.array(lam).reshape(2, 1)))))
            for lam in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))]
    wb, wd, kappa = outs[0]["tau"].T, -outs[0]["dyn"].T, outs[0]["kappa"].ravel()
    ArT = np.stack([outs[j]["dyn"].T + wd for j in (1, 2)], axis=2)  # (N, 2, 2): column j of A_r^T
    Bd = np.stack([wb[:, j] - outs[j + 1]["tau"].T[:, j] for j in (0, 1)], axis=1)  # B's diagonal
    tau9, tau4 = np.empty((N, 2)), np.full((N, 2), np.nan)
    for i in range(N):
        Ar, Bm = ArT[i].T, np.diag(Bd[i])
        tau9[i] = dyn.solve_eq9(Ar, Bm, wb[i], wd[i], float(kappa[i]), eps_sing).tau
        if abs(kappa[i]) >= 1e-9:  # as feedforward_eq4: rounding noise over rounding noise below
            tau4[i] = wb[i] - Bd[i] * np.linalg.solve(ArT[i], wd[i])
    return tau9, tau4


def path_measures(p: FiveBarParams, x: Vec, working_modes: tuple[int, int]) -> tuple[Vec, Vec, Vec]:
    """kappa, Type 1 measure and degenerate measure at each sampled pose (nan where unreachable)."""
    k, t1, dg = (np.full(len(x), np.nan) for _ in range(3))
    for i in range(len(x)):
        try:
            k[i], t1[i], dg[i] = pose_margins(p, x[i], working_modes)
        except kin.KinematicsError:
            pass
    return k, t1, dg


def sign_changes(k: Vec) -> int:
    """Number of sign changes of kappa along samples (exact zeros skipped)."""
    s = np.sign(k[np.isfinite(k) & (k != 0)])
    return int(np.count_nonzero(s[1:] != s[:-1]))


# ---------------------------------------------------------------------------------------------- the symbolic model

def _casadi():
    import casadi as ca
    try:
        ca.GlobalOptions.setNumpyMode(-1)  # numpy on casadi values: the legacy behaviour, silently
    except AttributeError:
        pass
    return ca


class _Sym:
    """A CasADi scalar as an element of numpy object arrays, so plant.kinematics/dynamics run on symbols
    (numpy's ufuncs on object arrays call these methods: np.cos(a) -> a.cos())."""

    __slots__ = ("x",)

    def __init__(self, x):
        self.x = x

    @staticmethod
    def v(o):
        return o.x if isinstance(o, _Sym) else o

    def __add__(self, o): return _Sym(self.x + _Sym.v(o))  # noqa: E704
    def __radd__(self, o): return _Sym(_Sym.v(o) + self.x)  # noqa: E704
    def __sub__(self, o): return _Sym(self.x - _Sym.v(o))  # noqa: E704
    def __rsub__(self, o): return _Sym(_Sym.v(o) - self.x)  # noqa: E704
    def __mul__(self, o): return _Sym(self.x * _Sym.v(o))  # noqa: E704
    def __rmul__(self, o): return _Sym(_Sym.v(o) * self.x)  # noqa: E704
    def __truediv__(self, o): return _Sym(self.x / _Sym.v(o))  # noqa: E704
    def __rtruediv__(self, o): return _Sym(_Sym.v(o) / self.x)  # noqa: E704
    def __pow__(self, o): return _Sym(self.x ** _Sym.v(o))  # noqa: E704
    def __neg__(self): return _Sym(-self.x)  # noqa: E704
    def __pos__(self): return self  # noqa: E704

    def cos(self): return _Sym(_casadi().cos(self.x))  # noqa: E704
    def sin(self): return _Sym(_casadi().sin(self.x))  # noqa: E704
    def tanh(self): return _Sym(_casadi().tanh(self.x))  # noqa: E704
    def sqrt(self): return _Sym(_casadi().sqrt(self.x))  # noqa: E704
    def arccos(self): return _Sym(_casadi().acos(self.x))  # noqa: E704
    def arctan2(self, o): return _Sym(_casadi().atan2(self.x, _Sym.v(o)))  # noqa: E704


IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-9,
                 "ipopt.constr_viol_tol": 1e-10, "ipopt.acceptable_tol": 1e-7, "ipopt.mu_strategy": "adaptive",
                 "error_on_fail": False, "show_eval_warnings": False}

SYMBOLS = "SX"  # SX: the whole programme expanded (builds in ~1 s, iterations ~5x cheaper than MX)

NODE_OUTPUTS = ("tau", "dyn", "kappa", "type1", "degenerate", "crit_ts", "w_d", "dyn_along", "lam_null",
                "grad_kappa", "t_s")


@functools.lru_cache(maxsize=32)
def node_function(p: FiveBarParams, working_modes: tuple[int, int]):
    """CasADi function (x, v, a, lambda) -> the node quantities of NODE_OUTPUTS, built by running
    plant.kinematics and plant.dynamics on symbols (the one model; tests compare it with the numbers):

    tau = w_b - B^T lambda; dyn = A_r^T lambda - w_d; kappa; type1 = working mode_i sin(p_i - q_i1);
    degenerate = |A12 A22|^2 / min l_d^2; crit_ts = n(p1)^T w_d (t_s^T w_d on the locus, where t_s = n(p1));
    w_d; dyn_along = u(p1)^T dyn (its component that does not repeat the criterion on the locus);
    lam_null = lambda . z with A_r^T z = 0 on the locus (zero for eq. 9's least-norm lambda); grad kappa; t_s.
    """
    ca = _casadi()
    X, V, A, L = (ca.SX.sym(n, 2) for n in "xval")

    def w(S):
        return np.array([_Sym(S[0]), _Sym(S[1])], dtype=object)

    def un(arr):
        return ca.vertcat(*[_Sym.v(e) for e in np.ravel(arr)])
    s = dyn.State.from_pose(p, w(X), w(V), working_modes)
    aff = dyn.wbd_affine(p, s)
    lam = w(L)
    wb = aff.Wb @ w(A) + aff.wb0
    wd = aff.Wd @ w(A) + aff.wd0
    tau = wb - aff.B.T @ lam
    res = aff.Ar.T @ lam - wd
    k = kin.kappa(p, s.qa, s.x)
    s1, s2 = kin.leg_type1_measures(p, s.qa, s.x)
    e1, e2 = kin.elbows(p, s.qa)
    de = e2 - e1
    ld = min(p.leg1.ld, p.leg2.ld)
    r1, r2 = aff.Ar[0], aff.Ar[1]
    n1 = np.array([-r1[1], r1[0]]) / p.leg1.ld  # n(p1)
    u1 = r1 / p.leg1.ld
    z = np.array([r1 @ r2, -(r1 @ r1)])
    kap = _Sym.v(k)
    gk = ca.gradient(kap, X)
    outs = [un(tau), un(res), kap, ca.vertcat(working_modes[0] * _Sym.v(s1), working_modes[1] * _Sym.v(s2)),
            _Sym.v((de @ de) / (ld * ld)), _Sym.v(n1 @ wd), un(wd), _Sym.v(u1 @ res),
            _Sym.v(lam @ z) / p.leg1.ld ** 2, gk, un(n1)]
    return ca.Function("fivebar_node", [X, V, A, L], outs, ["x", "v", "a", "lam"], list(NODE_OUTPUTS))


@functools.lru_cache(maxsize=32)
def limit_function(p: FiveBarParams, working_modes: tuple[int, int]):
    """CasADi function (x, v, a, jerk, lambda) -> n(p1)^T (d/dt(A_r)^T lambda - d/dt w_d).

    On the locus n(p1)^T A_r^T = 0, so differentiating n(p1)^T (A_r^T lambda - w_d) = 0 (which holds on both
    sides of t*) along the motion leaves this: zero for the lambda that is the limit of A_r^-T w_d at t*,
    i.e. the multipliers (and torque) the robot really needs there, not an arbitrary solution of the
    singular system."""
    ca = _casadi()
    F = node_function(p, working_modes)
    X, V, A, Jk, L = (ca.SX.sym(n, 2) for n in ("x", "v", "a", "j", "l"))
    o = dict(zip(NODE_OUTPUTS, F(X, V, A, L)))
    res = o["dyn"]  # A_r^T lambda - w_d
    dres = ca.jtimes(res, X, V) + ca.jtimes(res, V, A) + ca.jtimes(res, A, Jk)  # lambda held
    return ca.Function("fivebar_limit", [X, V, A, Jk, L], [ca.dot(o["t_s"], dres)])


# ---------------------------------------------------------------------------------------------- requests

def _resolve(pset: ParameterSet | FiveBarParams | str, opts: PlanOptions) -> tuple[FiveBarParams, float, float, str]:
    if isinstance(pset, (str, Path)):
        pset = load(pset)
    if isinstance(pset, ParameterSet):
        p = pset.model
        tau_max = opts.tau_max if opts.tau_max is not None else pset.control.get("ctrl.tau_max", 4.0)
        eps = opts.eps_sing if opts.eps_sing is not None else pset.control.get("ctrl.eps_sing", 0.05)
    else:
        p = pset
        tau_max = opts.tau_max if opts.tau_max is not None else 4.0
        eps = opts.eps_sing if opts.eps_sing is not None else 0.05
    return p, float(tau_max), float(eps), p.name


def _check_pose(p: FiveBarParams, x: Vec, wm: tuple[int, int], what: str, opts: PlanOptions, eps: float) -> int:
    """Assembly mode at a rest pose; PlanningError naming the pose if it is unusable."""
    try:
        k, t1, dg = pose_margins(p, x, wm)
    except kin.UnreachableError as exc:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) is unreachable: {exc}") from None
    if t1 < opts.type1_margin:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) is too close to a Type 1 singularity in working "
                            f"modes {wm} (|sin(p_i - q_i1)| = {t1:.3g} < margin {opts.type1_margin:g})")
    if dg < opts.degenerate_margin:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) is too close to the degenerate case (elbows "
                            f"{dg:.3g} l_d apart < margin {opts.degenerate_margin:g})")
    if abs(k) < opts.band_margin * eps:
        raise PlanningError(f"{what} ({x[0]:g}, {x[1]:g}) lies on the Type 2 locus or in the law's singular band (|kappa| = "
                            f"{abs(k):.3g} < {opts.band_margin:g} ctrl.eps_sing = {opts.band_margin * eps:.3g}): "
                            "a rest pose must be out of the law's singular band")
    return int(np.sign(k))


def _via_point(p: FiveBarParams, s: Vec, wm: tuple[int, int], opts: PlanOptions, tol: float = 1e-3) -> Vec:
    """A user's crossing point, moved onto the locus to rounding; PlanningError if it is off the locus."""
    s = np.asarray(s, float)
    try:
        k, t1, dg = pose_margins(p, s, wm)
    except kin.UnreachableError as exc:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is unreachable: {exc}") from None
    g = locus_normal(p, s, wm)
    dist = abs(k) / float(np.hypot(*g))  # first-order distance to the locus
    if dist > tol:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is off the Type 2 locus of working modes {wm}: "
                            f"kappa = {k:.3g}, about {dist * 1e3:.2g} mm from it (tolerance {tol * 1e3:g} mm)")
    sp = project_to_locus(p, s, wm)
    k, t1, dg = pose_margins(p, sp, wm)
    if dg < opts.degenerate_margin:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is (near) the degenerate case, not a Type 2 "
                            f"singularity: elbows {dg:.3g} l_d apart < margin {opts.degenerate_margin:g}")
    if t1 < opts.type1_margin:
        raise PlanningError(f"via point ({s[0]:g}, {s[1]:g}) is too close to a Type 1 singularity "
                            f"(|sin(p_i - q_i1)| = {t1:.3g} < margin {opts.type1_margin:g})")
    return sp


def _choose_crossing(p: FiveBarParams, a: Vec, b: Vec, wm: tuple[int, int], opts: PlanOptions) -> Vec:
    """The initial crossing point (the optimiser moves it along the locus): among the points of the Type 2
    locus with twice the margins, those from which the segments to a and b stay in the workspace, each on
    its side of the locus, the one of least detour (|a S| + |S b|) / |a b| + |t_s . g| / 9.81 m/s^2 (with
    gravity the criterion asks for an acceleration ~ t_s . g along t_s: where t_s is level it asks little)."""
    from plant import workspace
    curves = workspace.type2_locus(p, wm, n=400)
    pts = np.vstack(curves) if curves else np.zeros((0, 2))
    if len(pts) > 400:
        pts = pts[:: len(pts) // 400 + 1]
    mode_a = int(np.sign(pose_kappa(p, a, wm)))
    s = np.linspace(0.0, 1.0, 41)[1:-1, None]
    g = np.array([p.gx, p.gy])
    best, best_cost = None, np.inf
    for S in pts:
        try:
            _, t1, dg = pose_margins(p, S, wm)
        except kin.KinematicsError:
            continue
        if t1 < 2 * opts.type1_margin or dg < 2 * opts.degenerate_margin:
            continue
        seg1, seg2 = a + s * (S - a), S + s * (b - S)
        k1 = workspace.kappa_grid(p, seg1[:, 0], seg1[:, 1], wm)
        k2 = workspace.kappa_grid(p, seg2[:, 0], seg2[:, 1], wm)
        if not (np.all(np.sign(k1) == mode_a) and np.all(np.sign(k2) == -mode_a)):
            continue
        ts = kin.t_s(kin.A_r(p, kin.igm(p, S, wm), S))
        cost = (np.hypot(*(S - a)) + np.hypot(*(b - S))) / np.hypot(*(b - a)) + abs(float(ts @ g)) / 9.81
        if cost < best_cost:
            best, best_cost = S, cost
    if best is None:
        raise PlanningError(f"no crossing possible between ({a[0]:g}, {a[1]:g}) and ({b[0]:g}, {b[1]:g}) in "
                            f"working modes {wm}: no point of the Type 2 locus {2 * opts.type1_margin:g} from "
                            f"Type 1 and {2 * opts.degenerate_margin:g} l_d from the degenerate case is joined "
                            "to both by straight lines in the workspace; give a --via point on the locus")
    return project_to_locus(p, best, wm)


# ---------------------------------------------------------------------------------------------- one move

@dataclass
class _Move:
    a: Vec
    b: Vec
    t0: float
    points: list[Vec]  # initial crossing points (on the locus)
    fixed: bool  # the points are the user's (--via): x(t*) = S; else only kappa(x(t*)) = 0
    modes: list[int]  # assembly mode before each crossing


@dataclass
class _MoveResult:
    t: Vec  # node times (absolute)
    x: Vec
    v: Vec
    a: Vec
    jerk: Vec
    lam: Vec
    cross_idx: list[int]


def _initial_guess(mv: _Move, N: int, T: float) -> tuple[Vec, Vec, Vec, Vec, Vec]:
    """Node times, x, x', x'' of a smooth path through the points with a rest-to-rest quintic time law, and
    the phase durations that put the crossings on nodes."""
    pts = np.array([mv.a, *mv.points, mv.b])
    chord = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    L_ = chord[-1]
    path = interpolate.CubicSpline(chord / L_, pts, bc_type="natural") if len(pts) > 2 else None
    m = len(mv.points)
    law = lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5  # noqa: E731
    fr = [optimize.brentq(lambda u, f=f: law(u) - f, 0.0, 1.0) for f in chord[1:-1] / L_]
    bounds = np.concatenate(([0.0], fr, [1.0]))
    Tj = np.diff(bounds) * T
    u = np.concatenate([np.linspace(bounds[j], bounds[j + 1], N + 1)[:-1] for j in range(m + 1)] + [[1.0]])
    s = law(u)
    ds = (30 * u**2 - 60 * u**3 + 30 * u**4) / T
    dds = (60 * u - 180 * u**2 + 120 * u**3) / T**2
    if path is None:
        d = (pts[-1] - pts[0])
        x = pts[0] + s[:, None] * d
        x1, x2 = np.tile(d, (len(u), 1)), np.zeros((len(u), 2))
    else:
        x, x1, x2 = path(s), path(s, 1), path(s, 2)
    v = x1 * ds[:, None]
    a = x2 * ds[:, None] ** 2 + x1 * dds[:, None]
    return u * T, x, v, a, Tj


def _bend_towards_criterion(p: FiveBarParams, wm, criterion: str, t: Vec, x: Vec, v: Vec, a: Vec,
                            cross_idx: list[int], Tphase: Vec) -> None:
    """Give the initial guess, at each crossing, the least change of acceleration that meets the criterion
    (with gravity it can be ~g), spread over a bump that leaves x and x' at t* as they are (in place)."""
    for j, ci in enumerate(cross_idx):
        aff = dyn.wbd_affine(p, dyn.State.from_pose(p, x[ci], v[ci], wm))
        if criterion == "ts":
            ts = kin.t_s(aff.Ar)
            gv = aff.Wd.T @ ts
            da = -gv * float(ts @ aff.w_d(a[ci])) / float(gv @ gv)
        else:
            da = np.linalg.solve(aff.Wd, -aff.wd0) - a[ci]
        sig = min(0.05, 0.2 * float(min(Tphase[j], Tphase[j + 1])))
        u = (t - t[ci]) / sig
        e = np.exp(-u * u)
        x += (sig * sig * 0.5 * u * u * e)[:, None] * da
        v += (sig * (u - u ** 3) * e)[:, None] * da
        a += ((1 - 5 * u * u + 2 * u ** 4) * e)[:, None] * da


@dataclass
class _Programme:
    """A move's nonlinear programme, built once per robot, working modes, number of crossings and options."""

    solver: object
    K: int
    N: int
    P: int
    cross_idx: list[int]
    sizes: list[int]
    lbg: Vec
    ubg: Vec
    names: list[str]
    duration_row: int  # index of the row sum(T)


@functools.lru_cache(maxsize=16)
def _programme(p: FiveBarParams, wm: tuple[int, int], m: int, opts: PlanOptions, tau_max: float,
               band: float) -> _Programme:
    ca = _casadi()
    F = node_function(p, wm)
    P = m + 1
    N = opts.nodes_per_phase
    K = P * N + 1
    cross_idx_set = set((j + 1) * N for j in range(m))
    S = getattr(ca, SYMBOLS)
    Xs, Vs, As, Ls = (S.sym(n, 2, K) for n in "xval")
    Js = S.sym("j", 2, K - 1)
    Ts = S.sym("T", P)
    w_syms = [ca.vec(Xs), ca.vec(Vs), ca.vec(As), ca.vec(Js), ca.vec(Ls), Ts]
    # parameters: the assembly mode on each node's side, the mode before each crossing, t_s's side
    Pmode = S.sym("mode", K)
    Pcross = S.sym("cmode", max(m, 1))
    Psgn = S.sym("sgn", max(m, 1))
    inf = np.inf
    g, lbg, ubg, names = [], [], [], []

    def add(expr, lo, hi, name):
        expr = ca.vec(expr)
        n_ = expr.numel()
        g.append(expr)
        lbg.extend(np.broadcast_to(lo, (n_,)).tolist())
        ubg.extend(np.broadcast_to(hi, (n_,)).tolist())
        names.extend([name] * n_)

    h = ca.vertcat(*[Ts[j] / N for j in range(P) for _ in range(N)]).T  # 1 x (K-1)
    hh = ca.repmat(h, 2, 1)
    x0, v0, a0, j0 = Xs[:, :-1], Vs[:, :-1], As[:, :-1], Js
    add(Xs[:, 1:] - (x0 + hh * (v0 + hh * (a0 / 2 + hh * j0 / 6))), 0.0, 0.0, "continuity")
    add(Vs[:, 1:] - (v0 + hh * (a0 + hh * j0 / 2)), 0.0, 0.0, "continuity")
    add(As[:, 1:] - (a0 + hh * j0), 0.0, 0.0, "continuity")
    duration_row = len(lbg)
    add(ca.sum1(Ts), -inf, inf, "duration")  # bounds set per solve

    o = dict(zip(NODE_OUTPUTS, F.map(K)(Xs, Vs, As, Ls)))
    Flim = limit_function(p, wm)
    tau_lim = (1.0 - opts.tau_margin) * tau_max
    cross_idx = [(j + 1) * N for j in range(m)]
    regular = [k for k in range(K) if k not in cross_idx]
    no_dyn_at_cross = opts.criterion == "none"
    add(o["dyn"][:, regular], 0.0, 0.0, "dynamics")
    tau_nodes = [k for k in range(K) if not (no_dyn_at_cross and k in cross_idx)]
    add(o["tau"][:, tau_nodes], -tau_lim, tau_lim, "torque limit")
    add(o["type1"], opts.type1_margin, inf, "Type 1 margin")
    add(ca.sum1(Vs ** 2), 0.0, opts.max_speed ** 2, "path speed")
    add(o["degenerate"], opts.degenerate_margin ** 2, inf, "degenerate margin")
    # the side of the locus, on the nodes and at the quarter points of each interval (x of the cubic there):
    # kappa mode >= band tanh(kappa_rate |t - t*| / band), t* the nearest crossing. Away from the crossings
    # that is the law's singular band (with margin): inside it the paper's law removes the wrench along t_s
    # (eq. 6), its authority there, so a path that lingers in the band (with gravity along t_s) is dropped
    # across the locus by the closed loop; near t* it asks kappa to leave the locus at kappa_rate at least.
    z2 = ca.DM.zeros(2, K - 1)
    rate = opts.kappa_rate / band
    for frac in (0.25, 0.5, 0.75):
        hm = hh * frac
        xm = x0 + hm * (v0 + hm * (a0 / 2 + hm * j0 / 6))
        om = dict(zip(NODE_OUTPUTS, F.map(K - 1)(xm, z2, z2, z2)))
        if frac == 0.5:
            add(om["type1"], opts.type1_margin, inf, "Type 1 margin")
            add(om["degenerate"], opts.degenerate_margin ** 2, inf, "degenerate margin")
        off = np.array([min(abs(i + frac - c) for c in cross_idx_set) for i in range(K - 1)])
        add(ca.vec(om["kappa"]) * Pmode[:-1] - band * ca.tanh(rate * ca.DM(off) * ca.vec(h)), 0.0, inf,
            "side of the locus")
    offn = np.array([min(abs(k - c) for c in cross_idx_set) for k in regular])
    hn = ca.vec(ca.horzcat(h, h[-1]))  # a node's interval length (its own, the last node: the one before)
    add(ca.vec(o["kappa"][0, regular]) * Pmode[regular] - band * ca.tanh(rate * ca.DM(offn) * hn[regular]),
        0.0, inf, "side of the locus")
    for j, ci in enumerate(cross_idx):
        add(o["kappa"][ci], 0.0, 0.0, "crossing on the locus")
        # the jerk continuous through t*: lambda -> (t_s^T w_d)' / det(A_r)' has the same limit from both
        # sides, so the torque of eq. (4)/(9) does not jump at the crossing
        add(Js[:, ci] - Js[:, ci - 1], 0.0, 0.0, "continuity")
        if opts.criterion == "ts":
            add(o["crit_ts"][ci], 0.0, 0.0, "criterion")
        elif opts.criterion == "wd":
            add(o["w_d"][:, ci], 0.0, 0.0, "criterion")
        if not no_dyn_at_cross:
            add(o["dyn_along"][ci], 0.0, 0.0, "dynamics")
            add(Flim(Xs[:, ci], Vs[:, ci], As[:, ci], Js[:, ci], Ls[:, ci]), 0.0, 0.0, "dynamics")
        vc = Vs[:, ci]
        gk = o["grad_kappa"][:, ci]
        add(Pcross[j] * ca.dot(gk, vc) / ca.norm_2(gk), -inf, -opts.min_normal_speed, "transversality")
        sp2 = ca.dot(vc, vc)
        add(sp2, opts.speed_bounds[0] ** 2, opts.speed_bounds[1] ** 2, "crossing speed")
        add(Psgn[j] * ca.dot(o["t_s"][:, ci], vc) - opts.min_ts_cos * ca.sqrt(sp2 + 1e-12), 0.0, inf,
            "speed along t_s")

    hk = ca.horzcat(h, 0) + ca.horzcat(0, h)  # trapezoidal node weights
    jerk_term = ca.sum2(ca.sum1(Js ** 2) * h)
    if opts.objective == "effort":
        # |tau|^2 without the Coulomb term: fc tanh(q'/v_eps) squared is ~fc^2 whenever a joint moves,
        # whatever the path, and its steep tanh at joint reversals leaves IPOPT crawling for nothing;
        # the torque limits above take the whole torque.
        p0 = replace(p, leg1=replace(p.leg1, fc=0.0), leg2=replace(p.leg2, fc=0.0))
        tau0 = node_function(p0, wm).map(K)(Xs, Vs, As, Ls)[0]
        wts = np.ones(K)
        if no_dyn_at_cross:
            wts[cross_idx] = 0.0
        J = 0.5 * ca.sum2(ca.sum1(tau0 ** 2) * hk * ca.DM(wts).T) / tau_max ** 2 * 1e4 + 1e-6 * jerk_term
    elif opts.objective == "jerk":
        J = jerk_term
    else:
        J = ca.sum1(Ts) + 1e-7 * jerk_term
    nlp = {"x": ca.vertcat(*w_syms), "p": ca.vertcat(Pmode, Pcross, Psgn), "f": J, "g": ca.vertcat(*g)}
    solver = ca.nlpsol("plan", "ipopt", nlp, {**IPOPT_OPTIONS, "ipopt.max_iter": opts.max_iter})
    return _Programme(solver, K, N, P, cross_idx, [s.numel() for s in w_syms], np.array(lbg), np.array(ubg),
                      names, duration_row)


def _solve_move(p: FiveBarParams, mv: _Move, wm: tuple[int, int], opts: PlanOptions, tau_max: float, band: float,
                T_fixed: Vec | None = None, warm: dict | None = None) -> tuple[_MoveResult, dict, Vec, dict]:
    """One IPOPT solve of a move; returns the nodes, the solver's stats, the phase durations and the
    solution (for a warm start)."""
    m = len(mv.points)
    prog = _programme(p, wm, m, opts, tau_max, band)
    F = node_function(p, wm)
    K, N, P, cross_idx = prog.K, prog.N, prog.P, prog.cross_idx
    T_total = opts.move_time
    t_guess, xg, vg, ag, Tg = _initial_guess(mv, N, T_total)
    if warm is None and opts.criterion != "none":
        _bend_towards_criterion(p, wm, opts.criterion, t_guess, xg, vg, ag, cross_idx, Tg)
    inf = np.inf
    keys = "xvajlT"
    lbx = {n: np.full(sz, -inf) for n, sz in zip(keys, prog.sizes)}
    ubx = {n: np.full(sz, inf) for n, sz in zip(keys, prog.sizes)}
    for n_, val, idx in (("x", mv.a, 0), ("x", mv.b, K - 1), ("v", (0, 0), 0), ("v", (0, 0), K - 1),
                         ("a", (0, 0), 0), ("a", (0, 0), K - 1)):
        lbx[n_][2 * idx:2 * idx + 2] = val
        ubx[n_][2 * idx:2 * idx + 2] = val
    if mv.fixed:
        for ci, S in zip(cross_idx, mv.points):
            lbx["x"][2 * ci:2 * ci + 2] = S
            ubx["x"][2 * ci:2 * ci + 2] = S
    lbg, ubg = prog.lbg.copy(), prog.ubg.copy()
    if T_fixed is not None:
        lbx["T"][:] = ubx["T"][:] = T_fixed
    else:
        lbx["T"][:] = 0.08 * T_total
        ubx["T"][:] = T_total
        lbg[prog.duration_row] = opts.min_move_time if opts.objective == "time" else T_total
        ubg[prog.duration_row] = T_total
    if opts.criterion == "none":  # without the criterion lambda is unbounded at t*: it is not used there
        for ci in cross_idx:
            lbx["l"][2 * ci:2 * ci + 2] = ubx["l"][2 * ci:2 * ci + 2] = 0.0
    phase_of = np.minimum(np.arange(K) // N, P - 1)
    mode_of = np.array([mv.modes[j] if j < m else -mv.modes[-1] for j in phase_of], dtype=float)
    Fm = F.map(K)
    vals = dict(zip(NODE_OUTPUTS, (np.array(v) for v in Fm(xg.T, vg.T, ag.T, np.zeros((2, K))))))
    ts_g = vals["t_s"]
    sgn = [1.0 if ts_g[:, ci] @ vg[ci] >= 0 else -1.0 for ci in cross_idx]  # the initial guess's side of t_s
    pv = np.concatenate((mode_of, mv.modes or [1.0], sgn or [1.0]))
    if warm is not None:
        x_init = warm["x"]
    else:
        T_init = T_fixed if T_fixed is not None else Tg
        jg = np.diff(ag, axis=0) / np.diff(t_guess)[:, None]
        # the jerk continuous at t*, as the programme asks: the bend's finite differences jump there by
        # ~1e3 m/s^3 with gravity, which cost IPOPT hundreds of iterations in restoration (measured: sweep
        # robots 12 and 15, 406 and 444 iterations; 195 and 167 with the mean)
        for ci in cross_idx:
            jg[ci - 1] = jg[ci] = 0.5 * (jg[ci - 1] + jg[ci])
        wd = -vals["dyn"]  # dyn = A_r^T 0 - w_d
        lam0 = np.zeros((2, K))
        for k in range(K):  # least squares of A_r^T lambda = w_d at each node
            Ar = kin.A_r(p, kin.igm(p, xg[k], wm), xg[k])
            lam0[:, k] = np.linalg.lstsq(Ar.T, wd[:, k], rcond=1e-3)[0]
        x_init = np.concatenate([xg.ravel(), vg.ravel(), ag.ravel(), jg.ravel(), lam0.ravel(order="F"), T_init])
    lb = np.concatenate([lbx[n] for n in keys])
    ub = np.concatenate([ubx[n] for n in keys])
    x_init = np.clip(x_init, lb, ub)
    sol = prog.solver(x0=x_init, lbx=lb, ubx=ub, lbg=lbg, ubg=ubg, p=pv,
                      **({"lam_x0": warm["lam_x"], "lam_g0": warm["lam_g"]} if warm else {}))
    stats = prog.solver.stats()
    wsol = np.array(sol["x"]).ravel()
    gval = np.array(sol["g"]).ravel()
    parts = np.split(wsol, np.cumsum(prog.sizes)[:-1])
    Xn, Vn, An = (parts[i].reshape(K, 2) for i in range(3))
    Jn = parts[3].reshape(K - 1, 2)
    Ln = parts[4].reshape(K, 2)
    Tn = parts[5]
    tn = mv.t0 + np.concatenate(([0.0], np.cumsum(np.repeat(Tn / N, N))))
    viol = _violations(gval, lbg, ubg, prog.names)
    tau = np.array(Fm(Xn.T, Vn.T, An.T, Ln.T)[0]).T
    info = {"violations": viol, "tau": tau, "success": bool(stats.get("success")),
            "status": stats.get("return_status"), "iterations": stats.get("iter_count")}
    res = _MoveResult(tn, Xn, Vn, An, Jn, Ln, cross_idx)
    return res, info, Tn, {"x": wsol, "lam_x": np.array(sol["lam_x"]).ravel(),
                           "lam_g": np.array(sol["lam_g"]).ravel()}


def _violations(g: Vec, lo: Vec, hi: Vec, names: list[str]) -> dict[str, float]:
    """Largest violation per constraint group."""
    v = np.maximum(lo - g, 0.0) + np.maximum(g - hi, 0.0)
    out: dict[str, float] = {}
    for n_, e in zip(names, v):
        out[n_] = max(out.get(n_, 0.0), float(e))
    return out


def _round_durations(T: Vec, dt: float, up: bool, criterion: str = "ts") -> Vec:
    """Phase durations as multiples of dt (keeping their sum's multiple when the sum is fixed). Without a
    criterion (``none``) the crossing instants stay where they are (nothing to sample exactly there)."""
    if criterion == "none" and not up:
        return T * (round(float(np.sum(T)) / dt) * dt / float(np.sum(T)))
    if up:
        return np.ceil(T / dt - 1e-9) * dt
    c = np.round(np.cumsum(T) / dt)
    return np.diff(np.concatenate(([0.0], c))) * dt


def _plan_move(p, mv: _Move, wm, opts: PlanOptions, tau_max: float, eps: float) -> _MoveResult:
    """Two solves: the phase durations free, then rounded onto the output grid and fixed (warm start)."""
    where = f"move ({mv.a[0]:g}, {mv.a[1]:g}) -> ({mv.b[0]:g}, {mv.b[1]:g})"
    T_fixed = None
    if not opts.optimise:
        _, _, _, _, Tg = _initial_guess(mv, opts.nodes_per_phase, opts.move_time)
        T_fixed = _round_durations(Tg, opts.grid_dt, up=False, criterion=opts.criterion)
    band = opts.band_margin * eps
    res, info, Tn, warm = _solve_move(p, mv, wm, opts, tau_max, band, T_fixed=T_fixed)
    if info["success"]:
        T2 = T_fixed if T_fixed is not None else _round_durations(Tn, opts.grid_dt, up=opts.objective == "time",
                                                                 criterion=opts.criterion)
        res, info, Tn, _ = _solve_move(p, mv, wm, opts, tau_max, band, T_fixed=T2, warm=warm)
    if not info["success"]:
        # is it the actuators? the same request without the torque limit says what it needs
        r2, i2, _, _ = _solve_move(p, mv, wm, opts, 1e6 * tau_max, band, T_fixed=T_fixed)
        peak = float(np.max(np.abs(i2["tau"])))
        if i2["success"] and peak > (1.0 - opts.tau_margin) * tau_max:
            k = int(np.argmax(np.abs(i2["tau"]).max(axis=1)))
            at = " at the crossing" if k in r2.cross_idx else f" at t = {r2.t[k]:.3f} s"
            raise PlanningError(f"{where}: torque limit{at}: needs {peak:.3g} N m, tau_max {tau_max:g} N m "
                                f"(planned within {1 - opts.tau_margin:g} tau_max, headroom for the feedback; "
                                "the path planned without the limit); lengthen move_time or lighten the payload")
        raise PlanningError(f"{where}: {_binding(info, res, opts, tau_max)}")
    _check_move(p, res, mv, wm, opts, tau_max, eps, where)
    return res


def _binding(info: dict, res: _MoveResult, opts: PlanOptions, tau_max: float) -> str:
    """The constraint the solver could not meet, with its numbers."""
    viol = {k: v for k, v in info["violations"].items() if v > 1e-6}
    status = info["status"]
    if not viol:
        return f"the optimiser stopped without converging ({status}, {info['iterations']} iterations)"
    # the torque first: when the actuators cannot do it, the other constraints give way in the solver's
    # best point and would be blamed instead
    name = "torque limit" if "torque limit" in viol else max(viol, key=lambda k: viol[k] / _scale_of(k, tau_max))
    if name == "torque limit":
        tau = np.abs(info["tau"])
        k = int(np.argmax(tau.max(axis=1)))
        where = " at the crossing" if k in res.cross_idx else f" at t = {res.t[k]:.3f} s"
        return (f"torque limit{where}: needs {tau[k].max():.3g} N m, tau_max {tau_max:g} N m "
                f"(with margin {opts.tau_margin:g}); lengthen move_time or lighten the payload ({status})")
    return (f"constraint '{name}' cannot be met: violated by {viol[name]:.3g} at the optimiser's best point "
            f"({status}); {_hint(name, opts)}")


def _scale_of(name: str, tau_max: float) -> float:
    return {"torque limit": tau_max, "crossing speed": 1e-2, "criterion": 1.0}.get(name, 1.0)


def _hint(name: str, opts: PlanOptions) -> str:
    return {"Type 1 margin": f"margin |sin(p_i - q_i1)| >= {opts.type1_margin:g}; move the points away from "
                             "the workspace boundary",
            "degenerate margin": f"elbows must stay {opts.degenerate_margin:g} l_d apart",
            "side of the locus": "the path would cross the Type 2 locus elsewhere; choose other crossing points",
            "crossing speed": f"crossing speed must be in {opts.speed_bounds} m/s",
            "duration": f"move duration bounds [{opts.min_move_time:g}, {opts.move_time:g}] s",
            }.get(name, "choose other points or a longer move_time")


def _check_move(p, res: _MoveResult, mv: _Move, wm, opts: PlanOptions, tau_max: float, eps: float,
                where: str) -> None:
    """The numeric model's check of the solved move (eq. 9 torque, kappa's sign, margins) on a grid
    ``check_refine`` times finer than the nodes."""
    r = opts.check_refine
    tt = np.concatenate([np.linspace(res.t[i], res.t[i + 1], r + 1)[:-1] for i in range(len(res.t) - 1)]
                        + [res.t[-1:]])
    seg = Trajectory(res.t - res.t[0], res.x, res.v, res.a, res.jerk, (), p.name, wm, opts.criterion,
                     mv.a, mv.b, 1)
    x, v, a = seg.sample(tt - res.t[0])
    k, t1, dg = path_measures(p, x, wm)
    if not np.all(np.isfinite(k)):
        bad = tt[~np.isfinite(k)][0]
        raise PlanningError(f"{where}: the path leaves the workspace of working modes {wm} at t = {bad:.3f} s")
    from plant import workspace
    tk = np.linspace(res.t[0], res.t[-1], 50 * (len(res.t) - 1) + 1)  # kappa's sign, 50 per interval
    xk = seg.sample(tk - res.t[0])[0]
    n = sign_changes(workspace.kappa_grid(p, xk[:, 0], xk[:, 1], wm))
    if n != len(mv.points):
        raise PlanningError(f"{where}: the optimised path crosses the Type 2 locus {n} times instead of "
                            f"{len(mv.points)} between the nodes; raise nodes_per_phase")
    if np.min(t1) < 0.9 * opts.type1_margin:
        raise PlanningError(f"{where}: Type 1 margin between the nodes: |sin(p_i - q_i1)| = {np.min(t1):.3g} "
                            f"(margin {opts.type1_margin:g})")
    if np.min(dg) < 0.9 * opts.degenerate_margin:
        raise PlanningError(f"{where}: degenerate margin between the nodes: elbows {np.min(dg):.3g} l_d apart "
                            f"(margin {opts.degenerate_margin:g})")
    tau = feedforward_eq9(p, x, v, a, wm, eps)
    peak = np.abs(tau).max(axis=1)
    i = int(np.argmax(peak))
    if peak[i] > tau_max:
        raise PlanningError(f"{where}: torque limit at t = {tt[i]:.3f} s: eq. (9) needs {peak[i]:.3g} N m, "
                            f"tau_max {tau_max:g} N m; lengthen move_time or lighten the payload")


# ---------------------------------------------------------------------------------------------- planning

def plan(pset: ParameterSet | FiveBarParams | str, start: Sequence[float], goal: Sequence[float],
         working_modes: tuple[int, int] = DEFAULT_WORKING_MODES, via: Iterable[Sequence[float]] | None = None,
         return_trip: bool = False, options: PlanOptions | None = None,
         via_back: Iterable[Sequence[float]] | None = None, **overrides) -> Trajectory:
    """Plan start -> goal (-> start) crossing the Type 2 locus (at the via points if given; else where the
    optimiser chooses, starting from where the line meets the locus).

    The way back crosses at ``via_back`` if given, else at the same points in reverse order (or, without via
    points, wherever the optimiser chooses). The criterion of ``options.criterion`` holds exactly at every
    crossing. PlanningError says which request cannot be met and why.
    """
    opts = replace(options or PlanOptions(), **overrides)
    if opts.criterion not in CRITERIA:
        raise PlanningError(f"criterion '{opts.criterion}' unknown (choose one of {', '.join(CRITERIA)})")
    if opts.objective not in OBJECTIVES:
        raise PlanningError(f"objective '{opts.objective}' unknown (choose one of {', '.join(OBJECTIVES)})")
    for name in ("move_time", "rest_start", "rest_mid", "rest_end"):
        val = getattr(opts, name)
        if not (math.isfinite(val) and val >= 0) or abs(val / opts.grid_dt - round(val / opts.grid_dt)) > 1e-6:
            raise PlanningError(f"{name} = {val:g} s must be a non-negative multiple of the grid step "
                                f"{opts.grid_dt:g} s")
    if opts.move_time <= 0:
        raise PlanningError(f"move_time = {opts.move_time:g} s must be positive")
    p, tau_max, eps, name = _resolve(pset, opts)
    robot = resolve(pset)  # what the sidecar records (a bare model gets the shipped set's other settings)
    wm = tuple(int(w) for w in working_modes)
    if any(w not in (1, -1) for w in wm):
        raise PlanningError(f"working modes {wm} must be +1 or -1 each")
    a = np.asarray(start, float)
    b = np.asarray(goal, float)
    mode_a = _check_pose(p, a, wm, "start", opts, eps)
    mode_b = _check_pose(p, b, wm, "goal", opts, eps)
    via = [tuple(s) for s in via] if via else []
    if via:
        points = [_via_point(p, s, wm, opts) for s in via]
    else:
        if mode_a == mode_b:
            raise PlanningError(
                f"no crossing possible between start ({a[0]:g}, {a[1]:g}) and goal ({b[0]:g}, {b[1]:g}) in "
                f"working modes {wm}: both are in assembly mode {mode_a:+d}, so a path between them crosses "
                "the Type 2 locus an even number of times; give the crossing points with --via")
        points = [_choose_crossing(p, a, b, wm, opts)]
    if mode_a * (-1) ** len(points) != mode_b:
        raise PlanningError(
            f"{len(points)} crossing(s) cannot lead from assembly mode {mode_a:+d} at the start to {mode_b:+d} "
            f"at the goal: each crossing changes the assembly mode, so the number must be "
            f"{'odd' if mode_a != mode_b else 'even'}")
    modes = [mode_a * (-1) ** k for k in range(len(points))]
    back_points, back_fixed = points[::-1], bool(via)
    if via_back:
        if not return_trip:
            raise PlanningError("via_back (crossing points of the way back) needs a return trip")
        back_points, back_fixed = [_via_point(p, s, wm, opts) for s in via_back], True
        if mode_b * (-1) ** len(back_points) != mode_a:
            raise PlanningError(
                f"{len(back_points)} crossing(s) on the way back cannot lead from assembly mode {mode_b:+d} at "
                f"the goal to {mode_a:+d} at the start: the number must be {'odd' if mode_a != mode_b else 'even'}")

    moves = [(a, b, points, modes, bool(via))]
    if return_trip:
        moves.append((b, a, back_points, [mode_b * (-1) ** k for k in range(len(back_points))], back_fixed))
    knots = [np.array([0.0])]
    X, V, A, Jk = [a[None, :]], [np.zeros((1, 2))], [np.zeros((1, 2))], []
    crossings: list[Crossing] = []
    nodes = []
    t = 0.0

    def rest(x, T):
        nonlocal t
        if T <= 0:
            return
        t += T
        knots.append(np.array([t]))
        X.append(np.asarray(x)[None, :])
        V.append(np.zeros((1, 2)))
        A.append(np.zeros((1, 2)))
        Jk.append(np.zeros((1, 2)))

    rest(a, opts.rest_start)
    for j, (ma, mb, pts, mds, fixed) in enumerate(moves):
        mv = _Move(ma, mb, t, list(pts), fixed, list(mds))
        res = _plan_move(p, mv, wm, opts, tau_max, eps)
        knots.append(res.t[1:])
        X.append(res.x[1:])
        V.append(res.v[1:])
        A.append(res.a[1:])
        Jk.append(res.jerk)
        nodes.append(res.t)
        F = node_function(p, wm)
        for ci, md in zip(res.cross_idx, mds):
            xs, vs = res.x[ci], res.v[ci]
            ar = kin.A_r(p, kin.igm(p, xs, wm), xs)
            nrm = np.array(F(xs, vs, res.a[ci], res.lam[ci])[NODE_OUTPUTS.index("grad_kappa")]).ravel()
            crossings.append(Crossing(float(res.t[ci]), xs.copy(), vs.copy(), kin.t_s(ar),
                                      nrm / float(np.hypot(*nrm)), md, -md))
        t = float(res.t[-1])
        rest(mb, opts.rest_mid if (return_trip and j == 0) else opts.rest_end)
    kn = np.concatenate(knots)
    # durations are multiples of grid_dt: remove the rounding noise of the sums
    kn = np.where(np.abs(kn / opts.grid_dt - np.round(kn / opts.grid_dt)) < 1e-6,
                  np.round(kn / opts.grid_dt) * opts.grid_dt, kn)
    return Trajectory(kn, np.vstack(X), np.vstack(V), np.vstack(A), np.vstack(Jk), tuple(crossings), name, wm,
                      opts.criterion, a, b, mode_a, return_trip, opts.objective, np.concatenate(nodes), robot)


def default_request(set_name: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(start, goal) of a parameter set's default crossing."""
    return DEFAULT_REQUESTS.get(set_name, (DEFAULT_START, DEFAULT_GOAL))


@functools.lru_cache(maxsize=8)
def default_trajectory(criterion: str = "ts", set_name: str = "dextar_like") -> Trajectory:
    """The shipped demonstration of a parameter set: elbows out, A -> B -> A crossing the locus twice (cached)."""
    start, goal = default_request(set_name)
    return plan(set_name, start, goal, DEFAULT_WORKING_MODES, return_trip=True, criterion=criterion)


__all__ = ["PlanningError", "PlanOptions", "Crossing", "Trajectory", "plan", "default_trajectory",
           "default_request", "node_function", "feedforward_eq9", "feedforward_eq4", "feedforward", "path_measures",
           "pose_kappa", "pose_margins", "locus_normal", "project_to_locus", "crossings_on_segment",
           "sign_changes", "DEFAULT_WORKING_MODES", "DEFAULT_START", "DEFAULT_GOAL", "CRITERIA", "OBJECTIVES"]
