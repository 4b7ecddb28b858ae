"""The C five-bar core (fmu_src/core/fivebar_*.c, built as build/lib/libfivebar_core.so) agrees with the Python
reference (plant.kinematics, plant.dynamics, plant.simulation) at random states, to rounding."""

from __future__ import annotations

import ctypes as C
import math

import numpy as np
import pytest

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant import params
from fivebar.plant.simulation import Plant

D = C.c_double
DP = C.POINTER(C.c_double)
IP = C.POINTER(C.c_int)
RNG_SEED = 20260412
N_STATES = 40


class FbLeg(C.Structure):
    _fields_ = [(n, D) for n in ("lp", "ld", "m_p", "c_p", "I_p", "m_d", "c_d", "I_d", "Ia", "fv", "fc")]


class FbParams(C.Structure):
    _fields_ = [("d", D), ("leg", FbLeg * 2), ("m_e", D), ("gx", D), ("gy", D)]


class FbZState(C.Structure):
    _fields_ = [("qa", D * 2), ("x", D * 2), ("dqa", D * 2), ("dx", D * 2)]


class FbTrig(C.Structure):
    _fields_ = [("c", D * 4), ("s", D * 4)]


def c_params(p: params.FiveBarParams) -> FbParams:
    cp = FbParams()
    cp.d, cp.m_e, cp.gx, cp.gy = p.d, p.m_e, p.gx, p.gy
    for i, leg in enumerate(p.legs):
        for f in FbLeg._fields_:
            setattr(cp.leg[i], f[0], getattr(leg, f[0]))
    return cp


def arr(v, n=None):
    v = np.zeros(n) if v is None else np.asarray(v, dtype=float)
    return (D * len(v))(*v)


def np_(a) -> np.ndarray:
    return np.array(a[:])


@pytest.fixture(scope="module")
def lib(fivebar_core):
    return fivebar_core


def _random_cases():
    """(params, qa, x, dqa, dx, working modes) at regular random poses, with varied parameters and gravity."""
    rng = np.random.default_rng(RNG_SEED)
    base = params.dextar_like()
    cases = []
    while len(cases) < N_STATES:
        scale = {k: v * rng.uniform(0.8, 1.2) for k, v in base.to_dict().items()
                 if k.split(".")[-1] in ("m", "Izz", "Ia", "fv", "fc") or k == "ee.m"}
        p = base.replace(**scale, **{"gravity.x": rng.normal(0, 5), "gravity.y": rng.normal(0, 5)})
        x = np.array([rng.uniform(-0.08, 0.08), rng.uniform(0.03, 0.16)])
        wm = (int(rng.choice([-1, 1])), int(rng.choice([-1, 1])))
        try:
            qa = kin.igm(p, x, wm)
        except kin.KinematicsError:
            continue
        if kin.classify(p, qa, x, type2_tol=0.02, type1_tol=0.02) != kin.Configuration.REGULAR:
            continue
        dx = rng.normal(0, 0.3, 2)
        cases.append((p, qa, x, kin.J_inv(p, qa, x) @ dx, dx, wm))
    return cases


CASES = _random_cases()


def test_kinematics_match_plant_kinematics(lib):
    for p, qa, x, dqa, dx, wm in CASES:
        cp = c_params(p)
        out = arr(None, 2)
        leg = C.c_int()
        assert lib.fb_igm(C.byref(cp), arr(x), (C.c_int * 2)(*wm), out, C.byref(leg)) == 0
        assert np.allclose(np_(out), kin.igm(p, x, wm), rtol=0, atol=1e-13)
        clamped = C.c_int()
        mode = kin.assembly_mode(p, qa, x)
        assert lib.fb_dgm(C.byref(cp), arr(qa), mode, out, C.byref(clamped)) == 0
        assert np.allclose(np_(out), kin.dgm(p, qa, mode).x, atol=1e-13)
        Ar = arr(None, 4)
        lib.fb_A_r(C.byref(cp), arr(qa), arr(x), Ar)
        assert np.allclose(np_(Ar).reshape(2, 2), kin.A_r(p, qa, x), atol=1e-15)
        B = arr(None, 2)
        lib.fb_B(C.byref(cp), arr(qa), arr(x), B)
        assert np.allclose(np.diag(np_(B)), kin.B(p, qa, x), atol=1e-15)
        Ji = arr(None, 4)
        assert lib.fb_J_inv(C.byref(cp), arr(qa), arr(x), Ji) == 0
        assert np.allclose(np_(Ji).reshape(2, 2), kin.J_inv(p, qa, x), rtol=1e-12, atol=1e-12)
        b = arr(None, 2)
        lib.fb_b_vec(C.byref(cp), arr(qa), arr(x), arr(dqa), arr(dx), b)
        assert np.allclose(np_(b), kin.b_vec(p, qa, x, dqa, dx), rtol=1e-12, atol=1e-15)
        lib.fb_kappa.restype = D
        assert lib.fb_kappa(C.byref(cp), arr(qa), arr(x)) == pytest.approx(kin.kappa(p, qa, x), abs=1e-14)
        ts = arr(None, 2)
        lib.fb_t_s(Ar, ts)
        assert np.allclose(np_(ts), kin.t_s(kin.A_r(p, qa, x)), atol=1e-10)
        pa = arr(None, 2)
        lib.fb_passive_angles(C.byref(cp), arr(qa), arr(x), pa)
        assert np.allclose(np_(pa), kin.passive_angles(p, qa, x), atol=1e-14)
        assert lib.fb_classify(C.byref(cp), arr(qa), arr(x)) == 0


