"""controller.estimators: the EKF carries the pose through kappa = 0 where the paper's DGM amplifies quantization.

The data: a closed-loop run on the default trajectory, controlled from the exact pose (so the estimators
under test do not influence the motion), up to just after the first crossing. The 2^17-count encoder
readings and the applied torque are then replayed into each estimator offline.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller import estimators as est
from fivebar.controller.reference_player import ReferencePlayer
from fivebar.plant import dynamics as dyn
from fivebar.plant.params import dextar_like
from fivebar.plant.simulation import Plant

P = dextar_like()
H = 1e-3


@pytest.fixture(scope="module")
def exact_pose_run():
    r = cl.run(cl.Scenario(law=0, method=1, pose_source=1, t_end=1.15))
    player = ReferencePlayer(r.scenario.ref_file)
    return r, player.meta


def _replay(estimator: est.PoseEstimator, S: dict, mode0: int) -> tuple[np.ndarray, np.ndarray]:
    n = len(S["t"])
    X = np.zeros((n, 2))
    status = np.zeros(n, dtype=int)
    for k in range(n):
        m = est.Measurement(np.array([S["q11_meas"][k], S["q21_meas"][k]]), np.zeros(2), np.zeros(2))
        e = (estimator.initialize(0.0, m, np.zeros(2), mode0) if k == 0 else estimator.update(S["t"][k], m))
        X[k], status[k] = e.x, e.status
        estimator.predict(np.array([S["tau1"][k], S["tau2"][k]]), H)
    return X, status


def test_ekf_carries_the_pose_through_the_crossing_where_the_dgm_amplifies_quantization(exact_pose_run):
    r, meta = exact_pose_run
    S = r.series
    t_star = meta["crossings"][0]["t"]
    logs: list[str] = []
    ekf = est.EKFEstimator(P, (-1, 1), counts_per_rev=2 ** 17, log=logs.append)
    X_ekf, st_ekf = _replay(ekf, S, 1)
    dgm = est.DGMEstimator(P, (-1, 1), eps=0.05, fc=50.0)
    X_dgm, st_dgm = _replay(dgm, S, 1)
    true = np.column_stack((S["x"], S["y"]))
    err_ekf = np.hypot(*(X_ekf - true).T)
    err_dgm = np.hypot(*(X_dgm - true).T)
    near = np.abs(S["t"] - t_star) < 0.02
    assert (st_ekf == 0).all() and (st_dgm == 0).all()
    assert err_ekf.max() < 0.1e-3  # 0.1 mm through the whole crossing
    # one count (48 urad) becomes ~sqrt(l_d l_p dq) ~ 0.6 mm along t_s at kappa = 0 in the DGM
    assert err_dgm[near].max() > 0.2e-3
    assert err_dgm[near].max() > 5 * err_ekf[near].max()
    # the explicit branch decision: one logged change, +1 -> -1, just after t*
    changes = [m for m in logs if "assembly mode +1 -> -1" in m]
    assert len(changes) == 1 and len(logs) == 1
    t_change = float(changes[0].split()[2])
    assert t_star < t_change < t_star + 0.02


def test_model_acceleration_from_torque_matches_the_plant():
    plant = Plant(P, 0.0, 0.09, (-1, 1), (0.05, -0.08), 1e-5, 0)
    y0 = plant.outputs()
    tau = np.array([0.03, -0.02])
    a = est.accel_from_torque(P, np.array([y0["x"], y0["y"]]), np.array([y0["vx"], y0["vy"]]), tau, (-1, 1))
    h = 1e-5
    plant.step(tau, h)
    y1 = plant.outputs()
    fd = (np.array([y1["vx"], y1["vy"]]) - np.array([y0["vx"], y0["vy"]])) / h
    assert np.allclose(a, fd, rtol=1e-3, atol=1e-4)


def test_ekf_reports_divergence_when_the_encoders_disagree_for_long():
    x0 = np.array([0.0, 0.11])
    s = dyn.State.from_pose(P, x0, np.zeros(2), (-1, 1))
    ekf = est.EKFEstimator(P, (-1, 1), counts_per_rev=2 ** 17)
    m = est.Measurement(s.qa, np.zeros(2), np.zeros(2))
    assert ekf.initialize(0.0, m, np.zeros(2), 1).status == 0
    bad = est.Measurement(s.qa + np.array([0.03, -0.03]), np.zeros(2), np.zeros(2))
    codes = []
    for k in range(1, 60):
        ekf.predict(np.zeros(2), H)
        codes.append(ekf.update(k * H, bad).status)
    assert est.STATUS_DIVERGED in codes


def test_dgm_reports_no_assembly_when_the_circles_miss():
    dgm = est.DGMEstimator(P, (-1, 1))
    m = est.Measurement(np.array([math.pi, 0.0]), np.zeros(2), np.zeros(2))  # elbows 0.298 m apart
    e = dgm.initialize(0.0, m, np.zeros(2), 1)
    assert e.status == est.STATUS_NO_ASSEMBLY and "cannot meet" in e.message


def test_make_estimator_chooses_by_method_and_pose_source():
    settings = {"est.eps": 0.05, "est.fc": 50.0, "est.hysteresis": 0.01, "encoder.counts_per_rev": 2 ** 17,
                "encoder.noise_std": 0.0, "est.accel_std": 0.2, "est.pose_std": 1e-6}
    names = {(m, ps): est.make_estimator(m, ps, P, (-1, 1), settings).name for m in (0, 1) for ps in (0, 1)}
    assert names == {(0, 0): "dgm", (1, 0): "ekf", (0, 1): "external-fd", (1, 1): "external"}
    with pytest.raises(ValueError, match="est.method = 7"):
        est.make_estimator(7, 0, P, (-1, 1), settings)


def test_ekf_flags_joint_readings_that_fit_no_assembly_at_once():
    x0 = np.array([0.0, 0.11])
    s = dyn.State.from_pose(P, x0, np.zeros(2), (-1, 1))
    ekf = est.EKFEstimator(P, (-1, 1))
    ekf.initialize(0.0, est.Measurement(s.qa, np.zeros(2), np.zeros(2)), np.zeros(2), 1)
    ekf.predict(np.zeros(2), H)
    e = ekf.update(H, est.Measurement(np.array([math.pi, 0.0]), np.zeros(2), np.zeros(2)))
    assert e.status == est.STATUS_NO_ASSEMBLY and "cannot meet" in e.message


# ---- the DGM estimate near the locus (issue 22, docs/dgm_near_locus.md)

def _locus_pose(p) -> np.ndarray:
    """A pose on the Type 2 locus of p: bisection between the default trajectory's start and its turning point."""
    from fivebar.controller.reference_player import ReferencePlayer
    from fivebar.controller import trajectory as trj
    pl = ReferencePlayer(trj.default_path("ts"))
    a, b = pl.first()[0], pl.sample(pl.meta["crossings"][0]["t"] + 0.5)[0]
    ka = est.pose_kappa(p, a, (-1, 1))[1]
    assert ka * est.pose_kappa(p, b, (-1, 1))[1] < 0
    for _ in range(60):
        m = 0.5 * (a + b)
        if est.pose_kappa(p, m, (-1, 1))[1] * ka > 0:
            a = m
        else:
            b = m
    return 0.5 * (a + b)


