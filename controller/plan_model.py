"""The planner's model on symbols: the node quantities of the NLP (torque, loop-closure residual, kappa, margins,
criterion) and the limit equation at a crossing, as CasADi functions built by running plant.dynamics on
symbols; and through them the feed-forward torques of eqs. (9) and (4) along sampled paths, at the NLP's speed
(plant.feedforward has the same numbers from plant.dynamics, sample by sample)."""

from __future__ import annotations

import functools

import numpy as np

from fivebar.controller.symbolic import Sym, casadi
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray


IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-9,
                 "ipopt.constr_viol_tol": 1e-10, "ipopt.acceptable_tol": 1e-7, "ipopt.mu_strategy": "adaptive",
                 "error_on_fail": False, "show_eval_warnings": False}

# MX: the programme a graph of the node functions mapped over the nodes, each map with only the outputs it uses,
# so CasADi differentiates the small SX node functions once (nlpsol builds in ~0.1 s) instead of the whole
# expanded SX programme (~1.3 s: a Hessian of the Lagrangian of 0.8M instructions); an iteration costs ~1.5x
# SX's, the same plans to round-off (docs/performance.md, issue 27)
SYMBOLS = "MX"
# the mapped node functions' derivatives through their full Jacobian (jac_penalty 0) rather than direction by
# direction: measured ~20 % less CPU per plan on the default request and sweep robots 12 and 15
JAC_OPTIONS: dict = {"jac_penalty": 0}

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
    ca = casadi()
    X, V, A, L = (ca.SX.sym(n, 2) for n in "xval")

    def w(S):
        return np.array([Sym(S[0]), Sym(S[1])], dtype=object)

    def un(arr):
        return ca.vertcat(*[Sym.v(e) for e in np.ravel(arr)])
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
    kap = Sym.v(k)
    gk = ca.gradient(kap, X)
    outs = [un(tau), un(res), kap, ca.vertcat(working_modes[0] * Sym.v(s1), working_modes[1] * Sym.v(s2)),
            Sym.v((de @ de) / (ld * ld)), Sym.v(n1 @ wd), un(wd), Sym.v(u1 @ res),
            Sym.v(lam @ z) / p.leg1.ld ** 2, gk, un(n1)]
    return ca.Function("fivebar_node", [X, V, A, L], outs, ["x", "v", "a", "lam"], list(NODE_OUTPUTS))


@functools.lru_cache(maxsize=64)
def node_outputs_function(p: FiveBarParams, working_modes: tuple[int, int], outputs: tuple[str, ...],
                          pose_only: bool = False):
    """node_function with only ``outputs`` (names of NODE_OUTPUTS), of (x, v, a, lambda) or, with ``pose_only``,
    of x alone (v, a, lambda zero: kappa and the margins). The programme maps these over its nodes: CasADi's
    derivatives of a mapped function carry all of its outputs, so each map gets only the outputs it uses."""
    ca = casadi()
    X, V, A, L = (ca.SX.sym(n, 2) for n in "xval")
    z = ca.SX.zeros(2)
    o = dict(zip(NODE_OUTPUTS, node_function(p, working_modes)(X, z, z, z) if pose_only
                 else node_function(p, working_modes)(X, V, A, L)))
    args, names = ([X], ["x"]) if pose_only else ([X, V, A, L], ["x", "v", "a", "lam"])
    return ca.Function("fivebar_" + "_".join(outputs), args, [o[k] for k in outputs], names, list(outputs),
                       JAC_OPTIONS)


@functools.lru_cache(maxsize=32)
def limit_function(p: FiveBarParams, working_modes: tuple[int, int]):
    """CasADi function (x, v, a, jerk, lambda) -> n(p1)^T (d/dt(A_r)^T lambda - d/dt w_d).

    On the locus n(p1)^T A_r^T = 0, so differentiating n(p1)^T (A_r^T lambda - w_d) = 0 (which holds on both
    sides of t*) along the motion leaves this: zero for the lambda that is the limit of A_r^-T w_d at t*,
    i.e. the multipliers (and torque) the robot really needs there, not an arbitrary solution of the
    singular system."""
    ca = casadi()
    F = node_function(p, working_modes)
    X, V, A, Jk, L = (ca.SX.sym(n, 2) for n in ("x", "v", "a", "j", "l"))
    o = dict(zip(NODE_OUTPUTS, F(X, V, A, L)))
    res = o["dyn"]  # A_r^T lambda - w_d
    dres = ca.jtimes(res, X, V) + ca.jtimes(res, V, A) + ca.jtimes(res, A, Jk)  # lambda held
    return ca.Function("fivebar_limit", [X, V, A, Jk, L], [ca.dot(o["t_s"], dres)])


def feedforward(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int],
                eps_sing: float) -> tuple[Vec, Vec]:
    """(eq. 9, eq. 4) feed-forward torques along sampled x, x', x'', shape (N, 2) each: feedforward_eq9 and
    feedforward_eq4's numbers (tests: to round-off) at the NLP's speed. The model is node_function (plant.dynamics
    run on symbols), mapped over the samples: at lambda = 0 it gives w_b (tau) and -w_d (dyn), at lambda = e_j
    the columns of A_r^T and -B^T, since both are affine in lambda; eq. (9)'s closed forms are plant.dynamics'
    (solve_eq9_stack: solve_eq9 on the whole stack), eq. (4)'s 2x2 solves one batched numpy solve."""
    N = len(x)
    used = ("tau", "dyn", "kappa")
    F = node_outputs_function(p, tuple(working_modes), used).map(N)
    X, V, A = (np.ascontiguousarray(np.asarray(m, dtype=float).T) for m in (x, v, a))
    outs = [dict(zip(used, (np.asarray(o) for o in F(X, V, A, np.array(lam).reshape(2, 1)))))
            for lam in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))]
    wb, wd, kappa = outs[0]["tau"].T, -outs[0]["dyn"].T, outs[0]["kappa"].ravel()
    ArT = np.stack([outs[j]["dyn"].T + wd for j in (1, 2)], axis=2)  # (N, 2, 2): column j of A_r^T
    Bd = np.stack([wb[:, j] - outs[j + 1]["tau"].T[:, j] for j in (0, 1)], axis=1)  # B's diagonal
    tau9 = dyn.solve_eq9_stack(ArT, Bd, wb, wd, kappa, eps_sing)
    tau4 = np.full((N, 2), np.nan)
    ok = np.abs(kappa) >= 1e-9  # as feedforward_eq4: rounding noise over rounding noise below
    if np.any(ok):
        tau4[ok] = wb[ok] - Bd[ok] * np.linalg.solve(ArT[ok], wd[ok][..., None])[..., 0]
    return tau9, tau4


__all__ = ["IPOPT_OPTIONS", "SYMBOLS", "NODE_OUTPUTS", "node_function", "limit_function", "feedforward"]
