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

from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray

# Coulomb friction fc*tanh(v/FRICTION_V_EPS): smooth, so a fixed-step integrator does not chatter at
# zero speed. 0.01 rad/s keeps the friction slope (fc/v_eps = 3 N m s/rad) far below what RK4 at 1e-4 s
# tolerates on these inertias. The C core uses the same constant.
FRICTION_V_EPS = 0.01


# ---------------------------------------------------------------------------------------------- full coordinates

def _zeros(shape, *like) -> Vec:
    """np.zeros(shape), or an object array of zeros when any of ``like`` holds symbols (kinematics.num)."""
    sym = any(np.asarray(v).dtype == object for v in like)
    return np.zeros(shape, dtype=object if sym else float)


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
    M = _zeros((4, 4), q)
    for i in (0, 1):
        maa, mbb, k = _leg_terms(p, i)
        a, b = q[2 * i], q[2 * i + 1]
        j = 2 * i
        M[j, j], M[j + 1, j + 1] = maa, mbb
        M[j, j + 1] = M[j + 1, j] = k * kin._cos(a - b)
    return M


def gravity_force(p: FiveBarParams, q: Vec) -> Vec:
    """dV/dq with V = -sum m g . r (the generalized gravity load on the left-hand side)."""
    g = np.array([p.gx, p.gy])
    out = _zeros(4, q)
    if not g.any():
        return out
    for i in (0, 1):
        leg = p.legs[i]
        me = p.m_e if i == 0 else 0.0
        a, b = q[2 * i], q[2 * i + 1]
        # r_prox' = c_p n(a) a'; r_dist' = lp n(a) a' + c_d n(b) b'; r_ee' = lp n(a) a' + ld n(b) b'
        out[2 * i] = -(leg.m_p * leg.c_p + (leg.m_d + me) * leg.lp) * kin.num(g @ kin.n(a))
        out[2 * i + 1] = -(leg.m_d * leg.c_d + me * leg.ld) * kin.num(g @ kin.n(b))
    return out


def bias(p: FiveBarParams, q: Vec, dq: Vec) -> Vec:
    """c(q, q'): centrifugal and Coriolis terms plus gravity, full coordinates."""
    c = _zeros(4, q, dq)
    for i in (0, 1):
        _, _, k = _leg_terms(p, i)
        a, b = q[2 * i], q[2 * i + 1]
        da, db = dq[2 * i], dq[2 * i + 1]
        s = kin._sin(a - b)
        c[2 * i] = k * s * db * db
        c[2 * i + 1] = -k * s * da * da
    return c + gravity_force(p, q)


def friction(p: FiveBarParams, dqa: Vec) -> Vec:
    """Friction torque on the actuated joints (viscous + smooth Coulomb), as it acts on the robot."""
    return np.array([-leg.fv * v - leg.fc * kin.tanh(v / FRICTION_V_EPS) for leg, v in zip(p.legs, dqa)])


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


