"""controller.planner: crossings of the Type 2 locus that respect the criterion exactly (design section 8)."""

from __future__ import annotations

import numpy as np
import pytest

from controller import planner as pl
from plant import dynamics as dyn
from plant import kinematics as kin
from plant.params import load

PSET = load("dextar_like")
P = PSET.model
WM = pl.DEFAULT_WORKING_MODES
TAU_MAX = PSET.control["ctrl.tau_max"]
# Off-axis points of the locus's upper arc (the locus is symmetric about x = 0 for dextar_like).
S_LEFT = pl.project_to_locus(P, np.array([-0.035, 0.078]), WM)
S_RIGHT = pl.project_to_locus(P, np.array([0.04, 0.07]), WM)

CASES = {
    # name: (start, goal, via, return_trip, via_back)
    "default_return": (pl.DEFAULT_START, pl.DEFAULT_GOAL, None, True, None),
    "left_line_return": ((-0.04, 0.13), (0.03, 0.03), None, True, None),
    "via_right_one_way": ((0.07, 0.11), (-0.01, 0.035), [S_RIGHT], False, None),
    "two_crossings_out_and_back_in": ((0.05, 0.125), (-0.05, 0.12),
                                      [pl.project_to_locus(P, np.array([0.021, 0.0816]), WM), S_LEFT], False,
                                      None),
    "return_crossing_elsewhere": (pl.DEFAULT_START, pl.DEFAULT_GOAL, [S_RIGHT], True, [S_LEFT]),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def planned(request):
    start, goal, via, ret, back = CASES[request.param]
    if request.param == "default_return":
        traj = pl.default_trajectory()  # the shipped plan (cached: test_trajectory compares it with the file)
    else:
        # a shorter search: the properties below hold for any parameters the optimiser tries and accepts
        traj = pl.plan(PSET, start, goal, WM, via=via, return_trip=ret, via_back=back, max_iter=60)
    for c, s in zip(traj.crossings, (via or []) + (back or [])):
        assert np.allclose(c.x, s, atol=1e-12)  # crosses where asked
    return traj


def _wd_at(traj, c):
    x, v, a = traj.sample(np.array([c.t]))
    s = dyn.State.from_pose(P, x[0], v[0], traj.working_modes)
    aff = dyn.wbd_affine(P, s)
    return aff, aff.w_d(a[0]), x[0], v[0], a[0]


def test_criterion_residual_over_wd_below_1e9_at_every_crossing(planned):
    assert planned.crossings
    for c in planned.crossings:
        aff, wd, x, _, _ = _wd_at(planned, c)
        assert abs(pl.pose_kappa(P, x, WM)) < 1e-12  # x(t*) is on the locus
        ts = kin.t_s(aff.Ar)
        assert abs(ts @ wd) / np.linalg.norm(wd) < 1e-9
        # not trivially: w_d itself is not zero, so only the t_s component cancels
        assert np.linalg.norm(wd) > 1e-6 * (np.linalg.norm(aff.Wd @ _wd_at(planned, c)[4]) + np.linalg.norm(aff.wd0))


def test_assembly_mode_changes_exactly_at_the_planned_crossings(planned):
    t = np.linspace(0.0, planned.duration, 20001)
    k, _, _ = pl.path_measures(P, planned.sample(t)[0], WM)
    assert np.all(np.isfinite(k))
    sgn = np.sign(k)
    flips = np.flatnonzero(sgn[1:] != sgn[:-1])
    assert len(flips) == len(planned.crossings)
    step = t[1] - t[0]
    for i, c in zip(flips, planned.crossings):
        assert t[i] - step <= c.t <= t[i + 1] + step
        assert sgn[i] == c.mode_before and sgn[i + 1] == c.mode_after
    assert sgn[0] == planned.initial_mode


def test_crossing_speed_along_t_s_is_nonzero(planned):
    for c in planned.crossings:
        assert abs(c.speed_along_ts) > 0.3 * c.speed > 0.01
        # and transversal to the locus: the crossing goes from mode_before's side to the other
        assert c.mode_before * float(c.v @ c.normal) < 0


def test_feedforward_torque_within_tau_max_and_type1_margin_holds(planned):
    t, x, v, a = planned.grid(2e-3)
    tau = pl.feedforward_eq9(P, x, v, a, WM, PSET.control["ctrl.eps_sing"])
    assert np.max(np.abs(tau)) < TAU_MAX
    _, t1, dg = pl.path_measures(P, x, WM)
    opts = pl.PlanOptions()
    assert np.min(t1) >= opts.type1_margin
    assert np.min(dg) >= opts.degenerate_margin


def test_rest_to_rest_and_c3_at_the_joins(planned):
    x0, v0, a0 = planned.sample(np.array([0.0, planned.duration]))
    assert np.allclose(x0[0], planned.start) and np.allclose(v0, 0) and np.allclose(a0, 0)
    for s0, s1 in zip(planned.segments[:-1], planned.segments[1:]):
        tj = np.array([s1.t0])
        for order in range(4):
            assert np.allclose(s0.eval(tj, order), s1.eval(tj, order), atol=1e-9)


def test_default_crossing_is_off_the_symmetry_axis_so_symmetry_does_not_satisfy_the_criterion():
    traj = pl.default_trajectory()
    c = traj.crossings[0]
    assert abs(c.x[0]) > 0.015  # the locus is symmetric about x = 0; the crossing is 21 mm off it
    # the same crossing with the criterion dropped does not satisfy it: the planner's constraint is what does
    none = pl.solve_move(P, traj.start, traj.goal, traj.segments[1].t0, traj.segments[1].T,
                         [pl.CrossingSpec(c.t, c.x, c.v)], "none", WM)
    x, v, a = (none.eval(np.array([c.t]), k)[0] for k in range(3))
    aff = dyn.wbd_affine(P, dyn.State.from_pose(P, x, v, WM))
    wd = aff.w_d(a)
    assert abs(kin.t_s(aff.Ar) @ wd) / np.linalg.norm(wd) > 1e-2


def test_eq4_torque_unbounded_near_tstar_without_criterion_bounded_with_it():
    """Same A, S, B, t* and x'(t*): eq. (4) ~ 1/|t - t*| without the criterion, bounded with it."""
    traj = pl.default_trajectory()
    c = traj.crossings[0]
    move = traj.segments[1]
    spec = [pl.CrossingSpec(c.t, c.x, c.v)]
    none = pl.solve_move(P, traj.start, traj.goal, move.t0, move.T, spec, "none", WM)
    ts = pl.solve_move(P, traj.start, traj.goal, move.t0, move.T, spec, "ts", WM)

    def peak_eq4(seg, h):
        tq = np.array([c.t - h, c.t + h])
        return np.max(np.abs(pl.feedforward_eq4(P, seg.eval(tq, 0), seg.eval(tq, 1), seg.eval(tq, 2), WM)))

    hs = [1e-3, 1e-4, 1e-5, 1e-6]
    t_none = [peak_eq4(none, h) for h in hs]
    t_ts = [peak_eq4(ts, h) for h in hs]
    # grows without bound: about tenfold per decade of refinement
    for a, b in zip(t_none[:-1], t_none[1:]):
        assert b > 5 * a
    assert t_none[-1] > 10 * TAU_MAX  # 1 us from t*: far beyond the actuators
    # bounded, and continuous across t*: the limit from both sides is the same finite torque
    assert max(t_ts) < 0.1
    tq = np.array([c.t - 1e-6, c.t + 1e-6])
    tau4 = pl.feedforward_eq4(P, ts.eval(tq, 0), ts.eval(tq, 1), ts.eval(tq, 2), WM)
    assert np.allclose(tau4[0], tau4[1], atol=1e-6)


def test_wd_variant_cancels_both_components_of_wd():
    traj = pl.plan(PSET, pl.DEFAULT_START, pl.DEFAULT_GOAL, WM, return_trip=True, criterion="wd")
    for c in traj.crossings:
        aff, wd, _, _, a = _wd_at(traj, c)
        scale = np.linalg.norm(aff.Wd @ a) + np.linalg.norm(aff.wd0)
        assert scale > 1e-4
        assert np.linalg.norm(wd) / scale < 1e-9


# ---------------------------------------------------------------------------------------------- bad requests

def _err(**kw) -> str:
    args = dict(start=pl.DEFAULT_START, goal=pl.DEFAULT_GOAL, optimise=False)
    args.update(kw)
    with pytest.raises(pl.PlanningError) as exc:
        pl.plan(PSET, args.pop("start"), args.pop("goal"), WM, **args)
    return str(exc.value)


def test_unreachable_start_says_start_and_why():
    msg = _err(start=(0.3, 0.3))
    assert "start" in msg and "unreachable" in msg and "out of reach of leg" in msg


def test_unreachable_goal_says_goal_and_why():
    msg = _err(goal=(0.0, -0.3))
    assert "goal" in msg and "unreachable" in msg


def test_same_assembly_mode_without_via_says_no_crossing_possible():
    msg = _err(goal=(-0.05, 0.12))  # also outside the loop: assembly mode +1 like the start
    assert "no crossing possible" in msg and "assembly mode +1" in msg and "working modes (-1, 1)" in msg


def test_via_point_off_the_locus_says_how_far():
    msg = _err(via=[(0.02, 0.1)])
    assert "via point (0.02, 0.1) is off the Type 2 locus" in msg and "mm from it" in msg


def test_via_point_on_the_degenerate_arc_is_refused():
    # x = (0, -0.0225): kappa = 0 because the elbows coincide, not a Type 2 singularity
    s = np.array([0.0, -0.0225])
    k = pl.pose_kappa(P, s, WM)
    g = pl.locus_normal(P, s, WM)
    s = s - k * g / (g @ g)
    msg = _err(start=(0.0, -0.05), goal=(0.0, 0.0), via=[tuple(s)])
    assert "degenerate" in msg


def test_wrong_number_of_crossings_for_the_modes_is_refused():
    msg = _err(via=[S_LEFT, S_RIGHT])  # start +1, goal -1: two crossings cannot do it
    assert "must be odd" in msg


def test_rest_pose_on_the_locus_is_refused():
    msg = _err(goal=tuple(S_RIGHT))
    assert "goal" in msg and "lies on the Type 2 locus" in msg


def test_unknown_criterion_is_refused():
    assert "criterion 'foo' unknown" in _err(criterion="foo")


def test_same_path_retimed_by_a_plain_polynomial_time_law_makes_eq4_unbounded():
    """The planned geometric path, re-timed by sigma(t) = t0 + T phi(u), phi(u) = u + u^3 (1 - u)^3:
    rest to rest still, but x''(t*) no longer satisfies the criterion and eq. (4) ~ 1/|t - t*|."""
    traj = pl.default_trajectory()
    seg, c = traj.segments[1], traj.crossings[0]

    def retimed(tq):
        u = (tq - seg.t0) / seg.T
        phi = u + u**3 * (1 - u)**3
        dphi = 1 + 3 * u**2 * (1 - u)**3 - 3 * u**3 * (1 - u)**2
        ddphi = (6 * u * (1 - u)**3 - 18 * u**2 * (1 - u)**2 + 6 * u**3 * (1 - u)) / seg.T
        s = seg.t0 + seg.T * phi
        x, v, a = (seg.eval(s, k) for k in range(3))
        return x, v * dphi[:, None], a * dphi[:, None] ** 2 + v * ddphi[:, None]

    from scipy.optimize import brentq
    t_star = brentq(lambda tq: seg.t0 + seg.T * ((tq - seg.t0) / seg.T + ((tq - seg.t0) / seg.T) ** 3
                                                 * (1 - (tq - seg.t0) / seg.T) ** 3) - c.t, seg.t0, seg.t0 + seg.T)
    x, v, a = retimed(np.array([t_star]))
    assert np.allclose(x[0], c.x, atol=1e-12)  # same path, same crossing point
    aff = dyn.wbd_affine(P, dyn.State.from_pose(P, x[0], v[0], WM))
    assert abs(kin.t_s(aff.Ar) @ aff.w_d(a[0])) / np.linalg.norm(aff.w_d(a[0])) > 1e-2

    def peak_eq4(h, law):
        tq = np.array([t_star - h, t_star + h]) if law is retimed else np.array([c.t - h, c.t + h])
        xs, vs, as_ = law(tq)
        return np.max(np.abs(pl.feedforward_eq4(P, xs, vs, as_, WM)))

    planned = lambda tq: traj.sample(tq)  # noqa: E731
    hs = [1e-3, 1e-4, 1e-5, 1e-6]
    t_re = [peak_eq4(h, retimed) for h in hs]
    for lo, hi in zip(t_re[:-1], t_re[1:]):
        assert hi > 5 * lo
    assert t_re[-1] > TAU_MAX
    assert max(peak_eq4(h, planned) for h in hs) < 0.1