def _pose_at_kappa(p, target: float) -> np.ndarray:
    """A pose near the locus with kappa ~ target (moving from the locus pose towards the trajectory's start)."""
    from fivebar.controller.reference_player import ReferencePlayer
    from fivebar.controller import trajectory as trj
    xs, x0 = _locus_pose(p), ReferencePlayer(trj.default_path("ts")).first()[0]
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if est.pose_kappa(p, xs + mid * (x0 - xs), (-1, 1))[1] < target else (lo, mid)
    return xs + lo * (x0 - xs)


def test_dgm_branch_in_the_band_is_the_one_nearest_the_reference_pose_and_logged():
    from fivebar.plant import kinematics as kin
    x = _pose_at_kappa(P, 0.1)  # inside the band est.eps = 0.2
    q = kin.igm(P, x, (-1, 1))
    xp, xm = kin.dgm(P, q, 1).x, kin.dgm(P, q, -1).x
    assert np.allclose(xp, x, atol=1e-12) and np.hypot(*(xp - xm)) > 1e-3
    for x_ref, want in ((xm, -1), (xp, +1), (None, +1)):
        logs: list[str] = []
        dgm = est.DGMEstimator(P, (-1, 1), eps=0.2, log=logs.append)
        assert dgm.initialize(0.0, est.Measurement(q, np.zeros(2), np.zeros(2)), np.zeros(2), 1).kappa < 0.2
        dgm.predict(np.zeros(2), H)
        e = dgm.update(H, est.Measurement(q, np.zeros(2), np.zeros(2), x_ref=x_ref))
        assert e.status == 0 and e.assembly_mode == want
        assert np.allclose(e.x, xp if want == 1 else xm)
        if want == -1:
            assert logs == [f"t = 0.0010 s: dgm: DGM branch +1 -> -1 (nearest the reference pose, "
                            f"kappa_est = {est.pose_kappa(P, xp, (-1, 1))[1]:+.4f})"]
        else:
            assert logs == []
    # outside the band the reference pose decides nothing: continuity (no assembly-mode change is possible there)
    x = _pose_at_kappa(P, 0.5)
    q = kin.igm(P, x, (-1, 1))
    dgm = est.DGMEstimator(P, (-1, 1), eps=0.2)
    dgm.initialize(0.0, est.Measurement(q, np.zeros(2), np.zeros(2)), np.zeros(2), 1)
    e = dgm.update(H, est.Measurement(q, np.zeros(2), np.zeros(2), x_ref=kin.dgm(P, q, -1).x))
    assert e.assembly_mode == 1 and np.allclose(e.x, x)


