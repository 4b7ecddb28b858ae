"""plant.dynamics (closed form) against pinocchio (plant.pinocchio_model) at random regular states.

The pinocchio model is built independently (tree of two 2R legs with relative joints, armature, a point mass
on leg 1's tip, loop closure from the tip frames), so agreement to 1e-9 relative checks M, c, gravity, the
constraint, the forward DAE, the full inverse dynamics and the paper's IDM (eq. 4) in z = (qa, x).
"""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.plant import pinocchio_model as pm
from fivebar.plant import workspace as ws

N_STATES = 200
SEEDS = {"dextar_like": 20161, "unequal_gravity": 20162}
RTOL = 1e-9

SETS = {
    "dextar_like": params.dextar_like(),
    # unequal links, off-centre CoMs, tilted gravity, different rotors: no symmetry hides a sign error
    "unequal_gravity": params.dextar_like().replace(**{
        "leg1.lp": 0.1, "leg2.ld": 0.07, "leg2.dist.c": 0.02, "leg1.prox.c": 0.07, "leg1.dist.m": 0.08,
        "leg2.prox.Izz": 1.3e-4, "leg2.Ia": 3.5e-4, "ee.m": 0.11, "gravity.x": 2.0, "gravity.y": -9.81}),
}


def rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300))


def random_states(p, seed, n=N_STATES):
    """Constraint-consistent states (z and full coordinates) away from Type 1 and Type 2, with x''."""
    rng = np.random.default_rng(seed)
    (xmin, xmax), (ymin, ymax) = ws.bounding_box(p)
    out = []
    while len(out) < n:
        x = rng.uniform((xmin, ymin), (xmax, ymax))
        if ws.type1_margin(p, x) < 0.005:
            continue
        wm = ws.WORKING_MODES[rng.integers(4)]
        qa = kin.igm(p, x, wm)
        if abs(kin.kappa(p, qa, x)) < 0.1 or min(map(abs, kin.leg_type1_measures(p, qa, x))) < 0.1:
            continue
        s = dyn.State.from_pose(p, x, rng.normal(0.0, 0.5, 2), wm)
        ddx = rng.normal(0.0, 5.0, 2)
        q, dq = s.full(p)
        # q'' consistent with x'': qa'' from eq. (12), passive from the passive map
        Ar, Bm = kin.A_r(p, s.qa, x), kin.B(p, s.qa, x)
        ddqa = -np.linalg.solve(Bm, Ar @ ddx + kin.b_vec(p, s.qa, x, s.dqa, s.dx))
        Jz, vp = dyn.passive_map(p, s)
        ddq = Jz @ np.concatenate((ddqa, ddx)) + vp
        out.append((s, q, dq, ddx, ddq, rng.normal(0.0, 0.5, 2)))
    return out


@pytest.fixture(scope="module", params=list(SETS))
def case(request):
    p = SETS[request.param]
    return p, pm.build(p), random_states(p, seed=SEEDS[request.param])


def test_mass_matrix_and_bias_match_pinocchio_crba_and_nle(case):
    p, model, states = case
    worst_M = worst_c = 0.0
    for _, q, dq, *_ in states:
        worst_M = max(worst_M, rel(dyn.mass_matrix(p, q), model.mass_matrix(q)))
        worst_c = max(worst_c, rel(dyn.bias(p, q, dq), model.nonlinear_effects(q, dq)))
    assert worst_M < RTOL and worst_c < RTOL, (worst_M, worst_c)


def test_loop_closure_and_its_jacobian_match_pinocchio_frames(case):
    p, model, states = case
    for _, q, dq, _, ddq, _ in states[:50]:
        assert np.abs(model.constraint(q)).max() < 1e-15  # the states are on the manifold
        assert rel(dyn.constraint_jacobian(p, q), model.constraint_jacobian(q)) < RTOL
        # Phi_q q'' = gamma is the second derivative of the tip-frame closure
        assert rel(dyn.constraint_jacobian(p, q) @ ddq, dyn.gamma(p, q, dq)) < 1e-9