def test_the_pose_trig_from_the_igm_triangle_is_the_cos_and_sin_of_the_full_coordinates(lib):
    # fb_igm_trig + fb_trig_passive (the controller's pose, no sin/cos call) against cos, sin of plant.kinematics'
    # full coordinates; fb_trig_z (libm for qa) the same; both to rounding
    for p, qa, x, dqa, dx, wm in CASES:
        cp = c_params(p)
        q = kin.full_coordinates(p, kin.igm(p, x, wm), x)
        out, t, tz, leg = arr(None, 2), FbTrig(), FbTrig(), C.c_int()
        assert lib.fb_igm_trig(C.byref(cp), arr(x), (C.c_int * 2)(*wm), out, C.byref(t), C.byref(leg)) == 0
        assert np.allclose(np_(out), kin.igm(p, x, wm), rtol=0, atol=1e-13)
        lib.fb_trig_passive(C.byref(cp), arr(x), C.byref(t))
        lib.fb_trig_z(C.byref(cp), arr(qa), arr(x), C.byref(tz))
        for got in (t, tz):
            assert np.allclose(np_(got.c), np.cos(q), rtol=0, atol=1e-14)
            assert np.allclose(np_(got.s), np.sin(q), rtol=0, atol=1e-14)
    bad = c_params(CASES[0][0])
    leg = C.c_int()
    assert lib.fb_igm_trig(C.byref(bad), arr([0.0, 1.0]), (C.c_int * 2)(1, 1), arr(None, 2), C.byref(FbTrig()),
                           C.byref(leg)) == 3 and leg.value == 1  # out of reach, as fb_igm


def test_classify_matches_at_type1_type2_and_degenerate_poses(lib):
    p = params.dextar_like()
    cp = c_params(p)
    names = {0: "regular", 1: "type1", 2: "type2", 3: "degenerate"}
    h = math.sqrt(p.leg1.lp ** 2 - (p.d / 2) ** 2)
    qa_deg = np.array([math.atan2(h, p.d / 2), math.atan2(h, -p.d / 2)])  # both elbows at (0, h)
    e1, _ = kin.elbows(p, qa_deg)
    poses = [(qa_deg, e1 + p.leg1.ld * kin.u(0.7))]
    qa_t1 = np.array([1.2, 2.0])  # leg 1 stretched: x on its proximal line
    e1, e2 = kin.elbows(p, qa_t1)
    x_t1 = e1 + p.leg1.ld * kin.u(1.2)
    poses.append((qa_t1, x_t1))
    for qa, x in poses:
        assert names[lib.fb_classify(C.byref(cp), arr(qa), arr(x))] == kin.classify(p, qa, x).value


def _full_state(p, qa, x, dqa, dx):
    s = dyn.State(qa, x, dqa, dx)
    return s.full(p)


