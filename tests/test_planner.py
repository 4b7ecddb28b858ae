"""controller.planner: an optimiser whose trajectories cross the Type 2 locus with the criterion exact
(design section 8), on the one model (run on CasADi symbols), within the torque and workspace limits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fivebar.controller import planner as pl
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import load

PSET = load("dextar_like")
P = PSET.model
WM = pl.DEFAULT_WORKING_MODES
TAU_MAX = PSET.control["ctrl.tau_max"]
EPS = PSET.control["ctrl.eps_sing"]
# Off-axis points of the locus's upper arc (the locus is symmetric about x = 0 for dextar_like).
S_LEFT = pl.project_to_locus(P, np.array([-0.035, 0.078]), WM)
S_RIGHT = pl.project_to_locus(P, np.array([0.04, 0.07]), WM)

CASES = {
    # name: (set, start, goal, via, return_trip, via_back, options)
    "default_return": ("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, None, True, None, {}),
    "vertical_default": ("vertical_like", *pl.default_request("vertical_like"), None, True, None, {}),
    "via_right_one_way": ("dextar_like", (0.07, 0.11), (-0.01, 0.035), [S_RIGHT], False, None, {}),
    "two_crossings_out_and_back_in": ("dextar_like", (0.05, 0.125), (-0.05, 0.12),
                                      [pl.project_to_locus(P, np.array([0.021, 0.0816]), WM), S_LEFT], False,
                                      None, {}),
    "return_crossing_elsewhere": ("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, [S_RIGHT], True, [S_LEFT],
                                  {}),
    "effort_objective": ("dextar_like", (-0.04, 0.13), (0.03, 0.03), None, False, None, {"objective": "effort"}),
    "time_objective": ("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, None, False, None,
                       {"objective": "time"}),
    "wd_criterion": ("dextar_like", pl.DEFAULT_START, pl.DEFAULT_GOAL, None, True, None, {"criterion": "wd"}),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def planned(request):
    name, start, goal, via, ret, back, opts = CASES[request.param]
    if request.param == "default_return":
        traj = pl.default_trajectory()  # the shipped plan (cached: test_trajectory compares it with the file)
    elif request.param == "vertical_default":
        traj = pl.default_trajectory("ts", "vertical_like")
    else:
        traj = pl.plan(name, start, goal, WM, via=via, return_trip=ret, via_back=back, **opts)
    for c, s in zip(traj.crossings, (via or []) + (back or [])):
        assert np.allclose(c.x, s, atol=1e-12)  # crosses where asked
    pset = load(name)
    return request.param, pset, traj


def _state_at(p, traj, t):
    x, v, a = traj.sample(np.array([t]))
    aff = dyn.wbd_affine(p, dyn.State.from_pose(p, x[0], v[0], traj.working_modes))
    return aff, x[0], v[0], a[0]


def test_criterion_holds_exactly_at_every_crossing(planned):
    _, pset, traj = planned
    p = pset.model
    assert traj.crossings
    for c in traj.crossings:
        aff, x, _, a = _state_at(p, traj, c.t)
        assert abs(pl.pose_kappa(p, x, WM)) < 1e-10  # x(t*) is on the locus
        wd = aff.w_d(a)
        scale = np.linalg.norm(aff.Wd @ a) + np.linalg.norm(aff.wd0)
        if traj.criterion == "wd":
            assert np.linalg.norm(wd) / scale < 1e-9
        else:
            assert abs(kin.t_s(aff.Ar) @ wd) / scale < 1e-9
            # not trivially: w_d itself is not zero, so only the t_s component cancels
            assert np.linalg.norm(wd) > 1e-3 * scale


def test_assembly_mode_changes_exactly_at_the_planned_crossings(planned):
    _, pset, traj = planned
    t = np.linspace(0.0, traj.duration, 20001)
    k, _, _ = pl.path_measures(pset.model, traj.sample(t)[0], WM)
    assert np.all(np.isfinite(k))
    sgn = np.sign(k)
    flips = np.flatnonzero(sgn[1:] != sgn[:-1])
    assert len(flips) == len(traj.crossings)
    step = t[1] - t[0]
    for i, c in zip(flips, traj.crossings):
        assert t[i] - step <= c.t <= t[i + 1] + step
        assert sgn[i] == c.mode_before and sgn[i + 1] == c.mode_after
    assert sgn[0] == traj.initial_mode


def test_crossing_is_transversal_with_speed_along_t_s(planned):
    _, _, traj = planned
    opts = pl.PlanOptions()
    for c in traj.crossings:
        assert opts.speed_bounds[0] - 1e-9 <= c.speed <= opts.speed_bounds[1] + 1e-9
        assert abs(c.speed_along_ts) >= opts.min_ts_cos * c.speed - 1e-9
        # from mode_before's side to the other
        assert c.mode_before * float(c.v @ c.normal) < 0


def test_crossings_are_on_the_output_grid(planned):
    _, _, traj = planned
    for c in traj.crossings:
        assert abs(c.t / 5e-4 - round(c.t / 5e-4)) < 1e-6


def test_torque_within_tau_max_on_a_grid_ten_times_finer_and_margins_hold(planned):
    _, pset, traj = planned
    p = pset.model
    h = np.min(np.diff(traj.nodes))
    t = np.arange(0.0, traj.duration, h / 10)
    x, v, a = traj.sample(t)
    tau = pl.feedforward_eq9(p, x, v, a, WM, EPS)
    assert np.max(np.abs(tau)) < TAU_MAX
    _, t1, dg = pl.path_measures(p, x, WM)
    opts = pl.PlanOptions()
    assert np.min(t1) >= 0.9 * opts.type1_margin
    assert np.min(dg) >= 0.9 * opts.degenerate_margin


def test_path_is_out_of_the_laws_singular_band_except_just_around_each_crossing(planned):
    # inside |kappa| < ctrl.eps_sing the paper's law drops the wrench along t_s (eq. 6): a path lingering
    # there is carried across the locus by the closed loop (measured on gravity robots of the sweep)
    name, pset, traj = planned
    assert traj.criterion in ("ts", "wd")  # every case here tracks a criterion through the band
    opts = pl.PlanOptions()
    eps = pset.control["ctrl.eps_sing"]
    band = opts.band_margin * eps
    t = np.arange(0.0, traj.duration, 1e-3)
    k, _, _ = pl.path_measures(pset.model, traj.sample(t)[0], WM)
    tc = np.array([c.t for c in traj.crossings])
    near = np.min(np.abs(t[:, None] - tc[None, :]), axis=1)
    # the planner's bound: |kappa| >= band tanh(kappa_rate |t - t*| / band) (on nodes and quarter points)
    in_band = np.abs(k) < eps
    assert np.all(near[in_band] < np.arctanh(eps / band) * band / opts.kappa_rate + 0.01), name
    assert np.all(np.abs(k[near > 0.2]) > eps)


def test_rest_to_rest_and_c2_everywhere(planned):
    _, _, traj = planned
    x, v, a = traj.sample(np.array([0.0, traj.duration]))
    assert np.allclose(x[0], traj.start, atol=1e-12) and np.allclose(v, 0, atol=1e-12)
    assert np.allclose(a, 0, atol=1e-9)
    end = traj.start if traj.return_trip else traj.goal
    assert np.allclose(x[1], end, atol=1e-12)
    # x, x', x'' continuous at every knot: from the left and from the right agree
    kn = traj.knots[1:-1]
    left = traj.sample(kn - 1e-9)
    right = traj.sample(kn + 1e-9)
    for order, (lo, hi) in enumerate(zip(left, right)):
        assert np.max(np.abs(lo - hi)) < [1e-9, 1e-7, 1e-5][order] * 10


def test_symbolic_node_function_equals_the_numeric_model():
    """The optimiser's expressions are the plant's functions run on symbols: same numbers, any robot."""
    rng = np.random.default_rng(3)
    for p in (P, replace(P, gx=4.0, gy=-8.9, m_e=0.3), load("vertical_like").model):
        F = pl.node_function(p, WM)
        for _ in range(5):
            x = np.array([rng.uniform(-0.04, 0.05), rng.uniform(0.05, 0.12)])
            v, a, lam = rng.normal(size=2) * 0.1, rng.normal(size=2), rng.normal(size=2)
            out = dict(zip(pl.NODE_OUTPUTS, (np.array(o).ravel() for o in F(x, v, a, lam))))
            s = dyn.State.from_pose(p, x, v, WM)
            aff = dyn.wbd_affine(p, s)
            assert np.allclose(out["tau"], aff.w_b(a) - aff.B.T @ lam, rtol=1e-12, atol=1e-14)
            assert np.allclose(out["dyn"], aff.Ar.T @ lam - aff.w_d(a), rtol=1e-12, atol=1e-14)
            assert np.allclose(out["w_d"], aff.w_d(a), rtol=1e-12, atol=1e-14)
            assert np.isclose(out["kappa"][0], kin.kappa(p, s.qa, s.x), rtol=1e-12, atol=1e-15)
            s1, s2 = kin.leg_type1_measures(p, s.qa, s.x)
            assert np.allclose(out["type1"], [WM[0] * s1, WM[1] * s2], rtol=1e-12)
            assert np.allclose(out["grad_kappa"], pl.locus_normal(p, x, WM), rtol=1e-6)


def test_eq4_torque_unbounded_near_tstar_without_criterion_bounded_with_it():
    """Through the same crossing point: eq. (4) ~ 1/|t - t*| without the criterion, bounded with it."""
    ts = pl.plan(PSET, pl.DEFAULT_START, pl.DEFAULT_GOAL, WM, via=[S_RIGHT])
    none = pl.plan(PSET, pl.DEFAULT_START, pl.DEFAULT_GOAL, WM, via=[S_RIGHT], criterion="none")

    def peaks(traj):
        c = traj.crossings[0]
        out = []
        for h in (1e-3, 1e-4, 1e-5, 1e-6):
            tq = np.array([c.t - h, c.t + h])
            x, v, a = traj.sample(tq)
            out.append(np.max(np.abs(pl.feedforward_eq4(P, x, v, a, WM))))
        return out
    t_none, t_ts = peaks(none), peaks(ts)
    for lo, hi in zip(t_none[:-1], t_none[1:]):
        assert hi > 5 * lo  # about tenfold per decade
    assert t_none[-1] > 10 * TAU_MAX
    assert max(t_ts) < 1.0
    c = ts.crossings[0]
    x, v, a = ts.sample(np.array([c.t - 1e-6, c.t + 1e-6]))
    tau4 = pl.feedforward_eq4(P, x, v, a, WM)
    assert np.allclose(tau4[0], tau4[1], atol=1e-3)  # the same finite limit from both sides


# ---------------------------------------------------------------------------------------------- bad requests

def _err(**kw) -> str:
    args = dict(start=pl.DEFAULT_START, goal=pl.DEFAULT_GOAL)
    args.update(kw)
    pset = args.pop("pset", PSET)
    with pytest.raises(pl.PlanningError) as exc:
        pl.plan(pset, args.pop("start"), args.pop("goal"), WM, **args)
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


def test_rest_pose_in_the_laws_singular_band_is_refused():
    # off the locus but inside |kappa| < band_margin ctrl.eps_sing: the law would hold it without authority
    # along t_s
    g = pl.locus_normal(P, S_RIGHT, WM)
    goal = S_RIGHT - 0.03 * g / float(g @ g)  # kappa ~ -0.03: the goal's side (-1), in the band
    assert -0.04 < pl.pose_kappa(P, goal, WM) < -0.02
    msg = _err(goal=tuple(goal))
    assert "goal" in msg and "singular band" in msg and f"{pl.PlanOptions().band_margin * EPS:.3g}" in msg


def test_unknown_criterion_and_objective_are_refused():
    assert "criterion 'foo' unknown" in _err(criterion="foo")
    assert "objective 'fast' unknown" in _err(objective="fast")


def test_torque_limit_too_low_names_the_constraint_and_the_numbers():
    # dextar_like needs ~0.045 N m for the default move; 0.01 N m cannot do it
    msg = _err(tau_max=0.01)
    assert "torque limit" in msg and "N m" in msg and "tau_max 0.01 N m" in msg
    needs = float(msg.split("needs ")[1].split(" N m")[0])
    assert needs > 0.01


def test_durations_off_the_grid_are_refused():
    assert "move_time = 1.2003 s must be a non-negative multiple of the grid step" in _err(move_time=1.2003)


@pytest.mark.parametrize("criterion,set_name", [("ts", "dextar_like"), ("wd", "dextar_like"), ("ts", "vertical_like")])
def test_the_mapped_feedforward_equals_the_numeric_one_to_round_off(criterion, set_name):
    """planner.feedforward (node_function mapped, what `fivebar plan` prints) against feedforward_eq9/eq4 (the
    numeric model, sample by sample) on every 5th row of a shipped trajectory, the crossings' bands included."""
    from fivebar.controller import trajectory as trj
    from fivebar.plant.params import load
    pset = load(set_name)
    table = trj.load(trj.default_path(criterion, set_name))
    wm = tuple(table.meta["working_modes"])
    eps = pset.control.get("ctrl.eps_sing", 0.05)
    x, v, a = table.x[::5], table.v[::5], table.a[::5]
    tau9, tau4 = pl.feedforward(pset.model, x, v, a, wm, eps)
    assert np.max(np.abs(tau9 - pl.feedforward_eq9(pset.model, x, v, a, wm, eps))) <= 1e-12
    ref4 = pl.feedforward_eq4(pset.model, x, v, a, wm)
    assert np.array_equal(np.isnan(tau4), np.isnan(ref4))
    assert np.nanmax(np.abs(tau4 - ref4)) <= 1e-12 * max(1.0, float(np.nanmax(np.abs(ref4))))