def test_forward_dynamics_matches_pinocchio_kkt(case):
    p, model, states = case
    worst = 0.0
    for _, q, dq, _, _, tau in states:
        a_ref, mu_ref = model.forward_dynamics(q, dq, tau)
        a, mu = dyn.forward_dynamics(p, q, dq, tau)
        worst = max(worst, rel(a, a_ref), rel(mu, mu_ref))
    assert worst < RTOL, worst


def test_full_inverse_dynamics_matches_pinocchio_rnea(case):
    p, model, states = case
    worst = 0.0
    for _, q, dq, _, ddq, _ in states:
        tau_ref, _ = model.inverse_dynamics(q, dq, ddq)
        worst = max(worst, rel(dyn.full_inverse_dynamics(p, q, dq, ddq), tau_ref))
    assert worst < RTOL, worst


def test_passive_map_and_eq12_match_pinocchio_loop_closure(case):
    """The passive rates and accelerations of plant.dynamics.passive_map, with qa'' from eq. (12), are the
    ones pinocchio's loop closure gives, and the tip frame then moves with the commanded x', x''."""
    p, model, states = case
    for s, q, dq, ddx, ddq, _ in states:
        ddqa = np.array([ddq[0], ddq[2]])
        dq_pin, ddq_pin = model.complete_from_actuated(q, s.dqa, ddqa)
        assert rel(dq, dq_pin) < RTOL and rel(ddq, ddq_pin) < RTOL
        x, dx, ddx_pin = model.end_effector_motion(q, dq_pin, ddq_pin)
        assert rel(x, s.x) < 1e-14 and rel(dx, s.dx) < RTOL and rel(ddx_pin, ddx) < RTOL


def test_paper_idm_eq4_in_z_coordinates_matches_pinocchio_inverse_dynamics(case):
    """tau = w_b - B^T A_r^-T w_d with w_b, w_d from M_z, c_z equals RNEA + loop closure for the same motion
    (the motion built on the pinocchio side from qa', qa'' of eq. 12 and pinocchio's loop closure)."""
    p, model, states = case
    worst = worst9 = 0.0
    for s, q, _, ddx, ddq, _ in states:
        dq_pin, ddq_pin = model.complete_from_actuated(q, s.dqa, np.array([ddq[0], ddq[2]]))
        tau_ref, _ = model.inverse_dynamics(q, dq_pin, ddq_pin)
        worst = max(worst, rel(dyn.idm_eq4(p, s, ddx), tau_ref))
        # away from the band eq. (9) is eq. (4)
        worst9 = max(worst9, rel(dyn.idm_eq9(p, s, ddx, eps_sing=0.05).tau, tau_ref))
    assert worst < RTOL and worst9 < RTOL, (worst, worst9)


def test_energy_matches_pinocchio(case):
    p, model, states = case
    for _, q, dq, *_ in states[:50]:
        assert abs(dyn.energy(p, q, dq) - model.energy(q, dq)) <= RTOL * abs(model.energy(q, dq))


def test_pinocchio_constraint_dynamics_copes_with_the_redundant_z_row_only_when_regularised(case):
    """pin.constraintDynamics with a 3D point constraint: the planar z row is identically zero. With the
    proximal regularisation mu > 0 the result equals the planar KKT solve; with mu = 0 the factorisation of
    the rank-deficient constraint gives no finite answer."""
    p, model, states = case
    worst = 0.0
    for _, q, dq, _, _, tau in states[:40]:
        a_ref, _ = model.forward_dynamics(q, dq, tau)
        a = model.forward_dynamics_constraint_dynamics(q, dq, tau, mu=1e-12)
        worst = max(worst, rel(a, a_ref))
    assert worst < RTOL, worst
    _, q, dq, _, _, tau = states[0]
    a0 = model.forward_dynamics_constraint_dynamics(q, dq, tau, mu=0.0)
    assert not np.all(np.isfinite(a0)) or rel(a0, model.forward_dynamics(q, dq, tau)[0]) > 1e-3


def test_coordinate_map_is_relative_joint_angles():
    q = np.array([0.3, -0.4, 1.9, 2.5])
    np.testing.assert_allclose(pm.PinFiveBar.to_pin(q), [0.3, -0.7, 1.9, 0.6])
    np.testing.assert_allclose(pm.PinFiveBar.from_pin(pm.PinFiveBar.to_pin(q)), q)
