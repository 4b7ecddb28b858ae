"""controller.laws: the three CTC laws in closed form, the projection, the guard, saturation, anti-windup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.controller import laws
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import dextar_like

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


# ----------------------------------------------------------------------------------------- law 3: joint feedback

def _J_at(offset: float) -> tuple[np.ndarray, float, dyn.State]:
    s = dyn.State.from_pose(P, _locus_point() + np.array([0.0, offset]), np.zeros(2), WM)
    return kin.J_inv(P, s.qa, s.x), kin.kappa(P, s.qa, s.x), s


def _pinv_svd(J: np.ndarray, w: np.ndarray, keep_weak: bool) -> np.ndarray:
    """numpy's SVD of J, the weak singular value kept or truncated: the oracle of laws.pinv_filtered."""
    U, S, Vt = np.linalg.svd(J)
    inv = np.array([1.0 / S[0], 1.0 / S[1] if keep_weak else 0.0])
    return Vt.T @ (inv * (U.T @ w))


def test_filtered_pseudo_inverse_is_J_inv_inverse_outside_the_band_and_truncated_inside():
    rng = np.random.default_rng(3)
    for off in (-0.006, -0.003, 0.004, 0.008):  # |kappa| beyond eps on both sides of the locus
        J, k, _ = _J_at(off)
        assert abs(k) > EPS
        w = rng.normal(0.0, 1e-3, 2)
        assert np.allclose(laws.pinv_filtered(J, k, EPS, w), _pinv_svd(J, w, True), rtol=1e-10, atol=0.0)
    for off in (0.0, 1e-4, -1e-4):  # the inner band, the locus itself included
        J, k, _ = _J_at(off)
        assert abs(k) <= EPS / 2
        w = rng.normal(0.0, 1e-3, 2)
        got = laws.pinv_filtered(J, k, EPS, w)
        assert np.all(np.isfinite(got))
        assert np.allclose(got, _pinv_svd(J, w, False), rtol=1e-9, atol=1e-15)


def test_filtered_pseudo_inverse_is_regular_at_the_locus_with_no_t_s_component():
    """At kappa = 0, ker(J_inv) = ker(A_r) = t_s: the mapped error has no component along t_s and is bounded by
    |w| / sigma1 (the strong singular value), whatever w."""
    J, k, s = _J_at(0.0)
    ts = kin.t_s(kin.A_r(P, s.qa, s.x))
    sig1 = np.linalg.svd(J, compute_uv=False)[0]
    for w in (np.array([1e-3, 0.0]), np.array([0.0, 1e-3]), np.array([1e-3, -1e-3])):
        dx = laws.pinv_filtered(J, k, EPS, w)
        assert abs(float(ts @ dx)) < 1e-12 * np.linalg.norm(dx) + 1e-18
        assert np.linalg.norm(dx) <= np.linalg.norm(w) / sig1 * (1 + 1e-12)


@pytest.mark.parametrize("edge", [EPS, EPS / 2])
def test_filtered_pseudo_inverse_is_continuous_across_the_band_edges(edge):
    """The blend with the projection's weight: no jump where it starts (|kappa| = eps) or where the truncated
    pseudo-inverse takes over (eps/2); a hard switch at eps/2 would jump by the weak direction's share."""
    w = np.array([3e-4, -7e-4])
    lo, hi = 0.0, 0.01
    for _ in range(80):  # the offset where |kappa| = edge
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if abs(_J_at(m)[1]) < edge else (lo, m)
    d = 1e-9
    (Ji, ki, _), (Jo, ko, _) = _J_at(lo - d), _J_at(hi + d)
    assert abs(ki) < edge < abs(ko)
    jump = np.linalg.norm(laws.pinv_filtered(Jo, ko, EPS, w) - laws.pinv_filtered(Ji, ki, EPS, w))
    hard = np.linalg.norm(_pinv_svd(Jo, w, True) - _pinv_svd(Ji, w, False))
    assert hard > 1e-4 and jump < 1e-4 * hard


