"""The five-bar in pinocchio, built from the same parameter set, as an independent check of ``plant.dynamics``.

Model: a tree of two 2R legs in the xy plane, revolute-z joints with RELATIVE angles,

    pinocchio q_pin = (q11, p1 - q11, q21, p2 - q21) = P q,   q = (q11, p1, q21, p2) our full coordinates,

joints ``leg1_prox`` at A11, ``leg1_dist`` at (l1p, 0) in the proximal body, same for leg 2 at A21. Link
inertias from (m, c, Izz) with the CoM on the link's x axis; rotor inertia through ``model.armature``
(on the proximal joints only); the end-effector point mass on leg 1's distal body at (l1d, 0) (as in the
full coordinates of ``plant.dynamics``); gravity (gx, gy, 0). Frames ``tip1``, ``tip2`` at the distal ends.

The loop closure ``tip1 = tip2`` is a point constraint. In the plane its z row is identically zero
(Jacobian and drift), so the 3-row constraint is rank-deficient: we build the 2-row planar constraint from
``crba``/``nonLinearEffects`` and the frames' Jacobians and classical accelerations, and solve the KKT system
ourselves (``forward_dynamics``). ``forward_dynamics_constraint_dynamics`` tries ``pin.constraintDynamics``
with a 3D ``RigidConstraintModel`` between the two distal joints; with the proximal (regularised) solver it
copes with the redundant row (see ``constraint_dynamics_report``).

Maps into full coordinates (v_pin = P v, a_pin = P a, since P is constant):
M = P^T M_pin P, c = P^T nle_pin, Phi_q = J_pin P, generalized forces tau_full = P^T tau_pin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from fivebar.plant import dynamics as dyn
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

# q_pin = P q
P = np.array([[1.0, 0.0, 0.0, 0.0],
              [-1.0, 1.0, 0.0, 0.0],
              [0.0, 0.0, 1.0, 0.0],
              [0.0, 0.0, -1.0, 1.0]])
P_INV = np.linalg.inv(P)


def _rod_inertia(m: float, c: float, izz: float) -> pin.Inertia:
    # Planar link: only Izz matters; give the other axes the same value so the inertia is positive definite.
    return pin.Inertia(m, np.array([c, 0.0, 0.0]), np.diag([izz, izz, izz]))


@dataclass
class PinFiveBar:
    """A pinocchio model + data of the five-bar tree, its tip frames and the loop-closure constraint."""

    params: FiveBarParams
    model: pin.Model
    data: pin.Data
    tip1: int  # frame ids
    tip2: int
    dist1: int  # joint ids of the distal joints
    dist2: int

    # --------------------------------------------------------------------------- coordinate maps
    @staticmethod
    def to_pin(q: Vec) -> Vec:
        """q_pin = P q (also for velocities and accelerations)."""
        return P @ np.asarray(q, dtype=float)

    @staticmethod
    def from_pin(q_pin: Vec) -> Vec:
        return P_INV @ np.asarray(q_pin, dtype=float)

    # --------------------------------------------------------------------------- tree dynamics in full coordinates
    def mass_matrix(self, q: Vec) -> Vec:
        """M(q) in full coordinates, from crba (armature included)."""
        M = pin.crba(self.model, self.data, self.to_pin(q))
        M = np.triu(M) + np.triu(M, 1).T
        return P.T @ M @ P

    def nonlinear_effects(self, q: Vec, dq: Vec) -> Vec:
        """c(q, q') (Coriolis, centrifugal, gravity) in full coordinates, from nonLinearEffects."""
        return P.T @ pin.nonLinearEffects(self.model, self.data, self.to_pin(q), self.to_pin(dq))

    def rnea(self, q: Vec, dq: Vec, ddq: Vec) -> Vec:
        """Generalized forces M q'' + c in full coordinates from pinocchio's RNEA (+ armature a'')."""
        qp, vp, ap = self.to_pin(q), self.to_pin(dq), self.to_pin(ddq)
        tau = pin.rnea(self.model, self.data, qp, vp, ap)
        # RNEA may or may not carry the rotor inertia depending on the pinocchio version: check against crba.
        if not self._rnea_has_armature:
            tau = tau + self.model.armature * ap
        return P.T @ tau

    # --------------------------------------------------------------------------- planar loop closure
    def _tip_kinematics(self, q: Vec, dq: Vec) -> tuple[Vec, Vec, Vec]:
        """Phi (2,), Phi_q in full coordinates (2x4) and the drift d(Phi_q) q' (2,)."""
        m, d = self.model, self.data
        qp, vp = self.to_pin(q), self.to_pin(dq)
        pin.forwardKinematics(m, d, qp, vp, np.zeros(m.nv))
        pin.computeJointJacobians(m, d, qp)
        pin.updateFramePlacements(m, d)
        ref = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        phi = (d.oMf[self.tip1].translation - d.oMf[self.tip2].translation)[:2]
        J = (pin.getFrameJacobian(m, d, self.tip1, ref) - pin.getFrameJacobian(m, d, self.tip2, ref))[:2]
        drift = (pin.getFrameClassicalAcceleration(m, d, self.tip1, ref).linear
                 - pin.getFrameClassicalAcceleration(m, d, self.tip2, ref).linear)[:2]
        return phi, J @ P, drift

    def constraint(self, q: Vec) -> Vec:
        """Phi = tip1 - tip2 [m], planar rows."""
        return self._tip_kinematics(q, np.zeros(4))[0]

    def constraint_jacobian(self, q: Vec) -> Vec:
        """Phi_q (2x4) in full coordinates, from the frames' Jacobians."""
        return self._tip_kinematics(q, np.zeros(4))[1]

    def complete_from_actuated(self, q: Vec, dqa: Vec, ddqa: Vec) -> tuple[Vec, Vec]:
        """(q', q'') in full coordinates from the actuated rates, the passive ones from the loop closure.

        Phi_q q' = 0 and Phi_q q'' = -d(Phi_q) q' (pinocchio's frame Jacobians and classical accelerations),
        solved for (p1', p2') and (p1'', p2''): independent of plant.dynamics.passive_map.
        """
        act, pas = [0, 2], [1, 3]
        _, Pq, _ = self._tip_kinematics(q, np.zeros(4))
        dq = np.zeros(4)
        dq[act] = dqa
        dq[pas] = -np.linalg.solve(Pq[:, pas], Pq[:, act] @ np.asarray(dqa, dtype=float))
        _, Pq, drift = self._tip_kinematics(q, dq)
        ddq = np.zeros(4)
        ddq[act] = ddqa
        ddq[pas] = np.linalg.solve(Pq[:, pas], -drift - Pq[:, act] @ np.asarray(ddqa, dtype=float))
        return dq, ddq

    def end_effector_motion(self, q: Vec, dq: Vec, ddq: Vec) -> tuple[Vec, Vec, Vec]:
        """x, x', x'' of frame tip1 (in the plane)."""
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, self.to_pin(q), self.to_pin(dq), self.to_pin(ddq))
        pin.updateFramePlacements(m, d)
        ref = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        return (d.oMf[self.tip1].translation[:2].copy(),
                pin.getFrameVelocity(m, d, self.tip1, ref).linear[:2].copy(),
                pin.getFrameClassicalAcceleration(m, d, self.tip1, ref).linear[:2].copy())

    def forward_dynamics(self, q: Vec, dq: Vec, tau: Vec, with_friction: bool = True) -> tuple[Vec, Vec]:
        """q'' (full coordinates) and multipliers mu of the closed chain, 2-row planar constraint, own KKT."""
        M = self.mass_matrix(q)
        c = self.nonlinear_effects(q, dq)
        _, Pq, drift = self._tip_kinematics(q, dq)
        K = np.zeros((6, 6))
        K[:4, :4], K[:4, 4:], K[4:, :4] = M, -Pq.T, Pq
        rhs = np.concatenate((dyn.generalized_input(self.params, dq, tau, with_friction) - c, -drift))
        sol = np.linalg.solve(K, rhs)
        return sol[:4], sol[4:]

    def inverse_dynamics(self, q: Vec, dq: Vec, ddq: Vec, with_friction: bool = True) -> tuple[Vec, Vec]:
        """Actuator torques (and multipliers) producing a constraint-consistent q'', from RNEA."""
        lhs = self.rnea(q, dq, ddq) - dyn.generalized_input(self.params, dq, np.zeros(2), with_friction)
        _, Pq, _ = self._tip_kinematics(q, dq)
        A = np.zeros((4, 4))
        A[0, 0] = A[2, 1] = 1.0
        A[:, 2:] = Pq.T
        sol = np.linalg.solve(A, lhs)
        return sol[:2], sol[2:]

    def energy(self, q: Vec, dq: Vec) -> float:
        """Kinetic (incl. rotors) + potential energy [J], from pinocchio."""
        qp, vp = self.to_pin(q), self.to_pin(dq)
        T = pin.computeKineticEnergy(self.model, self.data, qp, vp)
        # pinocchio 4 counts the rotor inertia (armature) in the kinetic energy; older versions do not.
        M = pin.crba(self.model, self.data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        arm = 0.5 * float(np.sum(self.model.armature * vp * vp))
        if abs(T - (0.5 * float(vp @ M @ vp) - arm)) < 1e-12 * max(1.0, abs(T)):
            T += arm
        V = pin.computePotentialEnergy(self.model, self.data, qp)
        return float(T + V)

    # --------------------------------------------------------------------------- pinocchio's own constraint solver
    def forward_dynamics_constraint_dynamics(self, q: Vec, dq: Vec, tau: Vec, with_friction: bool = True,
                                             mu: float = 1e-12, max_iter: int = 50) -> Vec:
        """q'' (full coordinates) from pin.constraintDynamics with a 3D point constraint tip1 = tip2.

        The z row of the 3D constraint is redundant in the plane; the proximal solver (mu > 0) handles it.
        No Baumgarte correction: the state is expected on the constraint manifold.
        """
        m = self.model
        l1, l2 = self.params.leg1.ld, self.params.leg2.ld
        cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, m,
                                      self.dist1, pin.SE3(np.eye(3), np.array([l1, 0.0, 0.0])),
                                      self.dist2, pin.SE3(np.eye(3), np.array([l2, 0.0, 0.0])),
                                      pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        models = pin.StdVec_RigidConstraintModel()
        models.append(cm)
        datas = pin.StdVec_RigidConstraintData()
        datas.append(cm.createData())
        data = m.createData()
        pin.initConstraintDynamics(m, data, models, datas)
        settings = pin.ProximalSettings(1e-14, mu, max_iter)
        u = self.to_pin_forces(dyn.generalized_input(self.params, dq, tau, with_friction))
        a = pin.constraintDynamics(m, data, self.to_pin(q), self.to_pin(dq), u, models, datas, settings)
        return self.from_pin(a)

    @staticmethod
    def to_pin_forces(tau_full: Vec) -> Vec:
        """Generalized forces in full coordinates -> pinocchio's: tau_pin = P^-T tau_full."""
        return P_INV.T @ np.asarray(tau_full, dtype=float)

    @property
    def _rnea_has_armature(self) -> bool:
        if not hasattr(self, "_rnea_arm"):
            m, d = self.model, self.data
            qp = np.array([0.3, 0.7, 2.1, -0.9])
            a = np.array([1.0, -2.0, 0.5, 3.0])
            g = m.gravity.linear.copy()
            m.gravity.linear = np.zeros(3)
            t = pin.rnea(m, d, qp, np.zeros(4), a)
            Mp = pin.crba(m, d, qp)
            Mp = np.triu(Mp) + np.triu(Mp, 1).T
            m.gravity.linear = g
            self._rnea_arm = bool(np.allclose(t, Mp @ a, rtol=1e-12, atol=1e-14))
        return self._rnea_arm


def build(p: FiveBarParams) -> PinFiveBar:
    """The pinocchio model of the five-bar of parameter set p (see the module docstring for the coordinates)."""
    model = pin.Model()
    model.name = f"fivebar_{p.name}"
    ids = {}
    for i, (leg, ax) in enumerate(((p.leg1, -p.d / 2.0), (p.leg2, p.d / 2.0)), start=1):
        jp = model.addJoint(0, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([ax, 0.0, 0.0])), f"leg{i}_prox")
        model.appendBodyToJoint(jp, _rod_inertia(leg.m_p, leg.c_p, leg.I_p), pin.SE3.Identity())
        jd = model.addJoint(jp, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([leg.lp, 0.0, 0.0])),
                            f"leg{i}_dist")
        model.appendBodyToJoint(jd, _rod_inertia(leg.m_d, leg.c_d, leg.I_d), pin.SE3.Identity())
        if i == 1 and p.m_e > 0:
            # end-effector point mass on leg 1's tip (zero rotational inertia about its own centre)
            model.appendBodyToJoint(jd, pin.Inertia(p.m_e, np.array([leg.ld, 0.0, 0.0]), np.zeros((3, 3))),
                                    pin.SE3.Identity())
        fid = model.addFrame(pin.Frame(f"tip{i}", jd, pin.SE3(np.eye(3), np.array([leg.ld, 0.0, 0.0])),
                                       pin.FrameType.OP_FRAME))
        ids[i] = (jd, fid)
    model.armature = np.array([p.leg1.Ia, 0.0, p.leg2.Ia, 0.0])
    model.gravity.linear = np.array([p.gx, p.gy, 0.0])
    return PinFiveBar(p, model, model.createData(), ids[1][1], ids[2][1], ids[1][0], ids[2][0])


def constraint_dynamics_report(pm: PinFiveBar, q: Vec, dq: Vec, tau: Vec) -> dict[str, float]:
    """How pin.constraintDynamics (3D point constraint, redundant z row) compares with the planar KKT solve."""
    ref, _ = pm.forward_dynamics(q, dq, tau)
    out: dict[str, float] = {}
    for mu in (0.0, 1e-12, 1e-8):
        try:
            a = pm.forward_dynamics_constraint_dynamics(q, dq, tau, mu=mu)
            out[f"mu={mu:g}"] = float(np.max(np.abs(a - ref)) / max(1e-300, np.max(np.abs(ref))))
        except Exception as exc:  # report, not crash: this is the experiment
            out[f"mu={mu:g}"] = float("nan")
            out[f"mu={mu:g} error"] = str(exc)  # type: ignore[assignment]
    return out


__all__ = ["PinFiveBar", "build", "P", "constraint_dynamics_report"]
