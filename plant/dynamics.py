"""Exact rigid-body dynamics of the five-bar (design section 4) and the paper's quantities.

Two coordinate sets:
- full coordinates q = (q11, p1, q21, p2), absolute angles, a tree of two 2R legs closed by
  Phi(q) = A13(leg 1) - A13(leg 2) = 0; the end-effector point mass rides on leg 1's tip. This is the form the
  plant integrates: [M -Phi_q^T; Phi_q 0][q''; mu] = [S tau + tau_f - c; gamma] stays regular at Type 2.
- the paper's coordinates z = (qa, x) = (q11, q21, x, y), with the passive angles p_i = atan2(x - A_i2)
  (each leg's own IGM, as in Briot & Khalil) and the end-effector mass on x. Then
  [w_b; w_d] = M_z z'' + c_z (eq. 10 with the cross blocks the distal links add), tau = w_b - B^T lambda,
  w_d = A_r^T lambda (eq. 1), qa'' = -B^-1 (A_r x'' + b) (eq. 12).

Friction (viscous + smooth Coulomb at the actuated joints) is part of w_b; gravity is in c and c_z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant import kinematics as kin
from plant.params import FiveBarParams

Vec = np.ndarray

# Coulomb friction fc*tanh(v/FRICTION_V_EPS): smooth, so a fixed-step integrator does not chatter at
# zero speed. 0.01 rad/s keeps the friction slope (fc/v_eps = 3 N m s/rad) far below what RK4 at 1e-4 s
# tolerates on these inertias. The C core uses the same constant.
FRICTION_V_EPS = 0.01


# ---------------------------------------------------------------------------------------------- full coordinates

def _leg_terms(p: FiveBarParams, i: int) -> tuple[float, float, float]:
    """(M_aa, M_bb, k) of leg i in full coordinates; M_ab = k cos(a - b)."""
    leg = p.legs[i]
    me = p.m_e if i == 0 else 0.0
    maa = leg.m_p * leg.c_p ** 2 + leg.I_p + leg.Ia + (leg.m_d + me) * leg.lp ** 2
    mbb = leg.m_d * leg.c_d ** 2 + leg.I_d + me * leg.ld ** 2
    k = leg.lp * (leg.m_d * leg.c_d + me * leg.ld)
    return maa, mbb, k


def mass_matrix(p: FiveBarParams, q: Vec) -> Vec:
    """M(q), 4x4, in full coordinates (rotor inertia included)."""
    M = np.zeros((4, 4))
    for i in (0, 1):
        maa, mbb, k = _leg_terms(p, i)
        a, b = q[2 * i], q[2 * i + 1]
        j = 2 * i
        M[j, j], M[j + 1, j + 1] = maa, mbb
        M[j, j + 1] = M[j + 1, j] = k * math.cos(a - b)
    return M


def gravity_force(p: FiveBarParams, q: Vec) -> Vec:
    """dV/dq with V = -sum m g . r (the generalized gravity load on the left-hand side)."""
    g = np.array([p.gx, p.gy])
    out = np.zeros(4)
    if not g.any():
        return out
    for i in (0, 1):
        leg = p.legs[i]
        me = p.m_e if i == 0 else 0.0
        a, b = q[2 * i], q[2 * i + 1]
        # r_prox' = c_p n(a) a'; r_dist' = lp n(a) a' + c_d n(b) b'; r_ee' = lp n(a) a' + ld n(b) b'
        out[2 * i] = -(leg.m_p * leg.c_p + (leg.m_d + me) * leg.lp) * float(g @ kin.n(a))
        out[2 * i + 1] = -(leg.m_d * leg.c_d + me * leg.ld) * float(g @ kin.n(b))
    return out


def bias(p: FiveBarParams, q: Vec, dq: Vec) -> Vec:
    """c(q, q'): centrifugal and Coriolis terms plus gravity, full coordinates."""
    c = np.zeros(4)
    for i in (0, 1):
        _, _, k = _leg_terms(p, i)
        a, b = q[2 * i], q[2 * i + 1]
        da, db = dq[2 * i], dq[2 * i + 1]
        s = math.sin(a - b)
        c[2 * i] = k * s * db * db
        c[2 * i + 1] = -k * s * da * da
    return c + gravity_force(p, q)


def friction(p: FiveBarParams, dqa: Vec) -> Vec:
    """Friction torque on the actuated joints (viscous + smooth Coulomb), as it acts on the robot."""
    return np.array([-leg.fv * v - leg.fc * math.tanh(v / FRICTION_V_EPS) for leg, v in zip(p.legs, dqa)])


def constraint(p: FiveBarParams, q: Vec) -> Vec:
    """Phi(q) = A13 via leg 1 - A13 via leg 2 [m]."""
    a11, a21 = kin.base_points(p)
    return (a11 + p.leg1.lp * kin.u(q[0]) + p.leg1.ld * kin.u(q[1])
            - a21 - p.leg2.lp * kin.u(q[2]) - p.leg2.ld * kin.u(q[3]))


def constraint_jacobian(p: FiveBarParams, q: Vec) -> Vec:
    """Phi_q, 2x4; keeps full rank at Type 2 singularities (only the distal columns align there)."""
    return np.column_stack((p.leg1.lp * kin.n(q[0]), p.leg1.ld * kin.n(q[1]),
                            -p.leg2.lp * kin.n(q[2]), -p.leg2.ld * kin.n(q[3])))


def gamma(p: FiveBarParams, q: Vec, dq: Vec) -> Vec:
    """gamma(q, q') with Phi_q q'' = gamma."""
    return (p.leg1.lp * kin.u(q[0]) * dq[0] ** 2 + p.leg1.ld * kin.u(q[1]) * dq[1] ** 2
            - p.leg2.lp * kin.u(q[2]) * dq[2] ** 2 - p.leg2.ld * kin.u(q[3]) * dq[3] ** 2)


def generalized_input(p: FiveBarParams, dq: Vec, tau: Vec, with_friction: bool = True) -> Vec:
    """S tau + tau_f: the actuated joints' torques in full coordinates."""
    f = friction(p, np.array([dq[0], dq[2]])) if with_friction else np.zeros(2)
    return np.array([tau[0] + f[0], 0.0, tau[1] + f[1], 0.0])


def forward_dynamics(p: FiveBarParams, q: Vec, dq: Vec, tau: Vec, with_friction: bool = True) -> tuple[Vec, Vec]:
    """q'' and the loop-closure multipliers mu from the index-1 DAE of design section 4."""
    M = mass_matrix(p, q)
    Pq = constraint_jacobian(p, q)
    K = np.zeros((6, 6))
    K[:4, :4], K[:4, 4:], K[4:, :4] = M, -Pq.T, Pq
    rhs = np.concatenate((generalized_input(p, dq, tau, with_friction) - bias(p, q, dq), gamma(p, q, dq)))
    sol = np.linalg.solve(K, rhs)
    return sol[:4], sol[4:]


def full_inverse_dynamics(p: FiveBarParams, q: Vec, dq: Vec, ddq: Vec, with_friction: bool = True) -> Vec:
    """Actuator torques that produce a constraint-consistent q'' (least squares on the 4 equations)."""
    # M q'' + c - S tau_f = S tau + Phi_q^T mu: unknowns (tau1, tau2, mu1, mu2), 4 equations.
    lhs = mass_matrix(p, q) @ ddq + bias(p, q, dq) - generalized_input(p, dq, np.zeros(2), with_friction)
    A = np.zeros((4, 4))
    A[0, 0] = A[2, 1] = 1.0
    A[:, 2:] = constraint_jacobian(p, q).T
    return np.linalg.solve(A, lhs)[:2]


def energy(p: FiveBarParams, q: Vec, dq: Vec) -> float:
    """Kinetic + potential energy [J]."""
    T = 0.5 * float(dq @ mass_matrix(p, q) @ dq)
    return T + potential_energy(p, q)


def potential_energy(p: FiveBarParams, q: Vec) -> float:
    g = np.array([p.gx, p.gy])
    if not g.any():
        return 0.0
    V = 0.0
    for i, a0 in enumerate(kin.base_points(p)):
        leg = p.legs[i]
        a, b = q[2 * i], q[2 * i + 1]
        elbow = a0 + leg.lp * kin.u(a)
        V -= leg.m_p * float(g @ (a0 + leg.c_p * kin.u(a)))
        V -= leg.m_d * float(g @ (elbow + leg.c_d * kin.u(b)))
        if i == 0:
            V -= p.m_e * float(g @ (elbow + leg.ld * kin.u(b)))
    return V


# ---------------------------------------------------------------------------------------------- the paper's z = (qa, x)

@dataclass(frozen=True)
class State:
    """A constraint-consistent state in the paper's coordinates: qa, x and their rates."""

    qa: Vec
    x: Vec
    dqa: Vec
    dx: Vec

    @staticmethod
    def from_pose(p: FiveBarParams, x: Vec, dx: Vec, working_modes: tuple[int, int] = (1, 1)) -> "State":
        """State from an end-effector pose and velocity (IGM, then qa' = J_inv x')."""
        x = np.asarray(x, dtype=float)
        dx = np.asarray(dx, dtype=float)
        qa = kin.igm(p, x, working_modes)
        return State(qa, x, kin.J_inv(p, qa, x) @ dx, dx)

    @staticmethod
    def from_full(p: FiveBarParams, q: Vec, dq: Vec) -> "State":
        """State from full coordinates (x through leg 1)."""
        x = kin.end_effector(p, q)
        dx = p.leg1.lp * kin.n(q[0]) * dq[0] + p.leg1.ld * kin.n(q[1]) * dq[1]
        return State(np.array([q[0], q[2]]), x, np.array([dq[0], dq[2]]), dx)

    def full(self, p: FiveBarParams) -> tuple[Vec, Vec]:
        """(q, q') in full coordinates."""
        Jz, _ = passive_map(p, self)
        dz = np.concatenate((self.dqa, self.dx))
        return kin.full_coordinates(p, self.qa, self.x), Jz @ dz


def passive_map(p: FiveBarParams, s: State) -> tuple[Vec, Vec]:
    """J_z = dq/dz (4x4) and the velocity-product term Jz' z' (q'' = J_z z'' + Jz' z')."""
    q = kin.full_coordinates(p, s.qa, s.x)
    Jz = np.zeros((4, 4))
    Jz[0, 0] = 1.0
    Jz[2, 1] = 1.0
    vp = np.zeros(4)
    dz_qa = s.dqa
    for i, leg in enumerate(p.legs):
        a, b = q[2 * i], q[2 * i + 1]
        nb = kin.n(b)
        # p_i = atan2(x - A_i2): dp_i = n(p_i).(dx - lp n(a) da) / ld
        Jz[2 * i + 1, i] = -leg.lp * float(nb @ kin.n(a)) / leg.ld
        Jz[2 * i + 1, 2:] = nb / leg.ld
        dr = s.dx - leg.lp * kin.n(a) * dz_qa[i]  # (x - A_i2)'
        db = float(nb @ dr) / leg.ld
        # p_i'' = (n(p_i).r'' - p_i' u(p_i).r') / ld, with r'' = x'' - lp (n(a) a'' - u(a) a'^2)
        vp[2 * i + 1] = (leg.lp * float(nb @ kin.u(a)) * dz_qa[i] ** 2 - db * float(kin.u(b) @ dr)) / leg.ld
    return Jz, vp


def z_dynamics(p: FiveBarParams, s: State) -> tuple[Vec, Vec]:
    """M_z (4x4) and c_z (4,) with [w_b; w_d] = M_z z'' + c_z; friction in the w_b rows, gravity in both."""
    q = kin.full_coordinates(p, s.qa, s.x)
    Jz, vp = passive_map(p, s)
    dz = np.concatenate((s.dqa, s.dx))
    dq = Jz @ dz
    pl = _legs_only(p)
    M = mass_matrix(pl, q)
    Mz = Jz.T @ M @ Jz
    Mz[2:, 2:] += p.m_e * np.eye(2)
    cz = Jz.T @ (M @ vp + bias(pl, q, dq))
    cz[2:] -= p.m_e * np.array([p.gx, p.gy])
    cz[:2] -= friction(p, s.dqa)
    return Mz, cz


def _legs_only(p: FiveBarParams) -> FiveBarParams:
    # In z the end-effector mass sits on x, not on leg 1's tip.
    return FiveBarParams(p.d, p.leg1, p.leg2, 0.0, p.gx, p.gy, p.name)


@dataclass(frozen=True)
class Affine:
    """w_b and w_d as affine functions of the platform acceleration: w = W x'' + w0."""

    Wb: Vec
    wb0: Vec
    Wd: Vec
    wd0: Vec
    Ar: Vec
    B: Vec

    def w_b(self, ddx: Vec) -> Vec:
        return self.Wb @ ddx + self.wb0

    def w_d(self, ddx: Vec) -> Vec:
        return self.Wd @ ddx + self.wd0


def wbd_affine(p: FiveBarParams, s: State) -> Affine:
    """w_b(x''), w_d(x'') after substituting qa'' = -B^-1 (A_r x'' + b) (eq. 12) into eq. (10)."""
    Mz, cz = z_dynamics(p, s)
    Ar = kin.A_r(p, s.qa, s.x)
    Bm = kin.B(p, s.qa, s.x)
    b = kin.b_vec(p, s.qa, s.x, s.dqa, s.dx)
    Binv = np.diag(1.0 / np.diag(Bm))
    # z'' = T x'' + t0
    T = np.vstack((-Binv @ Ar, np.eye(2)))
    t0 = np.concatenate((-Binv @ b, np.zeros(2)))
    W = Mz @ T
    w0 = Mz @ t0 + cz
    return Affine(W[:2], w0[:2], W[2:], w0[2:], Ar, Bm)


def idm_eq4(p: FiveBarParams, s: State, ddx: Vec) -> Vec:
    """Classical IDM, eq. (4): tau = w_b - B^T A_r^-T w_d (degenerates at Type 2)."""
    a = wbd_affine(p, s)
    lam = np.linalg.solve(a.Ar.T, a.w_d(ddx))
    return a.w_b(ddx) - a.B.T @ lam


def singular_weight(kappa: float, eps_sing: float) -> float:
    """Projection weight: 1 for |kappa| <= eps/2, 0 for |kappa| >= eps, C1 smoothstep between."""
    if eps_sing <= 0.0:
        return 0.0
    r = (abs(kappa) - 0.5 * eps_sing) / (0.5 * eps_sing)
    if r <= 0.0:
        return 1.0
    if r >= 1.0:
        return 0.0
    return 1.0 - r * r * (3.0 - 2.0 * r)


@dataclass(frozen=True)
class IDMResult:
    tau: Vec
    lam: Vec
    criterion: float  # t_s^T w_d before projection [N]
    weight: float  # projection weight in [0, 1]
    t_s: Vec
    kappa: float


def solve_eq9(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float) -> IDMResult:
    """Eq. (9) with the projection of w_d into Im(A_r^T), blended over the singular band.

    J_inv^T tau = J_inv^T w_b + w_d (eq. 8) has a solution iff t_s^T w_d = 0 (eq. 5). In the band the
    component of w_d along t_s is removed with weight s(kappa) and lambda solves A_r^T lambda = w_d by the
    truncated pseudo-inverse, so tau = w_b - B^T lambda stays bounded and continuous; outside the band this
    is eq. (4) exactly. The w_b part is carried whole: truncating the pseudo-inverse of J_inv^T itself would
    drop w_b's component along the singular direction and make tau jump at kappa = 0.
    """
    U, S, Vt = np.linalg.svd(Ar.T)  # A_r^T = U S V^T; U[:, 1] is the near-kernel direction of A_r
    ts = kin.t_s(Ar)
    crit = float(ts @ w_d)
    s = singular_weight(kappa, eps_sing)
    wd = w_d - s * crit * ts
    coeffs = U.T @ wd
    inv = np.zeros(2)
    inv[0] = 1.0 / S[0]
    # (1 - s) vanishes on the inner band, so the 1/sigma_2 term is never taken where sigma_2 -> 0.
    if s < 1.0:
        inv[1] = 1.0 / S[1]
    lam = Vt.T @ (inv * coeffs)
    return IDMResult(w_b - Bm.T @ lam, lam, crit, s, ts, kappa)


def idm_eq9(p: FiveBarParams, s: State, ddx: Vec, eps_sing: float = 0.05) -> IDMResult:
    """IDM of eq. (9) as a function of the platform acceleration, with the projection of w_d."""
    a = wbd_affine(p, s)
    k = kin.kappa(p, s.qa, s.x)
    return solve_eq9(a.Ar, a.B, a.w_b(ddx), a.w_d(ddx), k, eps_sing)


def idm_eq9_minnorm(p: FiveBarParams, s: State, ddx: Vec, rcond: float = 1e-10) -> Vec:
    """Eq. (9) read literally: tau = pinv(J_inv^T) (J_inv^T w_b + w_d), the minimum-norm torque."""
    a = wbd_affine(p, s)
    Jt = (-np.linalg.solve(a.B, a.Ar)).T
    return np.linalg.pinv(Jt, rcond=rcond) @ (Jt @ a.w_b(ddx) + a.w_d(ddx))


def idm_multimodel(p: FiveBarParams, s: State, ddx: Vec, eps_sing: float = 0.05) -> IDMResult:
    """Pagis et al. 2015: near the singularity impose w_d = 0, i.e. tau from the joint-space part."""
    a = wbd_affine(p, s)
    k = kin.kappa(p, s.qa, s.x)
    w = singular_weight(k, eps_sing)
    res = solve_eq9(a.Ar, a.B, a.w_b(ddx), (1.0 - w) * a.w_d(ddx), k, eps_sing)
    return IDMResult(res.tau, res.lam, float(res.t_s @ a.w_d(ddx)), w, res.t_s, k)