def test_joint_errors_map_back_to_the_cartesian_error_away_from_the_locus_and_drop_t_s_at_it():
    """e_q = IGM(x_d) - IGM(x) = J_inv e + O(e^2): J_inv^-1 e_q is the Cartesian error to second order outside the
    band; in the inner band its t_s part is gone (the encoders cannot see it there)."""
    v = np.array([0.01, -0.02])
    for off, inner in ((0.008, False), (0.0, True)):
        ref = dyn.State.from_pose(P, _locus_point() + np.array([0.0, off]), np.array([0.0, 0.08]), WM)
        e = np.array([2e-7, -1e-7])
        x = ref.x - e
        q = kin.igm(P, x, WM)
        e_x, de_x = laws.joint_errors(P, ref, q, ref.dx - v, ref, EPS)
        ts = kin.t_s(kin.A_r(P, ref.qa, ref.x))
        if not inner:
            assert np.allclose(e_x, e, rtol=0.0, atol=1e-3 * np.linalg.norm(e))
            assert np.allclose(de_x, v, rtol=1e-12, atol=0.0)  # both rates through one J_inv: exactly v
        else:
            keep = e - float(ts @ e) * ts
            assert abs(float(ts @ e_x)) < 1e-9 * np.linalg.norm(e)
            assert np.allclose(e_x, keep, rtol=0.0, atol=1e-2 * np.linalg.norm(e))
            assert np.allclose(de_x, v - float(ts @ v) * ts, rtol=1e-9, atol=1e-15)


def test_every_law_of_the_table_has_an_implementation_and_a_name_the_fmu_logs():
    assert set(laws.LAWS) == set(laws.LAW_NAMES) and laws.LAW_NAMES[laws.LAW_JOINT] == "joint"
    src = (__import__("pathlib").Path(laws.__file__).resolve().parent.parent / "fmu_src" / "controller" /
           "laws.c").read_text()
    names = src[src.index("ctrl_law_name(int law)"):].split("};")[0]
    assert all(f'"{n}"' in names for n in laws.LAW_NAMES.values())


def test_commands_take_a_law_by_name_or_number_from_the_one_table():
    from fivebar.ssp import cli_args as ca
    from fivebar.ssp.scenario import LAWS
    assert LAWS == {name: code for code, name in laws.LAW_NAMES.items()}
    assert ca.law_name("3") == ca.law_name("joint") == "joint"
    assert ca.law_names("0,joint,1") == ("paper", "joint", "classic")
    with pytest.raises(ca.BadValue, match="one law"):
        ca.law_name("paper,joint")
    # --set controller.ctrl.law=joint (simulate, demo, hil, campaign): the FMU's Integer from the name
    assert ca.assignment("controller.ctrl.law=joint") == ca.assignment("controller.ctrl.law=3") == (
        "controller.ctrl.law", laws.LAW_JOINT)
    with pytest.raises(ca.UnknownName, match="did you mean joint"):
        ca.assignment("controller.ctrl.law=jiont")


def test_solve_eq9_on_a_stack_is_solve_eq9_sample_by_sample():
    """dynamics.solve_eq9_stack (the feed-forward along a path) against solve_eq9 on random A_r, w_b, w_d, B, every
    branch: kappa in the band's core (pseudo-inverse), on its smoothstep, outside it, and at kappa = 0."""
    rng = np.random.default_rng(27)
    n, eps = 400, 0.05
    Ar = rng.normal(size=(n, 2, 2))
    Bd = rng.uniform(0.5, 2.0, size=(n, 2))
    wb, wd = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    kappa = np.concatenate((rng.uniform(-eps, eps, n // 2), rng.uniform(-3 * eps, 3 * eps, n // 2 - 1), [0.0]))
    tau = dyn.solve_eq9_stack(Ar.transpose(0, 2, 1), Bd, wb, wd, kappa, eps)
    for i in range(n):
        ref = dyn.solve_eq9(Ar[i], np.diag(Bd[i]), wb[i], wd[i], float(kappa[i]), eps).tau
        assert np.allclose(tau[i], ref, rtol=1e-12, atol=1e-12 * (1.0 + np.abs(ref).max())), (i, tau[i], ref)