class ForwardDynamics:
    """q'' and mu of the index-1 DAE [M -Phi_q^T; Phi_q 0][q''; mu] = [S tau + tau_f - c; gamma], scalar Python on
    the constants unpacked once: the Schur complement on the block-diagonal M (each leg's 2x2 block). The one
    forward dynamics of the Python layer (the plant stepper, the estimator, ``forward_dynamics``); pinocchio
    (plant.pinocchio_model) is its reference and the C core's fb_forward_dynamics its port."""

    def __init__(self, p: FiveBarParams, with_friction: bool):
        self.p = p
        self.xa1, self.xa2 = -p.d / 2.0, p.d / 2.0
        self.maa, self.mbb, self.k, self.ga, self.gb = [], [], [], [], []
        for i in (0, 1):
            leg = p.legs[i]
            me = p.m_e if i == 0 else 0.0
            maa, mbb, k = _leg_terms(p, i)
            self.maa.append(maa)
            self.mbb.append(mbb)
            self.k.append(k)
            # gravity load dV/da = ga (gx sin a - gy cos a), dV/db = gb (gx sin b - gy cos b)
            self.ga.append(leg.m_p * leg.c_p + (leg.m_d + me) * leg.lp)
            self.gb.append(leg.m_d * leg.c_d + me * leg.ld)
        self.lp1, self.ld1, self.lp2, self.ld2 = p.leg1.lp, p.leg1.ld, p.leg2.lp, p.leg2.ld
        self.gx, self.gy = p.gx, p.gy
        self.fv = (p.leg1.fv, p.leg2.fv) if with_friction else (0.0, 0.0)
        self.fc = (p.leg1.fc, p.leg2.fc) if with_friction else (0.0, 0.0)

    def accel(self, q: list[float], dq: list[float], tau1: float, tau2: float) -> list[float]:
        """q''."""
        return self.solve(q, dq, tau1, tau2)[0]

    def solve(self, q: list[float], dq: list[float], tau1: float, tau2: float) -> tuple[list[float], tuple]:
        """(q'', mu): M q'' = F + Phi_q^T mu with F = S tau + tau_f - c, and Phi_q q'' = gamma."""
        a1, b1, a2, b2 = q
        da1, db1, da2, db2 = dq
        ca1, sa1, cb1, sb1 = math.cos(a1), math.sin(a1), math.cos(b1), math.sin(b1)
        ca2, sa2, cb2, sb2 = math.cos(a2), math.sin(a2), math.cos(b2), math.sin(b2)
        gx, gy = self.gx, self.gy
        # generalized forces F = S tau + tau_f - c, per leg (a, b)
        fv, fc, V = self.fv, self.fc, FRICTION_V_EPS
        F = []
        Minv = []
        for i, (ca, sa, cb, sb, da, db, tau) in enumerate(((ca1, sa1, cb1, sb1, da1, db1, tau1),
                                                           (ca2, sa2, cb2, sb2, da2, db2, tau2))):
            c = ca * cb + sa * sb  # cos(a - b)
            s = sa * cb - ca * sb  # sin(a - b)
            k = self.k[i]
            fa = tau - fv[i] * da - fc[i] * math.tanh(da / V) - k * s * db * db
            fb = k * s * da * da
            if gx != 0.0 or gy != 0.0:
                fa -= self.ga[i] * (gx * sa - gy * ca)
                fb -= self.gb[i] * (gx * sb - gy * cb)
            F.append((fa, fb))
            m12 = k * c
            det = self.maa[i] * self.mbb[i] - m12 * m12
            Minv.append((self.mbb[i] / det, -m12 / det, self.maa[i] / det))
        # Phi_q columns g_j (2-vectors): lp1 n(a1), ld1 n(b1), -lp2 n(a2), -ld2 n(b2)
        g = ((-self.lp1 * sa1, self.lp1 * ca1), (-self.ld1 * sb1, self.ld1 * cb1),
             (self.lp2 * sa2, -self.lp2 * ca2), (self.ld2 * sb2, -self.ld2 * cb2))
        # Y = M^-1 G^T (rows j = 0..3, 2 columns), u0 = M^-1 F
        Y = []
        u0 = []
        for i in (0, 1):
            i11, i12, i22 = Minv[i]
            ga_, gb_ = g[2 * i], g[2 * i + 1]
            Y.append((i11 * ga_[0] + i12 * gb_[0], i11 * ga_[1] + i12 * gb_[1]))
            Y.append((i12 * ga_[0] + i22 * gb_[0], i12 * ga_[1] + i22 * gb_[1]))
            fa, fb = F[i]
            u0.append(i11 * fa + i12 * fb)
            u0.append(i12 * fa + i22 * fb)
        # gamma = lp1 u(a1) da1^2 + ld1 u(b1) db1^2 - lp2 u(a2) da2^2 - ld2 u(b2) db2^2
        w1, w2, w3, w4 = self.lp1 * da1 * da1, self.ld1 * db1 * db1, self.lp2 * da2 * da2, self.ld2 * db2 * db2
        gam0 = w1 * ca1 + w2 * cb1 - w3 * ca2 - w4 * cb2
        gam1 = w1 * sa1 + w2 * sb1 - w3 * sa2 - w4 * sb2
        # S = G Y (2x2), r = gamma - G u0; S mu = r
        s00 = s01 = s10 = s11 = 0.0
        r0, r1 = gam0, gam1
        for j in range(4):
            gj, yj = g[j], Y[j]
            s00 += gj[0] * yj[0]
            s01 += gj[0] * yj[1]
            s10 += gj[1] * yj[0]
            s11 += gj[1] * yj[1]
            r0 -= gj[0] * u0[j]
            r1 -= gj[1] * u0[j]
        det = s00 * s11 - s01 * s10
        mu0 = (s11 * r0 - s01 * r1) / det
        mu1 = (s00 * r1 - s10 * r0) / det
        return [u0[j] + Y[j][0] * mu0 + Y[j][1] * mu1 for j in range(4)], (mu0, mu1)