def test_full_coordinate_dynamics_match_plant_dynamics(lib):
    lib.fb_energy.restype = D
    lib.fb_potential_energy.restype = D
    for p, qa, x, dqa, dx, _ in CASES:
        cp = c_params(p)
        q, dq = _full_state(p, qa, x, dqa, dx)
        M = arr(None, 16)
        lib.fb_mass_matrix(C.byref(cp), arr(q), M)
        assert np.allclose(np_(M).reshape(4, 4), dyn.mass_matrix(p, q), rtol=1e-14, atol=1e-18)
        c = arr(None, 4)
        lib.fb_bias(C.byref(cp), arr(q), arr(dq), c)
        assert np.allclose(np_(c), dyn.bias(p, q, dq), rtol=1e-12, atol=1e-15)
        g = arr(None, 4)
        lib.fb_gravity_force(C.byref(cp), arr(q), g)
        assert np.allclose(np_(g), dyn.gravity_force(p, q), rtol=1e-12, atol=1e-15)
        f = arr(None, 2)
        lib.fb_friction(C.byref(cp), arr([dq[0], dq[2]]), f)
        assert np.allclose(np_(f), dyn.friction(p, np.array([dq[0], dq[2]])), rtol=1e-13, atol=1e-16)
        phi, Pq, gam = arr(None, 2), arr(None, 8), arr(None, 2)
        lib.fb_constraint(C.byref(cp), arr(q), phi)
        assert np.allclose(np_(phi), dyn.constraint(p, q), atol=1e-15)
        lib.fb_constraint_jacobian(C.byref(cp), arr(q), Pq)
        assert np.allclose(np_(Pq).reshape(2, 4), dyn.constraint_jacobian(p, q), atol=1e-16)
        lib.fb_gamma(C.byref(cp), arr(q), arr(dq), gam)
        assert np.allclose(np_(gam), dyn.gamma(p, q, dq), rtol=1e-12, atol=1e-15)
        tau = np.array([0.3, -0.2])
        ddq, mu = arr(None, 4), arr(None, 2)
        assert lib.fb_forward_dynamics(C.byref(cp), arr(q), arr(dq), arr(tau), 1, ddq, mu) == 0
        ddq_ref, mu_ref = dyn.forward_dynamics(p, q, dq, tau)
        assert np.allclose(np_(ddq), ddq_ref, rtol=1e-10, atol=1e-10)
        assert np.allclose(np_(mu), mu_ref, rtol=1e-10, atol=1e-10)
        # the Schur solve with its torque response (the EKF's x'' and G): q'' as above, d q''/d tau_i the
        # difference q''(tau + e_i) - q''(tau) of the Python model (affine in tau)
        ddq2, resp = arr(None, 4), arr(None, 8)
        assert lib.fb_accel_torque_response(C.byref(cp), arr(q), arr(dq), arr(tau), ddq2, resp) == 0
        assert np.allclose(np_(ddq2), ddq_ref, rtol=1e-10, atol=1e-10)
        for i in (0, 1):
            d = dyn.forward_dynamics(p, q, dq, tau + np.eye(2)[i])[0] - ddq_ref
            assert np.allclose(np_(resp).reshape(4, 2)[:, i], d, rtol=1e-9, atol=1e-9), i
        assert lib.fb_energy(C.byref(cp), arr(q), arr(dq)) == pytest.approx(dyn.energy(p, q, dq), rel=1e-13, abs=1e-16)
        assert lib.fb_potential_energy(C.byref(cp), arr(q)) == pytest.approx(dyn.potential_energy(p, q), rel=1e-13,
                                                                              abs=1e-16)


def test_z_coordinate_quantities_and_idm_match_plant_dynamics(lib):
    lib.fb_singular_weight.restype = D
    for p, qa, x, dqa, dx, _ in CASES:
        cp = c_params(p)
        s = dyn.State(qa, x, dqa, dx)
        cs = FbZState(arr(qa), arr(x), arr(dqa), arr(dx))
        Jz, vp = arr(None, 16), arr(None, 4)
        lib.fb_passive_map(C.byref(cp), C.byref(cs), Jz, vp)
        Jz_ref, vp_ref = dyn.passive_map(p, s)
        assert np.allclose(np_(Jz).reshape(4, 4), Jz_ref, rtol=1e-12, atol=1e-12)
        assert np.allclose(np_(vp), vp_ref, rtol=1e-10, atol=1e-10)
        Mz, cz = arr(None, 16), arr(None, 4)
        lib.fb_z_dynamics(C.byref(cp), C.byref(cs), Mz, cz)
        Mz_ref, cz_ref = dyn.z_dynamics(p, s)
        assert np.allclose(np_(Mz).reshape(4, 4), Mz_ref, rtol=1e-11, atol=1e-14)
        assert np.allclose(np_(cz), cz_ref, rtol=1e-10, atol=1e-12)
        Wb, wb0, Wd, wd0, Ar, B = (arr(None, n) for n in (4, 2, 4, 2, 4, 2))
        assert lib.fb_wbd_affine(C.byref(cp), C.byref(cs), Wb, wb0, Wd, wd0, Ar, B) == 0
        a = dyn.wbd_affine(p, s)
        for got, ref in ((Wb, a.Wb), (wb0, a.wb0), (Wd, a.Wd), (wd0, a.wd0)):
            assert np.allclose(np_(got).reshape(np.shape(ref)), ref, rtol=1e-10, atol=1e-12)
        ddx = np.array([1.5, -0.7])
        tau = arr(None, 2)
        assert lib.fb_idm_eq4(C.byref(cp), C.byref(cs), arr(ddx), tau) == 0
        assert np.allclose(np_(tau), dyn.idm_eq4(p, s, ddx), rtol=1e-9, atol=1e-12)
        # eq. (9) in C is the controller's (laws.c): tests/test_fmu_controller_replay.py checks it against Python
    for k, eps in ((0.0, 0.05), (0.02, 0.05), (0.03, 0.05), (0.0499, 0.05), (0.2, 0.05), (0.1, 0.0)):
        assert lib.fb_singular_weight(D(k), D(eps)) == pytest.approx(dyn.singular_weight(k, eps), abs=1e-15)


