"""plant.simulation: the reference plant (RK4 + projection on full coordinates) through Type 2 singularities."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.plant.simulation import OUTPUT_NAMES, Plant, _Model, simulate_open_loop

P = params.dextar_like()
P_GRAVITY = P.replace(**{"gravity.y": -9.81})
WM = (-1, 1)  # elbows out
# Above the Type 2 loop of working modes (-1, +1) (it tops out at y = 0.0845 m), moving down through it.
X0, V0 = (0.0, 0.11), (0.02, -0.3)


@pytest.fixture(scope="module")
def coast():
    return simulate_open_loop(P, *X0, working_modes=WM, init_v=V0, t_end=2.0, comm_step=1e-3, h_max=1e-4,
                              with_friction=False)


def _check_coast(r, l_sum):
    k = r["kappa"]
    flips = np.nonzero(np.diff(np.sign(k)) != 0)[0]
    assert len(flips) >= 1, "never crossed kappa = 0"
    assert r["assembly_mode"][0] == 1 and -1 in r["assembly_mode"]
    # the first crossing is through the Type 2 locus (distal links aligned, elbows l1d + l2d apart),
    # not through the degenerate set (elbows coincide)
    i = flips[0]
    dp = r["p2"][i] - r["p1"][i]
    assert math.cos(dp) < -0.99
    q = np.array([r["q11"][i], r["p1"][i], r["q21"][i], r["p2"][i]])
    e1, e2 = kin.elbows(P, np.array([q[0], q[2]]))
    assert abs(np.hypot(*(e2 - e1)) - l_sum) < 2e-3
    E = r["energy"]
    drift = np.abs(E - E[0]).max() / abs(E[0])
    return drift, r["constraint_error"].max()


def test_unactuated_frictionless_coast_through_type2_changes_assembly_mode_and_conserves_energy(coast):
    drift, cerr = _check_coast(coast, 0.18)
    assert drift < 1e-6, drift
    assert cerr < 1e-9, cerr


def test_coast_with_gravity_conserves_energy_through_type2():
    r = simulate_open_loop(P_GRAVITY, *X0, working_modes=WM, init_v=V0, t_end=2.0, comm_step=1e-3,
                           with_friction=False)
    drift, cerr = _check_coast(r, 0.18)
    assert drift < 1e-6, drift
    assert cerr < 1e-9, cerr
    # gravity did work: kinetic energy was exchanged with potential energy
    v2 = r["vx"] ** 2 + r["vy"] ** 2
    assert v2.max() > 4.0 * v2[0]


def test_friction_dissipates_energy_monotonically():
    r = simulate_open_loop(P, *X0, working_modes=WM, init_v=V0, t_end=0.5, comm_step=1e-3, with_friction=True)
    dE = np.diff(r["energy"])
    assert dE.max() < 1e-12
    assert r["energy"][-1] < 0.5 * r["energy"][0]


def test_first_row_is_the_initial_state_and_rows_are_communication_points(coast):
    r = coast
    assert set(r) == {"time", *OUTPUT_NAMES}
    assert len(r["time"]) == 2001 and all(len(v) == 2001 for v in r.values())
    np.testing.assert_allclose(r["time"][:3], [0.0, 1e-3, 2e-3], atol=1e-15)
    assert r["time"][-1] == pytest.approx(2.0, abs=1e-12)
    np.testing.assert_allclose([r["x"][0], r["y"][0]], X0, atol=1e-15)
    np.testing.assert_allclose([r["vx"][0], r["vy"][0]], V0, atol=1e-14)
    qa = kin.igm(P, np.array(X0), WM)
    np.testing.assert_allclose([r["q11"][0], r["q21"][0]], qa, atol=1e-15)
    dqa = kin.J_inv(P, qa, np.array(X0)) @ np.array(V0)
    np.testing.assert_allclose([r["dq11"][0], r["dq21"][0]], dqa, atol=1e-14)
    assert r["constraint_error"][0] < 1e-15
    assert r["kappa"][0] == pytest.approx(kin.kappa(P, qa, np.array(X0)), abs=1e-14)


def test_outputs_are_consistent_with_the_kinematics(coast):
    r = coast
    for i in range(0, 2001, 97):
        q = np.array([r["q11"][i], r["p1"][i], r["q21"][i], r["p2"][i]])
        np.testing.assert_allclose(kin.end_effector(P, q), [r["x"][i], r["y"][i]], atol=1e-15)
        assert r["kappa"][i] == pytest.approx(math.sin(r["p2"][i] - r["p1"][i]), abs=1e-15)
        assert r["assembly_mode"][i] == np.sign(r["kappa"][i])
        dq = np.array([r["dq11"][i], 0.0, r["dq21"][i], 0.0])
        assert np.isfinite(dq).all()


def test_forward_dynamics_solves_the_kkt_system_of_the_full_coordinate_terms():
    """The one Python forward dynamics (Schur complement, scalar) against the 6x6 KKT system assembled from
    plant.dynamics' mass matrix, bias, friction, constraint Jacobian and gamma, solved by numpy."""
    rng = np.random.default_rng(21)
    for p in (P, P_GRAVITY.replace(**{"gravity.x": 3.0, "leg2.ld": 0.07, "leg2.dist.c": 0.03})):
        for friction in (True, False):
            m = _Model(p, friction)
            for _ in range(100):
                q, dq, tau = rng.uniform(-3, 3, 4), rng.normal(0, 2, 4), rng.normal(0, 0.5, 2)
                Pq = dyn.constraint_jacobian(p, q)
                K = np.zeros((6, 6))
                K[:4, :4], K[:4, 4:], K[4:, :4] = dyn.mass_matrix(p, q), -Pq.T, Pq
                rhs = np.concatenate((dyn.generalized_input(p, dq, tau, friction) - dyn.bias(p, q, dq),
                                      dyn.gamma(p, q, dq)))
                sol = np.linalg.solve(K, rhs)
                ddq, mu = dyn.forward_dynamics(p, q, dq, tau, with_friction=friction)
                assert np.abs(ddq - sol[:4]).max() <= 1e-12 * np.abs(sol[:4]).max()
                assert np.abs(mu - sol[4:]).max() <= 1e-10 * max(1.0, np.abs(sol[4:]).max())
                assert m.accel(list(q), list(dq), *tau) == list(ddq)  # the plant stepper uses it