def forward_dynamics(p: FiveBarParams, q: Vec, dq: Vec, tau: Vec, with_friction: bool = True) -> tuple[Vec, Vec]:
    """q'' and the loop-closure multipliers mu from the index-1 DAE of design section 4 (ForwardDynamics)."""
    ddq, mu = ForwardDynamics(p, with_friction).solve([float(v) for v in q], [float(v) for v in dq],
                                                      float(tau[0]), float(tau[1]))
    return np.array(ddq), np.array(mu)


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
        x = kin.as_vector(x)
        dx = kin.as_vector(dx)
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
    Jz = _zeros((4, 4), q, s.dx)
    Jz[0, 0] = 1.0
    Jz[2, 1] = 1.0
    vp = _zeros(4, q, s.dx, s.dqa)
    dz_qa = s.dqa
    for i, leg in enumerate(p.legs):
        a, b = q[2 * i], q[2 * i + 1]
        nb = kin.n(b)
        # p_i = atan2(x - A_i2): dp_i = n(p_i).(dx - lp n(a) da) / ld
        Jz[2 * i + 1, i] = -leg.lp * kin.num(nb @ kin.n(a)) / leg.ld
        Jz[2 * i + 1, 2:] = nb / leg.ld
        dr = s.dx - leg.lp * kin.n(a) * dz_qa[i]  # (x - A_i2)'
        db = kin.num(nb @ dr) / leg.ld
        # p_i'' = (n(p_i).r'' - p_i' u(p_i).r') / ld, with r'' = x'' - lp (n(a) a'' - u(a) a'^2)
        vp[2 * i + 1] = (leg.lp * kin.num(nb @ kin.u(a)) * dz_qa[i] ** 2 - db * kin.num(kin.u(b) @ dr)) / leg.ld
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


def singular_weight(kappa, eps_sing: float):
    """Projection weight: 1 for |kappa| <= eps/2, 0 for |kappa| >= eps, C1 smoothstep between; kappa a number
    (a float back) or an array (elementwise, solve_eq9_stack)."""
    ak = np.abs(kappa)
    if eps_sing <= 0.0:
        s = np.zeros_like(ak)
    else:
        r = (ak - 0.5 * eps_sing) / (0.5 * eps_sing)
        s = np.where(r <= 0.0, 1.0, np.where(r >= 1.0, 0.0, 1.0 - r * r * (3.0 - 2.0 * r)))
    return float(s) if np.ndim(s) == 0 else s


@dataclass(frozen=True)
class IDMResult:
    tau: Vec
    lam: Vec
    criterion: float  # t_s^T w_d before projection [N]
    weight: float  # projection weight in [0, 1]
    t_s: Vec
    kappa: float


# Cramer guard of A_r^T lambda = w: |det(A_r)| floored at DET_MIN_REL * l1d * l2d (|kappa| >= 1e-12), sign kept.
DET_MIN_REL = 1e-12


def _sym2_eig(a: float, b: float, c: float) -> tuple[float, float, Vec]:
    """Eigenvalues (lmax, lmin) of [[a, b], [b, c]] and the unit eigenvector of lmin (closed form).

    Of the two candidate vectors (b, lmin - a) and (lmin - c, b) the longer one is taken (both are exact,
    the longer one is the better conditioned). At isotropy (b = 0, a = c) the direction is arbitrary: (0, 1).
    """
    m = 0.5 * (a + c)
    r = math.hypot(0.5 * (a - c), b)
    lmax, lmin = m + r, m - r
    v1x, v1y = b, lmin - a
    v2x, v2y = lmin - c, b
    n1, n2 = math.hypot(v1x, v1y), math.hypot(v2x, v2y)
    if n1 >= n2 and n1 > 0.0:
        v = np.array([v1x / n1, v1y / n1])
    elif n2 > 0.0:
        v = np.array([v2x / n2, v2y / n2])
    else:
        v = np.array([0.0, 1.0])
    return lmax, lmin, v


