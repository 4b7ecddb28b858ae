"""plant.kinematics: IGM/DGM in every working and assembly mode, the paper's A_r, B, b, J_inv, kappa, t_s,
and the classification of configurations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.plant import workspace as ws

P = params.dextar_like()
# an unequal-length robot: no degenerate configurations, a folded Type 2 branch
P_UNEQUAL = P.replace(**{"leg1.lp": 0.1, "leg2.ld": 0.07, "leg2.dist.c": 0.035})
WORKING_MODES = ws.WORKING_MODES


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def random_regular_poses(p, rng, n, margin=0.08):
    """Poses inside the workspace, away from Type 1 in every working mode."""
    (xmin, xmax), (ymin, ymax) = ws.bounding_box(p)
    out = []
    while len(out) < n:
        x = rng.uniform((xmin, ymin), (xmax, ymax))
        if ws.type1_margin(p, x) < 0.005:
            continue
        if all(ws.type1_measure(p, x, wm) > margin for wm in WORKING_MODES):
            out.append(x)
    return out


# ---------------------------------------------------------------------------------------------- geometric models

@pytest.mark.parametrize("p", [P, P_UNEQUAL], ids=["dextar_like", "unequal"])
def test_igm_and_dgm_invert_each_other_in_all_working_and_assembly_modes(p):
    rng = np.random.default_rng(11)
    seen = set()
    for x in random_regular_poses(p, rng, 150):
        for wm in WORKING_MODES:
            qa = kin.igm(p, x, wm)
            assert kin.working_modes(p, qa, x) == wm
            k = kin.kappa(p, qa, x)
            if abs(k) < 1e-3 or kin.classify(p, qa, x) != kin.Configuration.REGULAR:
                continue
            am = int(np.sign(k))
            seen.add((wm, am))
            # DGM of the IGM gives the pose back ...
            res = kin.dgm(p, qa, am)
            assert not res.clamped
            np.testing.assert_allclose(res.x, x, atol=1e-12)
            # ... and the other assembly mode is the other intersection, with kappa of the other sign
            other = kin.dgm(p, qa, -am).x
            assert np.hypot(*(other - x)) > 1e-6
            assert np.sign(kin.kappa(p, qa, other)) == -am
            # IGM of the other DGM solution, in ITS working modes, gives qa back
            wm_o = kin.working_modes(p, qa, other)
            np.testing.assert_allclose(wrap(kin.igm(p, other, wm_o) - qa), 0.0, atol=1e-9)
    assert len(seen) == 8  # all 4 working modes x 2 assembly modes were exercised


def test_igm_of_far_pose_names_the_pose_and_the_reach():
    with pytest.raises(kin.UnreachableError, match=r"igm: pose \(0\.3, 0\.1\) is out of reach of leg 1.*0\.18"):
        kin.igm(P, np.array([0.3, 0.1]))
    with pytest.raises(kin.KinematicsError, match="working mode of leg 2 = 0"):
        kin.igm(P, np.array([0.0, 0.1]), (1, 0))


def test_dgm_with_elbows_too_far_apart_names_the_joints():
    qa = np.array([math.pi, 0.0])  # elbows at (-0.149, 0) and (0.149, 0): 0.298 m > 0.18 m
    with pytest.raises(kin.UnreachableError, match=r"dgm: q = \(3\.14159, 0\).*0\.298 m apart"):
        kin.dgm(P, qa, 1)
    with pytest.raises(kin.KinematicsError, match="assembly mode = 0"):
        kin.dgm(P, np.array([2.0, 1.0]), 0)


def test_dgm_of_coincident_elbows_raises_degenerate_error():
    (dset, _) = ws.degenerate_configurations(P)
    with pytest.raises(kin.DegenerateError, match="elbows coincide"):
        kin.dgm(P, dset.qa, 1)


def test_dgm_clamps_a_near_miss_at_the_type2_locus_and_lands_on_it():
    # at a Type 2 point the circles are tangent; push the elbows 1e-6 m further apart (encoder noise)
    x = ws.type2_locus(P, (-1, 1))[0][300]
    qa = kin.igm(P, x, (-1, 1))
    e1, e2 = kin.elbows(P, qa)
    sep = np.hypot(*(e2 - e1))
    assert abs(sep - 0.18) < 1e-12
    dq = 1e-6 / (P.leg2.lp * abs(float(kin.n(qa[1]) @ (e2 - e1) / sep)))
    for sgn in (1, -1):
        qb = qa + np.array([0.0, sgn * dq])
        if np.hypot(*np.subtract(*kin.elbows(P, qb)[::-1])) > sep:
            break
    res = kin.dgm(P, qb, 1)
    assert res.clamped
    assert np.hypot(*(res.x - x)) < 1e-5
    # the same with a miss beyond the clamp tolerance is an error
    with pytest.raises(kin.UnreachableError):
        kin.dgm(P, qa + np.array([0.0, sgn * 1e3 * dq]), 1)


# ---------------------------------------------------------------------------------------------- first-order model

def _f(p, qa, x):
    """Loop closure f_i = 1/2 |x - A_i2|^2 - 1/2 l_id^2."""
    e1, e2 = kin.elbows(p, qa)
    return np.array([0.5 * np.sum((x - e1) ** 2) - 0.5 * p.leg1.ld ** 2,
                     0.5 * np.sum((x - e2) ** 2) - 0.5 * p.leg2.ld ** 2])


@pytest.mark.parametrize("p", [P, P_UNEQUAL], ids=["dextar_like", "unequal"])
def test_A_r_and_B_are_the_loop_closure_jacobians(p):
    rng = np.random.default_rng(3)
    h = 1e-6
    for x in random_regular_poses(p, rng, 30):
        wm = WORKING_MODES[rng.integers(4)]
        qa = kin.igm(p, x, wm)
        Ar_fd = np.column_stack([(_f(p, qa, x + h * e) - _f(p, qa, x - h * e)) / (2 * h) for e in np.eye(2)])
        B_fd = np.column_stack([(_f(p, qa + h * e, x) - _f(p, qa - h * e, x)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(kin.A_r(p, qa, x), Ar_fd, atol=1e-9)
        np.testing.assert_allclose(kin.B(p, qa, x), B_fd, atol=1e-9)


@pytest.mark.parametrize("p", [P, P_UNEQUAL], ids=["dextar_like", "unequal"])
def test_J_inv_is_the_derivative_of_the_igm(p):
    rng = np.random.default_rng(4)
    h = 1e-6
    for x in random_regular_poses(p, rng, 30):
        wm = WORKING_MODES[rng.integers(4)]
        qa = kin.igm(p, x, wm)
        J_fd = np.column_stack([wrap(kin.igm(p, x + h * e, wm) - kin.igm(p, x - h * e, wm)) / (2 * h)
                                for e in np.eye(2)])
        J = kin.J_inv(p, qa, x)
        np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6 * np.abs(J).max())


@pytest.mark.parametrize("p", [P, P_UNEQUAL], ids=["dextar_like", "unequal"])
def test_b_closes_the_second_order_loop_equation_along_a_path(p):
    """A_r x'' + B qa'' + b = 0 (eq. 11), with qa(t) = IGM(x(t)) differentiated numerically."""
    rng = np.random.default_rng(5)
    h = 1e-4
    for x0 in random_regular_poses(p, rng, 30):
        wm = WORKING_MODES[rng.integers(4)]
        v, a = rng.normal(0.0, 0.3, 2), rng.normal(0.0, 3.0, 2)

        def qa_at(t):
            return kin.igm(p, x0 + v * t + 0.5 * a * t * t, wm)

        q0, qp, qm = qa_at(0.0), qa_at(h), qa_at(-h)
        dqa = wrap(qp - qm) / (2 * h)
        ddqa = (wrap(qp - q0) - wrap(q0 - qm)) / (h * h)
        b = kin.b_vec(p, q0, x0, dqa, v)
        res = kin.A_r(p, q0, x0) @ a + kin.B(p, q0, x0) @ ddqa + b
        scale = np.abs(kin.B(p, q0, x0) @ ddqa).max() + np.abs(b).max()
        assert np.abs(res).max() < 1e-5 * scale


def test_kappa_is_sin_of_the_distal_angle_difference_and_normalised_det():
    rng = np.random.default_rng(6)
    for x in random_regular_poses(P_UNEQUAL, rng, 30):
        qa = kin.igm(P_UNEQUAL, x, (-1, 1))
        p1, p2 = kin.passive_angles(P_UNEQUAL, qa, x)
        k = kin.kappa(P_UNEQUAL, qa, x)
        assert math.isclose(k, math.sin(p2 - p1), abs_tol=1e-12)
        assert math.isclose(k, np.linalg.det(kin.A_r(P_UNEQUAL, qa, x)) / (0.09 * 0.07), abs_tol=1e-12)
        assert kin.assembly_mode(P_UNEQUAL, qa, x) == int(np.sign(k))


def test_t_s_spans_the_kernel_of_A_r_on_the_type2_locus_and_is_n_p1():
    for wm in WORKING_MODES:
        for curve in ws.type2_locus(P, wm):
            for x in curve[5:-5:25]:
                qa = kin.igm(P, x, wm)
                Ar = kin.A_r(P, qa, x)
                ts = kin.t_s(Ar)
                p1, _ = kin.passive_angles(P, qa, x)
                assert np.abs(Ar @ ts).max() < 1e-9
                np.testing.assert_allclose(ts, kin.n(p1), atol=1e-9)


def test_t_s_keeps_its_sign_along_a_crossing():
    curve = ws.type2_locus(P, (-1, 1))[0]
    x_s = curve[len(curve) // 2]
    qa = kin.igm(P, x_s, (-1, 1))
    ts0 = kin.t_s(kin.A_r(P, qa, x_s))
    prev = None
    for s in np.linspace(-2e-3, 2e-3, 81):
        x = x_s + s * ts0
        qa = kin.igm(P, x, (-1, 1))
        ts = kin.t_s(kin.A_r(P, qa, x))
        if prev is not None:
            assert ts @ prev > 0.99
        prev = ts


# ---------------------------------------------------------------------------------------------- classification

def test_classification_regular_type1_type2_degenerate():
    x = np.array([0.0, 0.12])
    assert kin.classify(P, kin.igm(P, x, (-1, 1)), x) == kin.Configuration.REGULAR
    # on the outer circle of leg 1: stretched
    x1 = np.array([-0.059 + 0.18 * math.cos(1.2), 0.18 * math.sin(1.2)])
    assert kin.classify(P, kin.igm(P, x1, (-1, 1)), x1) == kin.Configuration.TYPE1
    x2 = ws.type2_locus(P, (-1, 1))[0][200]
    qa2 = kin.igm(P, x2, (-1, 1))
    assert kin.classify(P, qa2, x2) == kin.Configuration.TYPE2
    (dset, _) = ws.degenerate_configurations(P)
    xd = dset.elbow + 0.09 * kin.u(0.3)
    assert kin.classify(P, dset.qa, xd) == kin.Configuration.DEGENERATE


def test_working_modes_are_the_sign_of_the_type1_measures():
    x = np.array([0.01, 0.1])
    for wm in WORKING_MODES:
        qa = kin.igm(P, x, wm)
        s1, s2 = kin.leg_type1_measures(P, qa, x)
        assert (int(np.sign(s1)), int(np.sign(s2))) == wm


def test_full_coordinates_close_the_loop_through_both_legs():
    x = np.array([0.02, 0.11])
    for wm in WORKING_MODES:
        qa = kin.igm(P_UNEQUAL, x, wm)
        q = kin.full_coordinates(P_UNEQUAL, qa, x)
        np.testing.assert_allclose(kin.end_effector(P_UNEQUAL, q), x, atol=1e-15)
        e2 = kin.elbows(P_UNEQUAL, qa)[1]
        np.testing.assert_allclose(e2 + P_UNEQUAL.leg2.ld * kin.u(q[3]), x, atol=1e-15)