def test_the_initial_guess_spline_and_law_inverse_are_scipys():
    """plan_nlp._natural_spline (the initial guess's path through the crossing points, without importing
    scipy.interpolate) against scipy's CubicSpline(bc_type="natural"), value and two derivatives, for 3 to 5
    knots; plan_nlp._increasing_root against brentq (to its xtol 2e-12) on the quintic time law."""
    from scipy.interpolate import CubicSpline
    from scipy.optimize import brentq
    from fivebar.controller import plan_nlp
    rng = np.random.default_rng(1)
    for n in (3, 4, 5):
        t = np.sort(np.concatenate(([0.0, 1.0], rng.uniform(0.1, 0.9, n - 2))))
        y = rng.normal(size=(n, 2))
        cs = CubicSpline(t, y, bc_type="natural")
        s = np.linspace(0.0, 1.0, 301)
        for k, got in enumerate(plan_nlp._natural_spline(t, y)(s)):
            want = cs(s, k)
            assert np.abs(got - want).max() <= 1e-11 * (1.0 + np.abs(want).max()), (n, k)
    law = lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5  # noqa: E731
    for f in (1e-3, 0.1, 0.37, 0.5, 0.93, 0.999):  # the law is flat at its ends: u ill-conditioned beyond
        u = plan_nlp._increasing_root(law, f)
        assert abs(u - brentq(lambda v: law(v) - f, 0.0, 1.0)) <= 4e-12
        assert abs(law(u) - f) <= 4 * np.finfo(float).eps
