"""plant.dynamics: the paper's IDM, eq. (4) and eq. (9), near and at a Type 2 singularity.

Set-up: a point S on the Type 2 locus of dextar_like (working modes -1,+1), a crossing velocity, and paths
x(e) = S + e t_s that approach S from both assembly modes.
"""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.plant import workspace as ws

P = params.dextar_like()
WM = (-1, 1)
EPS_SING = 0.05


@pytest.fixture(scope="module")
def crossing():
    """S on the locus, t_s there, and a velocity crossing it at 0.08 m/s with a tangential component."""
    curve = ws.type2_locus(P, WM)[0]
    x_s = curve[len(curve) // 3]
    qa = kin.igm(P, x_s, WM)
    assert abs(kin.kappa(P, qa, x_s)) < 1e-12
    ts = kin.t_s(kin.A_r(P, qa, x_s))
    dx = 0.08 * ts + 0.05 * np.array([ts[1], -ts[0]])
    return x_s, ts, dx


def state_at(x, dx):
    return dyn.State.from_pose(P, x, dx, WM)


DDX0 = np.array([0.4, -1.1])  # violates the criterion at S
E_DIR = np.array([1.0, 0.3])  # direction along which the criterion is restored


def criterion_ddx(s):
    """x'' = DDX0 + alpha E_DIR with t_s^T w_d(x'') = 0 at this state (w_d kept in Im(A_r^T))."""
    a = dyn.wbd_affine(P, s)
    ts = kin.t_s(a.Ar)
    alpha = -(ts @ a.w_d(DDX0)) / (ts @ a.Wd @ E_DIR)
    return DDX0 + alpha * E_DIR


def test_eq9_equals_eq4_away_from_the_singularity():
    rng = np.random.default_rng(9)
    checked = 0
    while checked < 100:
        x = rng.uniform((-0.1, -0.15), (0.1, 0.15))
        if ws.type1_margin(P, x) < 0.005:
            continue
        wm = ws.WORKING_MODES[rng.integers(4)]
        s = dyn.State.from_pose(P, x, rng.normal(0, 0.3, 2), wm)
        if abs(kin.kappa(P, s.qa, x)) < EPS_SING or min(map(abs, kin.leg_type1_measures(P, s.qa, x))) < 0.05:
            continue
        ddx = rng.normal(0, 3.0, 2)
        t4 = dyn.idm_eq4(P, s, ddx)
        res = dyn.idm_eq9(P, s, ddx, EPS_SING)
        assert res.weight == 0.0
        np.testing.assert_allclose(res.tau, t4, rtol=1e-10, atol=1e-13)
        # the literal pseudo-inverse of eq. (9) is eq. (4) there as well (J_inv^T is invertible)
        np.testing.assert_allclose(dyn.idm_eq9_minnorm(P, s, ddx), t4, rtol=1e-8, atol=1e-12)
        checked += 1


def test_eq4_inverts_the_full_coordinate_forward_dynamics_with_friction():
    """x'' from the DAE under tau, fed to the paper's IDM in z, gives tau back (friction and all)."""
    rng = np.random.default_rng(10)
    pg = P.replace(**{"gravity.y": -9.81})
    for _ in range(50):
        x = rng.uniform((-0.05, 0.09), (0.05, 0.14))
        s = dyn.State.from_pose(pg, x, rng.normal(0, 0.3, 2), WM)
        q, dq = s.full(pg)
        tau = rng.normal(0, 0.3, 2)
        ddq, _ = dyn.forward_dynamics(pg, q, dq, tau)
        ddx = (pg.leg1.lp * (kin.n(q[0]) * ddq[0] - kin.u(q[0]) * dq[0] ** 2)
               + pg.leg1.ld * (kin.n(q[1]) * ddq[1] - kin.u(q[1]) * dq[1] ** 2))
        np.testing.assert_allclose(dyn.idm_eq4(pg, s, ddx), tau, rtol=1e-9, atol=1e-12)


def test_eq9_at_the_singularity_is_finite_and_the_limit_of_eq4_under_the_criterion(crossing):
    """At S with t_s^T w_d = 0, eq. (9) is finite and eq. (4) converges to it (linearly in the distance)
    along paths from both assembly modes on which w_d stays in Im(A_r^T) (the criterion at every point)."""
    x_s, ts, dx = crossing
    s_S = state_at(x_s, dx)
    ddx_S = criterion_ddx(s_S)
    res = dyn.idm_eq9(P, s_S, ddx_S, EPS_SING)
    assert abs(res.criterion) < 1e-12 and res.weight == 1.0
    assert np.all(np.isfinite(res.tau)) and np.abs(res.tau).max() < 1.0
    for side in (1, -1):
        errs, kappas = [], []
        for e in (1e-4, 1e-5, 1e-6):
            s = state_at(x_s + side * e * ts, dx)
            kappas.append(kin.kappa(P, s.qa, s.x))
            errs.append(np.abs(dyn.idm_eq4(P, s, criterion_ddx(s)) - res.tau).max())
        assert np.sign(kappas[0]) == side  # the path really comes from assembly mode `side`
        assert errs[-1] < 1e-6 * np.abs(res.tau).max() * 1e2
        # linear convergence: each decade in distance gives a decade in error
        assert 8.0 < errs[0] / errs[1] < 12.0 and 8.0 < errs[1] / errs[2] < 12.0


def test_minimum_norm_torque_satisfies_eq8_exactly_at_the_singularity(crossing):
    """tau = pinv(J_inv^T)(J_inv^T w_b + w_d) solves eq. (8) exactly when the criterion holds; so does the
    limit torque of eq. (9); the two differ only along ker(J_inv^T) and the literal one is the smaller."""
    x_s, ts, dx = crossing
    s_S = state_at(x_s, dx)
    ddx_S = criterion_ddx(s_S)
    a = dyn.wbd_affine(P, s_S)
    Jt = (-np.linalg.solve(a.B, a.Ar)).T
    rhs = Jt @ a.w_b(ddx_S) + a.w_d(ddx_S)
    tau_mn = dyn.idm_eq9_minnorm(P, s_S, ddx_S)
    tau_9 = dyn.idm_eq9(P, s_S, ddx_S, EPS_SING).tau
    scale = np.abs(rhs).max() + np.abs(Jt).max() * np.abs(tau_9).max()
    assert np.abs(Jt @ tau_mn - rhs).max() < 1e-14 * scale * 1e2
    assert np.abs(Jt @ tau_9 - rhs).max() < 1e-14 * scale * 1e2
    assert np.linalg.norm(tau_mn) <= np.linalg.norm(tau_9) + 1e-15
    # their difference lies in the kernel of J_inv^T
    diff = tau_9 - tau_mn
    assert np.abs(Jt @ diff).max() < 1e-12 * max(np.abs(diff).max(), 1e-30) * 1e3 + 1e-15
    # with the criterion violated eq. (8) has no solution: the residual is the criterion itself
    tau_bad = dyn.idm_eq9_minnorm(P, s_S, DDX0)
    resid = Jt @ tau_bad - (Jt @ a.w_b(DDX0) + a.w_d(DDX0))
    assert abs(abs(kin.t_s(a.Ar) @ resid) - abs(kin.t_s(a.Ar) @ a.w_d(DDX0))) < 1e-9
    assert abs(kin.t_s(a.Ar) @ a.w_d(DDX0)) > 1e-3


def test_eq4_grows_like_one_over_kappa_when_the_criterion_is_violated_and_eq9_stays_bounded(crossing):
    x_s, ts, dx = crossing
    dists = np.logspace(-3.5, -6.5, 13)
    k, t4, t9 = [], [], []
    for e in dists:
        s = state_at(x_s + e * ts, dx)
        k.append(abs(kin.kappa(P, s.qa, s.x)))
        t4.append(np.linalg.norm(dyn.idm_eq4(P, s, DDX0)))
        t9.append(np.linalg.norm(dyn.idm_eq9(P, s, DDX0, EPS_SING).tau))
    slope = np.polyfit(np.log(k), np.log(t4), 1)[0]
    assert abs(slope + 1.0) < 0.02, slope
    assert t4[-1] > 100.0  # N m: hundreds of times the torque limit
    t9_S = np.linalg.norm(dyn.idm_eq9(P, state_at(x_s, dx), DDX0, EPS_SING).tau)
    assert max(t9) < 2.0 * t9_S and t9_S < 0.2
    assert abs(t9[-1] - t9_S) < 1e-4 * t9_S * 10


@pytest.mark.parametrize("edge", [EPS_SING / 2, EPS_SING])
def test_eq9_torque_is_continuous_across_the_band_edge(crossing, edge):
    """Sampling kappa finely across the edge, the largest torque increment halves when the sampling step
    halves (a jump would not shrink); the criterion is violated there, so the blend is active."""
    x_s, ts, dx = crossing

    def max_increment(n):
        # kappa ~ 22 / m * e here: e in [0.8, 1.2] * edge / 22 straddles the edge
        es = np.linspace(0.8, 1.2, n) * edge / 22.2
        taus, ks = [], []
        for e in es:
            s = state_at(x_s + e * ts, dx)
            r = dyn.idm_eq9(P, s, DDX0, EPS_SING)
            taus.append(r.tau)
            ks.append(r.kappa)
        ks = np.array(ks)
        assert ks.min() < edge < ks.max()
        return np.abs(np.diff(np.array(taus), axis=0)).max()

    m1, m2 = max_increment(400), max_increment(800)
    assert m2 / m1 < 0.6, (m1, m2)
    # and the projection really changes tau across the band (vs eq. 4), so this is not trivially smooth
    s_in = state_at(x_s + 0.8 * edge / 22.2 * ts, dx)
    assert np.abs(dyn.idm_eq9(P, s_in, DDX0, EPS_SING).tau - dyn.idm_eq4(P, s_in, DDX0)).max() > 1e-2


def test_singular_weight_is_a_c1_smoothstep_between_half_band_and_band():
    assert dyn.singular_weight(0.0, 0.05) == 1.0
    assert dyn.singular_weight(0.025, 0.05) == 1.0
    assert dyn.singular_weight(-0.05, 0.05) == 0.0
    assert dyn.singular_weight(0.0375, 0.05) == pytest.approx(0.5)
    h = 1e-7
    for k in (0.025, 0.05):
        slope_in = (dyn.singular_weight(k, 0.05) - dyn.singular_weight(k - h, 0.05)) / h
        slope_out = (dyn.singular_weight(k + h, 0.05) - dyn.singular_weight(k, 0.05)) / h
        assert abs(slope_in) < 1e-3 and abs(slope_out) < 1e-3