def test_integrator_step_matches_the_reference_plant(lib):
    """fb_integrate is plant.simulation.Plant.step: RK4 substeps + projection, the same ceil rule."""
    for p, qa, x, dqa, dx, wm in CASES[:10]:
        cp = c_params(p)
        ref = Plant(p, x[0], x[1], wm, tuple(dx), h_max=1e-4)
        q0, dq0 = ref.state
        q, dq = arr(q0), arr(dq0)
        tau = (0.2, -0.1)
        for H in (1e-3, 7e-4, 2.5e-4):
            assert lib.fb_integrate(C.byref(cp), q, dq, arr(tau), D(H), D(1e-4)) == 0
            ref.step(tau, H)
        qr, dqr = ref.state
        assert np.allclose(np_(q), qr, atol=1e-12)
        assert np.allclose(np_(dq), dqr, atol=1e-10)
        phi = arr(None, 2)
        lib.fb_constraint(C.byref(cp), q, phi)
        assert math.hypot(*np_(phi)) < 1e-14


def test_error_cases_and_dgm_clamp_agree_with_plant_kinematics(lib):
    p = params.dextar_like()
    cp = c_params(p)
    out, leg, clamped = arr(None, 2), C.c_int(), C.c_int()
    # out of reach: both report it, C names the leg
    x = np.array([0.0, 0.3])
    with pytest.raises(kin.UnreachableError):
        kin.igm(p, x, (1, 1))
    assert lib.fb_igm(C.byref(cp), arr(x), (C.c_int * 2)(1, 1), out, C.byref(leg)) == 3 and leg.value == 1
    # on a base joint
    assert lib.fb_igm(C.byref(cp), arr([-p.d / 2, 0.0]), (C.c_int * 2)(1, 1), out, C.byref(leg)) == 2
    # coincident elbows: the DGM has no unique answer
    h = math.sqrt(p.leg1.lp ** 2 - (p.d / 2) ** 2)
    qa = np.array([math.atan2(h, p.d / 2), math.atan2(h, -p.d / 2)])
    with pytest.raises(kin.DegenerateError):
        kin.dgm(p, qa, 1)
    assert lib.fb_dgm(C.byref(cp), arr(qa), 1, out, C.byref(clamped)) == 4
    # circles that miss by a hair (noise at a Type 2 pose): clamped, same point as Python
    qa = np.array([math.pi - 0.3, 0.3])  # elbows far apart
    e1, e2 = kin.elbows(p, qa)
    gap = np.hypot(*(e2 - e1)) - (p.leg1.ld + p.leg2.ld)
    qa_c = qa.copy()
    for _ in range(60):  # bisect the elbow spread to sit just beyond l1d + l2d
        e1, e2 = kin.elbows(p, qa_c)
        gap = np.hypot(*(e2 - e1)) - (p.leg1.ld + p.leg2.ld)
        if 0 < gap < 1e-6:
            break
        qa_c = qa_c + np.array([1, -1]) * (0.5 * gap / p.leg1.lp)
    assert 0 < gap < 1e-4
    ref = kin.dgm(p, qa_c, 1)
    assert ref.clamped
    assert lib.fb_dgm(C.byref(cp), arr(qa_c), 1, out, C.byref(clamped)) == 0 and clamped.value == 1
    assert np.allclose(np_(out), ref.x, atol=1e-13)