def t_s_closed_form(Ar: Vec) -> tuple[Vec, float]:
    """t_s (unit right singular vector of A_r of least singular value, sign as kinematics.t_s) and sigma_1^2.

    G = A_r^T A_r; t_s = eigenvector of G's least eigenvalue, oriented along +n(p1) = (-Ar[0,1], Ar[0,0]).
    """
    a = Ar[0, 0] * Ar[0, 0] + Ar[1, 0] * Ar[1, 0]
    b = Ar[0, 0] * Ar[0, 1] + Ar[1, 0] * Ar[1, 1]
    c = Ar[0, 1] * Ar[0, 1] + Ar[1, 1] * Ar[1, 1]
    lmax, _, ts = _sym2_eig(a, b, c)
    if ts[0] * (-Ar[0, 1]) + ts[1] * Ar[0, 0] < 0.0:
        ts = -ts
    return ts, lmax


def ld_product(Ar: Vec) -> float:
    """|row 0| |row 1| of A_r = l1d l2d: normalises det(A_r) into kappa."""
    return math.hypot(Ar[0, 0], Ar[0, 1]) * math.hypot(Ar[1, 0], Ar[1, 1])


def solve_ArT(Ar: Vec, w: Vec, det_min: float) -> Vec:
    """lambda with A_r^T lambda = w by Cramer's rule, |det| floored at det_min (sign kept, + at 0)."""
    det = Ar[0, 0] * Ar[1, 1] - Ar[0, 1] * Ar[1, 0]
    if abs(det) < det_min:
        det = det_min if det >= 0.0 else -det_min
    # A_r^T = [[a00, a10], [a01, a11]]; inverse = [[a11, -a10], [-a01, a00]] / det
    return np.array([(Ar[1, 1] * w[0] - Ar[1, 0] * w[1]) / det,
                     (-Ar[0, 1] * w[0] + Ar[0, 0] * w[1]) / det])


def solve_eq9(Ar: Vec, Bm: Vec, w_b: Vec, w_d: Vec, kappa: float, eps_sing: float,
              criterion_of: Vec | None = None) -> IDMResult:
    """Eq. (9) with the projection of w_d into Im(A_r^T), blended over the singular band (closed form).

    J_inv^T tau = J_inv^T w_b + w_d (eq. 8) has a solution iff t_s^T w_d = 0 (eq. 5). In the band the
    component of w_d along t_s is removed with weight s(kappa) and lambda solves A_r^T lambda = w_d by the
    truncated pseudo-inverse, so tau = w_b - B^T lambda stays bounded and continuous; outside the band this
    is eq. (4) exactly. The w_b part is carried whole: truncating the pseudo-inverse of J_inv^T itself would
    drop w_b's component along the singular direction and make tau jump at kappa = 0.

    s = singular_weight(kappa, eps)                    (1 on |kappa| <= eps/2, C1 smoothstep to 0 at eps)
    crit = t_s^T w_d (of criterion_of when given)      (eq. 5; reported as ``criterion``)
    w_p  = w_d - s (t_s^T w_d) t_s                     (eq. 6: the part of w_d in Im(A_r^T) when s = 1)
    s < 1:  lambda = A_r^-T w_p                        (|kappa| > eps/2: A_r regular; eq. 4 when s = 0)
    s = 1:  lambda = (u1^T w_p / sigma1^2) A_r u1      (truncated pseudo-inverse: A_r^T = U S V^T,
                                                        u1 = t_s rotated +90 deg, sigma1^2 = lmax(A_r^T A_r))
    tau  = w_b - B^T lambda                            (eq. 1; B diagonal)

    The one eq. (9) solver of the Python layer (the controller's laws call it); its C port is
    ctrl_solve_projected in fmu_src/controller/laws.c.
    """
    ts, sig1sq = t_s_closed_form(Ar)
    cw = w_d if criterion_of is None else criterion_of
    crit = float(ts[0] * cw[0] + ts[1] * cw[1])
    s = singular_weight(kappa, eps_sing)
    c_p = float(ts[0] * w_d[0] + ts[1] * w_d[1])
    wp = np.array([w_d[0] - s * c_p * ts[0], w_d[1] - s * c_p * ts[1]])
    if s < 1.0:
        lam = solve_ArT(Ar, wp, DET_MIN_REL * ld_product(Ar))  # guard inert: |kappa| > eps/2 here
    else:
        u1 = np.array([-ts[1], ts[0]])
        k = (u1[0] * wp[0] + u1[1] * wp[1]) / sig1sq
        lam = np.array([k * (Ar[0, 0] * u1[0] + Ar[0, 1] * u1[1]), k * (Ar[1, 0] * u1[0] + Ar[1, 1] * u1[1])])
    tau = np.array([w_b[0] - Bm[0, 0] * lam[0], w_b[1] - Bm[1, 1] * lam[1]])
    return IDMResult(tau, lam, crit, s, ts, kappa)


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
    wd = a.w_d(ddx)
    res = solve_eq9(a.Ar, a.B, a.w_b(ddx), (1.0 - w) * wd, k, eps_sing, criterion_of=wd)
    return IDMResult(res.tau, res.lam, res.criterion, w, res.t_s, k)