def _torque(t):
    return (0.05 * math.sin(20 * t), -0.03 + 0.04 * math.cos(13 * t))


def test_communication_step_is_split_into_ceil_substeps_with_torque_held():
    # H = 2.5e-4 with h_max = 1e-4 means 3 substeps of H/3 each: the same as 3 steps of H/3 with h_max = H/3
    a = Plant(P, *X0, WM, V0, h_max=1e-4)
    b = Plant(P, *X0, WM, V0, h_max=2.5e-4 / 3)
    for k in range(40):
        tau = _torque(k * 2.5e-4)
        a.step(tau, 2.5e-4)
        for _ in range(3):
            b.step(tau, 2.5e-4 / 3)
    np.testing.assert_allclose(a.state[0], b.state[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(a.state[1], b.state[1], rtol=0, atol=1e-12)
    # H an exact multiple of h_max takes exactly H / h_max substeps (the -1e-12 guard), not one more
    c = Plant(P, *X0, WM, V0, h_max=1e-4)
    d = Plant(P, *X0, WM, V0, h_max=1e-4 * (1 + 1e-9))
    c.step((0.1, 0.1), 1e-3)
    d.step((0.1, 0.1), 1e-3)
    np.testing.assert_allclose(c.state[0], d.state[0], rtol=0, atol=1e-15)


def test_torque_is_sampled_at_each_communication_step_start():
    calls = []

    def tau_of_t(t):
        calls.append(t)
        return _torque(t)

    r = simulate_open_loop(P, *X0, working_modes=WM, tau_of_t=tau_of_t, t_end=0.05, comm_step=1e-3)
    np.testing.assert_allclose(calls, np.arange(50) * 1e-3, atol=1e-15)
    # and the same run by hand with the stepper
    pl = Plant(P, *X0, WM)
    for t in calls:
        pl.step(_torque(t), 1e-3)
    assert pl.outputs()["x"] == r["x"][-1] and pl.outputs()["q21"] == r["q21"][-1]


def test_actuated_run_is_converged_far_below_the_fmu_agreement_tolerance():
    """Halving h_max moves the end effector by < 1e-9 m over 0.3 s of torque-driven motion through Type 2:
    the reference is accurate enough to judge the C plant at 1e-6 m."""
    kw = dict(working_modes=WM, init_v=V0, tau_of_t=_torque, t_end=0.3, comm_step=1e-3)
    r1 = simulate_open_loop(P, *X0, h_max=1e-4, **kw)
    r2 = simulate_open_loop(P, *X0, h_max=5e-5, **kw)
    assert len(np.unique(r1["assembly_mode"])) == 2
    assert np.hypot(r1["x"] - r2["x"], r1["y"] - r2["y"]).max() < 1e-9


def test_encoder_outputs_are_quantised_to_the_counts():
    counts = 2 ** 17
    D = 2 * math.pi / counts
    r0 = simulate_open_loop(P, *X0, working_modes=WM, init_v=V0, t_end=0.05, comm_step=1e-3)
    r = simulate_open_loop(P, *X0, working_modes=WM, init_v=V0, t_end=0.05, comm_step=1e-3,
                           counts_per_rev=counts)
    for key in ("q11", "q21"):
        ticks = r[key] / D
        np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)
        assert np.abs(r[key] - r0[key]).max() <= 0.5 * D + 1e-15
        assert np.abs(r[key] - r0[key]).max() > 0.05 * D  # really quantised
    for key in ("x", "y", "dq11", "kappa"):  # true quantities are untouched
        np.testing.assert_array_equal(r[key], r0[key])


def test_projection_returns_a_perturbed_state_to_the_constraint_manifold():
    pl = Plant(P, *X0, WM, V0)
    q, dq = pl.state
    pl.state = (q + np.array([1e-6, -2e-6, 3e-6, 1e-6]), dq + np.array([1e-3, 0.0, -1e-3, 2e-3]))
    assert pl.outputs()["constraint_error"] > 1e-7
    pl.step((0.0, 0.0), 1e-4)
    q, dq = pl.state
    assert np.hypot(*dyn.constraint(P, q)) < 1e-14
    assert np.abs(dyn.constraint_jacobian(P, q) @ dq).max() < 1e-14


def test_bad_solver_settings_are_named():
    with pytest.raises(ValueError, match="h_max = 0"):
        Plant(P, *X0, WM, h_max=0.0)
    with pytest.raises(ValueError, match="counts_per_rev = -1"):
        Plant(P, *X0, WM, counts_per_rev=-1)
    with pytest.raises(kin.UnreachableError, match="out of reach"):
        Plant(P, 0.5, 0.5)