@pytest.mark.parametrize("dl,status", [(1.5e-4, est.STATUS_OK), (1e-3, est.STATUS_NO_ASSEMBLY)])
def test_dgm_circles_that_miss_within_the_calibration_tolerance_keep_the_branch_beyond_it_status_3(dl, status):
    """Readings of a robot whose distal links are dl longer than the controller's model, at its locus: the model's
    circles miss by 2 dl. Up to ASSEMBLY_MISS_TOL (1 mm) the estimate is their closest point (x+ = x-: the
    current branch stays, whatever the reference), beyond it status 3 (a reading that fits no branch)."""
    from fivebar.plant import kinematics as kin
    long = P.replace(**{"leg1.ld": P.leg1.ld + dl, "leg2.ld": P.leg2.ld + dl})
    xs = _locus_pose(long)
    q = kin.igm(long, xs, (-1, 1))
    x0 = _pose_at_kappa(P, 0.1)
    q0 = kin.igm(P, x0, (-1, 1))
    dgm = est.DGMEstimator(P, (-1, 1), eps=0.2)
    dgm.initialize(0.0, est.Measurement(q0, np.zeros(2), np.zeros(2)), np.zeros(2), -1)
    e = dgm.update(H, est.Measurement(q, np.zeros(2), np.zeros(2), x_ref=kin.dgm(P, q0, 1).x))
    assert e.status == status, e.message
    if status == est.STATUS_OK:
        xp, xm = kin.dgm(P, q, 1, est.ASSEMBLY_MISS_TOL), kin.dgm(P, q, -1, est.ASSEMBLY_MISS_TOL)
        assert xp.clamped and np.array_equal(xp.x, xm.x)  # one point: the readings tell no branch apart
        assert e.assembly_mode == -1 and np.array_equal(e.x, xm.x) and abs(e.kappa) < 0.01
    else:
        assert "cannot meet" in e.message and e.message.startswith("DGM: ")


def test_quadratic_slope_is_exact_on_a_parabola_and_the_dgm_velocity_uses_it():
    t = [k * 1e-3 for k in range(est.VEL_WINDOW)]
    y = [3.0 + 2.0 * tk - 5.0 * tk * tk for tk in t]
    assert est.quadratic_slope(t, y) == pytest.approx(2.0 - 10.0 * t[-1], abs=1e-9)
    assert est.quadratic_slope([1.0], [2.0]) == 0.0  # one sample: no slope
