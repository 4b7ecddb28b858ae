"""controller.laws: the three CTC laws in closed form, the projection, the guard, saturation, anti-windup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import laws
from plant import dynamics as dyn
from plant import kinematics as kin
from plant.params import dextar_like

P = dextar_like()
WM = (-1, 1)  # the default trajectory's working modes (elbows out)
EPS = 0.05


def _random_states(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.array([rng.uniform(-0.02, 0.03), rng.uniform(0.06, 0.11)])
        yield dyn.State.from_pose(P, x, rng.normal(0.0, 0.1, 2), WM), rng.normal(0.0, 2.0, 2)


def _locus_point() -> np.ndarray:
    """A point of the Type 2 locus (kappa = 0) on x = 0.01, by bisection in y."""
    def k(y):
        x = np.array([0.01, y])
        return kin.kappa(P, kin.igm(P, x, WM), x)
    lo, hi = 0.07, 0.10
    assert k(lo) * k(hi) < 0
    for _ in range(80):
        m = 0.5 * (lo + hi)
        if k(m) * k(lo) > 0:
            lo = m
        else:
            hi = m
    return np.array([0.01, 0.5 * (lo + hi)])


def _eq9_svd(Ar, Bm, w_b, w_d, kappa, eps):
    """Eq. (9) by numpy's SVD of A_r^T (the truncated pseudo-inverse written out): an independent oracle of the
    closed form in plant.dynamics.solve_eq9."""
    U, S, Vt = np.linalg.svd(Ar.T)
    ts = kin.t_s(Ar)
    s = dyn.singular_weight(kappa, eps)
    wd = w_d - s * float(ts @ w_d) * ts
    inv = np.array([1.0 / S[0], 1.0 / S[1] if s < 1.0 else 0.0])
    lam = Vt.T @ (inv * (U.T @ wd))
    return w_b - Bm.T @ lam


def test_closed_form_laws_equal_the_svd_reference_and_plant_dynamics():
    worst = 0.0
    for s, u in _random_states(300):
        a = dyn.wbd_affine(P, s)
        kap = kin.kappa(P, s.qa, s.x)
        wb, wd = a.w_b(u), a.w_d(u)
        w = dyn.singular_weight(kap, EPS)
        for code, ref in ((laws.LAW_PAPER, _eq9_svd(a.Ar, a.B, wb, wd, kap, EPS)),
                          (laws.LAW_MULTIMODEL, _eq9_svd(a.Ar, a.B, wb, (1.0 - w) * wd, kap, EPS)),
                          (laws.LAW_CLASSIC, dyn.idm_eq4(P, s, u))):
            tau = laws.computed_torque(P, code, s, u, EPS).tau
            worst = max(worst, float(np.max(np.abs(tau - ref)) / (1e-12 + np.max(np.abs(ref)))))
        # plant.dynamics' eq. (9) is the controller's (kappa from kinematics there, from det(A_r) here)
        np.testing.assert_allclose(dyn.idm_eq9(P, s, u, EPS).tau, laws.computed_torque(P, laws.LAW_PAPER, s, u, EPS).tau,
                                   rtol=1e-9, atol=1e-12)
        ts, _ = dyn.t_s_closed_form(a.Ar)
        assert np.allclose(ts, kin.t_s(a.Ar), atol=1e-12)
    assert worst < 1e-10


def test_projection_removes_exactly_the_t_s_component_in_the_inner_band():
    xs = _locus_point()
    s = dyn.State.from_pose(P, xs + np.array([0.0, 3e-4]), np.array([0.0, 0.08]), WM)
    a = dyn.wbd_affine(P, s)
    k = kin.kappa(P, s.qa, s.x)
    assert 0 < abs(k) < EPS / 2
    u = np.array([0.7, -1.3])  # does not respect the criterion
    w_b, w_d = a.Wb @ u + a.wb0, a.Wd @ u + a.wd0
    r = laws.law_paper(a.Ar, a.B, w_b, w_d, k, EPS)
    ts = r.t_s
    assert abs(r.criterion) > 1e-3  # there is something to remove
    w_proj = a.Ar.T @ r.lam  # the platform wrench the torque actually produces
    assert np.allclose(w_proj, w_d - (ts @ w_d) * ts, rtol=0, atol=1e-12 * np.abs(w_d).max())
    assert abs(ts @ w_proj) < 1e-12 * np.abs(w_d).max()
    # and tau solves eq. (8) for that wrench: J_inv^T tau = J_inv^T w_b + w_proj
    Jt = kin.J_inv(P, s.qa, s.x).T
    assert np.allclose(Jt @ r.tau, Jt @ w_b + w_proj, atol=1e-12)
    assert r.weight == 1.0


def _tau_along_normal(offset: float, u: np.ndarray, law=laws.law_paper) -> tuple[np.ndarray, float]:
    xs = _locus_point()
    s = dyn.State.from_pose(P, xs + np.array([0.0, offset]), np.array([0.0, 0.08]), WM)
    a = dyn.wbd_affine(P, s)
    k = kin.kappa(P, s.qa, s.x)
    return law(a.Ar, a.B, a.Wb @ u + a.wb0, a.Wd @ u + a.wd0, k, EPS).tau, k


def _offset_where_kappa(target: float) -> float:
    lo, hi = 0.0, 0.01  # kappa grows with the offset along +y here
    for _ in range(80):
        m = 0.5 * (lo + hi)
        if abs(_tau_along_normal(m, np.zeros(2))[1]) < target:
            lo = m
        else:
            hi = m
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("edge", [EPS, EPS / 2])
def test_paper_torque_is_continuous_across_the_band_edges(edge):
    u = np.array([0.7, -1.3])
    off = _offset_where_kappa(edge)
    d = 1e-9
    t_in, k_in = _tau_along_normal(off - d, u)
    t_out, k_out = _tau_along_normal(off + d, u)
    assert abs(k_in) < edge < abs(k_out)
    jump = float(np.max(np.abs(t_out - t_in)))
    # A hard switch at the same place (full projection inside, eq. 4 outside) jumps by far more: the test
    # would catch a lost blend.
    xs = _locus_point()
    s = dyn.State.from_pose(P, xs + np.array([0.0, off - d]), np.array([0.0, 0.08]), WM)
    a = dyn.wbd_affine(P, s)
    r_hard = dyn.solve_eq9(a.Ar, a.B, a.Wb @ u + a.wb0, a.Wd @ u + a.wd0, 0.0, EPS)  # weight 1
    t_eq4, _ = _tau_along_normal(off + d, u, laws.law_classic)
    hard_jump = float(np.max(np.abs(t_eq4 - r_hard.tau)))
    assert hard_jump > 1e-3
    assert jump < 1e-6 * hard_jump


def test_classic_law_is_huge_but_finite_at_kappa_zero_and_saturation_clips_it():
    xs = _locus_point()
    s = dyn.State.from_pose(P, xs, np.array([0.0, 0.08]), WM)
    u = np.array([0.7, -1.3])
    r = laws.computed_torque(P, laws.LAW_CLASSIC, s, u, EPS)
    assert np.all(np.isfinite(r.tau)) and np.max(np.abs(r.tau)) > 1e3
    # exactly singular A_r (parallel rows): det = 0, still finite
    Ar = np.array([[0.09, 0.0], [-0.09, 0.0]])
    rz = laws.law_classic(Ar, np.diag([-0.005, 0.004]), np.array([0.01, 0.02]), np.array([0.3, 0.2]), 0.0, EPS)
    assert np.all(np.isfinite(rz.tau)) and np.max(np.abs(rz.tau)) > 1e6
    tau, sat = laws.saturate(rz.tau, 4.0)
    assert sat and np.max(np.abs(tau)) == 4.0
    # the paper's law at the same point stays small
    rp = laws.computed_torque(P, laws.LAW_PAPER, s, u, EPS)
    assert np.max(np.abs(rp.tau)) < 1.0


def test_saturation_clips_each_component_and_keeps_a_healthy_one():
    tau, sat = laws.saturate(np.array([1e9, 0.5]), 4.0)
    assert sat and tau[0] == 4.0 and tau[1] == 0.5
    tau, sat = laws.saturate(np.array([-3.0, 0.5]), 4.0)
    assert not sat and tau[0] == -3.0


def test_integral_freezes_when_saturated_and_ignores_the_t_s_error_in_the_band():
    ts = np.array([0.6, 0.8])
    res = laws.LawResult(np.zeros(2), np.zeros(2), 0.0, 1.0, ts, 0.0)
    e = np.array([1.0, 2.0])
    xi = laws.integrate_error(np.zeros(2), e, res, 1e-3, saturated=False)
    assert abs(ts @ xi) < 1e-15 and np.linalg.norm(xi) > 0
    assert np.all(laws.integrate_error(xi, e, res, 1e-3, saturated=True) == xi)
    out = laws.LawResult(np.zeros(2), np.zeros(2), 0.0, 0.0, ts, 0.5)
    assert np.allclose(laws.integrate_error(np.zeros(2), e, out, 1e-3, False), 1e-3 * e)


def test_auxiliary_control_is_the_pd_plus_feedforward_of_fig2():
    u, e, de = laws.auxiliary_control(np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.5, 0.5]),
                                      np.zeros(2), np.zeros(2), np.array([0.1, 0.0]), 900.0, 60.0, 10.0)
    assert np.allclose(u, [0.5 + 900.0 + 1.0, 0.5 + 60.0])
    assert math.isclose(np.linalg.norm(e), 1.0)


def test_unknown_law_name_is_an_error_naming_the_choices():
    assert laws.law_by_name("multimodel") == 2 and laws.law_by_name(1) == 1
    with pytest.raises(ValueError, match="ctrl.law.*paper"):
        laws.law_by_name("fancy")