def solve_eq9_stack(ArT: Vec, Bd: Vec, w_b: Vec, w_d: Vec, kappa: Vec, eps_sing: float) -> Vec:
    """solve_eq9's tau on stacks at once: A_r^T (N, 2, 2), B's diagonal, w_b, w_d (N, 2), kappa (N,) -> tau
    (N, 2). The same closed forms, elementwise in numpy (the feed-forward along a sampled path: a Python loop of
    solve_eq9 over 4600 samples was ~0.25 s of `fivebar plan`); tests: solve_eq9's numbers to round-off."""
    a00, a01, a10, a11 = ArT[:, 0, 0], ArT[:, 1, 0], ArT[:, 0, 1], ArT[:, 1, 1]  # A_r's entries
    # t_s: eigenvector of G = A_r^T A_r's least eigenvalue (_sym2_eig), oriented along +n(p1)
    a = a00 * a00 + a10 * a10
    b = a00 * a01 + a10 * a11
    c = a01 * a01 + a11 * a11
    m = 0.5 * (a + c)
    r = np.hypot(0.5 * (a - c), b)
    lmax, lmin = m + r, m - r
    v1x, v1y, v2x, v2y = b, lmin - a, lmin - c, b
    n1, n2 = np.hypot(v1x, v1y), np.hypot(v2x, v2y)
    first = (n1 >= n2) & (n1 > 0.0)
    second = ~first & (n2 > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(first, v1x / n1, np.where(second, v2x / n2, 0.0))
        ty = np.where(first, v1y / n1, np.where(second, v2y / n2, 1.0))
    flip = tx * (-a01) + ty * a00 < 0.0
    tx, ty = np.where(flip, -tx, tx), np.where(flip, -ty, ty)
    s = singular_weight(np.asarray(kappa, dtype=float), eps_sing)
    c_p = tx * w_d[:, 0] + ty * w_d[:, 1]
    wp0, wp1 = w_d[:, 0] - s * c_p * tx, w_d[:, 1] - s * c_p * ty
    # s < 1: solve_ArT (Cramer, |det| floored); s = 1: the truncated pseudo-inverse along u1
    det = a00 * a11 - a01 * a10
    det_min = DET_MIN_REL * (np.hypot(a00, a01) * np.hypot(a10, a11))
    det = np.where(np.abs(det) < det_min, np.where(det >= 0.0, det_min, -det_min), det)
    u0, u1 = -ty, tx
    with np.errstate(divide="ignore", invalid="ignore"):  # the branch not taken may divide by zero
        l0 = (a11 * wp0 - a10 * wp1) / det
        l1 = (-a01 * wp0 + a00 * wp1) / det
        k = (u0 * wp0 + u1 * wp1) / lmax
    pinv = s >= 1.0
    l0 = np.where(pinv, k * (a00 * u0 + a01 * u1), l0)
    l1 = np.where(pinv, k * (a10 * u0 + a11 * u1), l1)
    return np.stack((w_b[:, 0] - Bd[:, 0] * l0, w_b[:, 1] - Bd[:, 1] * l1), axis=1)
