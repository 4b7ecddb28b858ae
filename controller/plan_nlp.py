"""One move of the planner as a nonlinear programme (the transcription the planner's docstring describes): the
initial guess, the CasADi/IPOPT programme over the nodes, its two solves (durations free, then rounded onto the
output grid) and the numeric check of the result with the plant's model."""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from fivebar.plant.pose_measures import path_measures, sign_changes
from fivebar.controller.plan_hints import binding, violations
from fivebar.controller import plan_model
from fivebar.controller.plan_model import (IPOPT_OPTIONS, NODE_OUTPUTS, feedforward, limit_function, node_function,
                                            node_outputs_function)
from fivebar.controller.plan_types import PlanningError, PlanOptions, Trajectory
from fivebar.controller.symbolic import casadi
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray


@dataclass
class Move:
    a: Vec
    b: Vec
    t0: float
    points: list[Vec]  # initial crossing points (on the locus)
    fixed: bool  # the points are the user's (--via): x(t*) = S; else only kappa(x(t*)) = 0
    modes: list[int]  # assembly mode before each crossing


@dataclass
class MoveResult:
    t: Vec  # node times (absolute)
    x: Vec
    v: Vec
    a: Vec
    jerk: Vec
    lam: Vec
    cross_idx: list[int]


def _increasing_root(f, y: float) -> float:
    """u in [0, 1] with f(u) = y, f increasing on [0, 1] with f(0) <= y <= f(1): bisection to the last bit (the
    initial guess's crossing fractions; scipy.optimize is not imported for it)."""
    lo, hi = 0.0, 1.0
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if f(mid) < y:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _natural_spline(t: Vec, y: Vec):
    """The natural cubic spline through (t_i, y_i) (n >= 3 knots, y (n, d)): a function of s (k,) returning its
    value, first and second derivatives, each (k, d) (scipy's CubicSpline(bc_type="natural") to round-off; tests)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    n = len(t)
    h = np.diff(t)
    A = np.zeros((n, n))
    rhs = np.zeros_like(y)
    A[0, 0] = A[-1, -1] = 1.0  # natural: y'' = 0 at both ends
    for i in range(1, n - 1):
        A[i, i - 1:i + 2] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
        rhs[i] = 6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
    M = np.linalg.solve(A, rhs)  # second derivatives at the knots

    def ev(s):
        s = np.asarray(s, float)
        i = np.clip(np.searchsorted(t, s, side="right") - 1, 0, n - 2)
        hi = h[i][:, None]
        a, b = (t[i + 1] - s)[:, None], (s - t[i])[:, None]
        c0, c1 = y[i] / hi - M[i] * hi / 6.0, y[i + 1] / hi - M[i + 1] * hi / 6.0
        val = (M[i] * a ** 3 + M[i + 1] * b ** 3) / (6.0 * hi) + c0 * a + c1 * b
        d1 = (M[i + 1] * b ** 2 - M[i] * a ** 2) / (2.0 * hi) - c0 + c1
        d2 = (M[i] * a + M[i + 1] * b) / hi
        return val, d1, d2
    return ev


def _initial_guess(mv: Move, N: int, T: float) -> tuple[Vec, Vec, Vec, Vec, Vec]:
    """Node times, x, x', x'' of a smooth path through the points with a rest-to-rest quintic time law, and
    the phase durations that put the crossings on nodes."""
    pts = np.array([mv.a, *mv.points, mv.b])
    chord = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))))
    L_ = chord[-1]
    path = _natural_spline(chord / L_, pts) if len(pts) > 2 else None
    m = len(mv.points)
    law = lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5  # noqa: E731
    fr = [_increasing_root(law, f) for f in chord[1:-1] / L_]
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
        x, x1, x2 = path(s)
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
    ca = casadi()
    F = node_function(p, wm)
    P = m + 1
    N = opts.nodes_per_phase
    K = P * N + 1
    cross_idx_set = set((j + 1) * N for j in range(m))
    S = getattr(ca, plan_model.SYMBOLS)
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

    h = ca.reshape(ca.repmat(Ts.T / N, N, 1), 1, K - 1)  # 1 x (K-1): each phase's T / N, N times
    hh = ca.repmat(h, 2, 1)
    x0, v0, a0, j0 = Xs[:, :-1], Vs[:, :-1], As[:, :-1], Js
    add(Xs[:, 1:] - (x0 + hh * (v0 + hh * (a0 / 2 + hh * j0 / 6))), 0.0, 0.0, "continuity")
    add(Vs[:, 1:] - (v0 + hh * (a0 + hh * j0 / 2)), 0.0, 0.0, "continuity")
    add(As[:, 1:] - (a0 + hh * j0), 0.0, 0.0, "continuity")
    duration_row = len(lbg)
    add(ca.sum1(Ts), -inf, inf, "duration")  # bounds set per solve

    core = ("tau", "dyn", "kappa", "type1", "degenerate")
    o = dict(zip(core, node_outputs_function(p, wm, core).map(K)(Xs, Vs, As, Ls)))
    Flim = limit_function(p, wm)
    tau_lim = (1.0 - opts.tau_margin) * tau_max
    cross_idx = [(j + 1) * N for j in range(m)]
    at = {ci: dict(zip(NODE_OUTPUTS, F(Xs[:, ci], Vs[:, ci], As[:, ci], Ls[:, ci])))  # the crossings' own
          for ci in cross_idx}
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
    Fpose = node_outputs_function(p, wm, ("kappa", "type1", "degenerate"), pose_only=True).map(K - 1)
    rate = opts.kappa_rate / band
    for frac in (0.25, 0.5, 0.75):
        hm = hh * frac
        xm = x0 + hm * (v0 + hm * (a0 / 2 + hm * j0 / 6))
        om = dict(zip(("kappa", "type1", "degenerate"), Fpose(xm)))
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
            add(at[ci]["crit_ts"], 0.0, 0.0, "criterion")
        elif opts.criterion == "wd":
            add(at[ci]["w_d"], 0.0, 0.0, "criterion")
        if not no_dyn_at_cross:
            add(at[ci]["dyn_along"], 0.0, 0.0, "dynamics")
            add(Flim(Xs[:, ci], Vs[:, ci], As[:, ci], Js[:, ci], Ls[:, ci]), 0.0, 0.0, "dynamics")
        vc = Vs[:, ci]
        gk = at[ci]["grad_kappa"]
        add(Pcross[j] * ca.dot(gk, vc) / ca.norm_2(gk), -inf, -opts.min_normal_speed, "transversality")
        sp2 = ca.dot(vc, vc)
        add(sp2, opts.speed_bounds[0] ** 2, opts.speed_bounds[1] ** 2, "crossing speed")
        add(Psgn[j] * ca.dot(at[ci]["t_s"], vc) - opts.min_ts_cos * ca.sqrt(sp2 + 1e-12), 0.0, inf,
            "speed along t_s")

    hk = ca.horzcat(h, 0) + ca.horzcat(0, h)  # trapezoidal node weights
    jerk_term = ca.sum2(ca.sum1(Js ** 2) * h)
    if opts.objective == "effort":
        # |tau|^2 without the Coulomb term: fc tanh(q'/v_eps) squared is ~fc^2 whenever a joint moves,
        # whatever the path, and its steep tanh at joint reversals leaves IPOPT crawling for nothing;
        # the torque limits above take the whole torque.
        p0 = replace(p, leg1=replace(p.leg1, fc=0.0), leg2=replace(p.leg2, fc=0.0))
        tau0 = node_outputs_function(p0, wm, ("tau",)).map(K)(Xs, Vs, As, Ls)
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


def _solve_move(p: FiveBarParams, mv: Move, wm: tuple[int, int], opts: PlanOptions, tau_max: float, band: float,
                T_fixed: Vec | None = None, warm: dict | None = None) -> tuple[MoveResult, dict, Vec, dict]:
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
    viol = violations(gval, lbg, ubg, prog.names)
    tau = np.array(Fm(Xn.T, Vn.T, An.T, Ln.T)[0]).T
    info = {"violations": viol, "tau": tau, "success": bool(stats.get("success")),
            "status": stats.get("return_status"), "iterations": stats.get("iter_count")}
    res = MoveResult(tn, Xn, Vn, An, Jn, Ln, cross_idx)
    return res, info, Tn, {"x": wsol, "lam_x": np.array(sol["lam_x"]).ravel(),
                           "lam_g": np.array(sol["lam_g"]).ravel()}


def _round_durations(T: Vec, dt: float, up: bool, criterion: str = "ts") -> Vec:
    """Phase durations as multiples of dt (keeping their sum's multiple when the sum is fixed). Without a
    criterion (``none``) the crossing instants stay where they are (nothing to sample exactly there)."""
    if criterion == "none" and not up:
        return T * (round(float(np.sum(T)) / dt) * dt / float(np.sum(T)))
    if up:
        return np.ceil(T / dt - 1e-9) * dt
    c = np.round(np.cumsum(T) / dt)
    return np.diff(np.concatenate(([0.0], c))) * dt


def plan_move(p, mv: Move, wm, opts: PlanOptions, tau_max: float, eps: float) -> MoveResult:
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
        raise PlanningError(f"{where}: {binding(info, res, opts, tau_max)}")
    _check_move(p, res, mv, wm, opts, tau_max, eps, where)
    return res


def _check_move(p, res: MoveResult, mv: Move, wm, opts: PlanOptions, tau_max: float, eps: float,
                where: str) -> None:
    """The check of the solved move (eq. 9 torque, kappa's sign, margins) on a grid ``check_refine`` times finer
    than the nodes: kappa and the margins by the numeric model, eq. (9) by plan_model.feedforward (the model
    mapped over the samples: plant.feedforward's numbers to round-off, ~20x faster)."""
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
    from fivebar.plant import workspace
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
    tau = feedforward(p, x, v, a, wm, eps)[0]  # eq. (9) by the mapped model (plant.feedforward's to round-off)
    peak = np.abs(tau).max(axis=1)
    i = int(np.argmax(peak))
    if peak[i] > tau_max:
        raise PlanningError(f"{where}: torque limit at t = {tt[i]:.3f} s: eq. (9) needs {peak[i]:.3g} N m, "
                            f"tau_max {tau_max:g} N m; lengthen move_time or lighten the payload")


# ---------------------------------------------------------------------------------------------- planning


__all__ = ["Move", "MoveResult", "plan_move"]
