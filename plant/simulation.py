"""Pure-Python reference simulation of the five-bar's full-coordinate DAE (design section 4).

The algorithm is the one the C plant FMU implements, so the two agree to 1e-6 m:

- state (q, q') in full coordinates q = (q11, p1, q21, p2), absolute angles;
- per communication step H: n = ceil(H / h_max - 1e-12) substeps of h = H / n, tau held over the step;
- each substep: classic RK4 on (q, q'), q'' from the index-1 DAE
  [M -Phi_q^T; Phi_q 0][q''; mu] = [S tau + tau_f - c; gamma] (``plant.dynamics.ForwardDynamics``);
- after each substep: positions by Newton, q <- q - Phi_q^T (Phi_q Phi_q^T)^-1 Phi(q), at most 3 iterations,
  stopping once |Phi| < 1e-14 m; then velocities, q' <- q' - Phi_q^T (Phi_q Phi_q^T)^-1 Phi_q q';
- initial state from a pose: qa = IGM(x0, working modes), p_i = atan2(x0 - A_i2), qa' = J_inv v0 and the
  passive rates from ``plant.dynamics.passive_map``;
- encoder outputs q_meas = D round(q / D), D = 2 pi / counts_per_rev when counts_per_rev > 0 (no noise here);
  round() is half away from zero, as C's round().

The inner loop is scalar Python on precomputed constants (``plant.dynamics.ForwardDynamics``, the one forward
dynamics of the Python layer, checked against pinocchio), so a 2 s run at h = 1e-4 s takes about a second.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping

import numpy as np

from fivebar.plant import dynamics as dyn
from fivebar.plant.params import FiveBarParams, ParameterSet, load

Vec = np.ndarray

# Names of the plant FMU's outputs (design section 6), in the order simulate_open_loop reports them.
OUTPUT_NAMES: tuple[str, ...] = ("q11", "q21", "dq11", "dq21", "x", "y", "vx", "vy", "p1", "p2", "kappa",
                                 "assembly_mode", "constraint_error", "energy")

PROJECTION_TOL = 1e-14  # m: |Phi| below which the position projection stops
PROJECTION_MAX_ITER = 3


def as_model(params: FiveBarParams | ParameterSet | str) -> FiveBarParams:
    """The model part of a parameter set given as a model, a whole data file, or a set's name/path."""
    if isinstance(params, FiveBarParams):
        return params
    if isinstance(params, ParameterSet):
        return params.model
    return load(params).model


def _round_half_away(v: float) -> float:
    return math.floor(v + 0.5) if v >= 0.0 else -math.floor(-v + 0.5)


class _Model(dyn.ForwardDynamics):
    """plant.dynamics.ForwardDynamics (q'' of the DAE) plus the constraint, its projection and the RK4 step."""

    def phi(self, q: list[float]) -> tuple[float, float]:
        a1, b1, a2, b2 = q
        return (self.xa1 + self.lp1 * math.cos(a1) + self.ld1 * math.cos(b1)
                - self.xa2 - self.lp2 * math.cos(a2) - self.ld2 * math.cos(b2),
                self.lp1 * math.sin(a1) + self.ld1 * math.sin(b1)
                - self.lp2 * math.sin(a2) - self.ld2 * math.sin(b2))

    def jac(self, q: list[float]) -> tuple[tuple[float, float], ...]:
        a1, b1, a2, b2 = q
        return ((-self.lp1 * math.sin(a1), self.lp1 * math.cos(a1)), (-self.ld1 * math.sin(b1), self.ld1 * math.cos(b1)),
                (self.lp2 * math.sin(a2), -self.lp2 * math.cos(a2)), (self.ld2 * math.sin(b2), -self.ld2 * math.cos(b2)))

    @staticmethod
    def _min_norm_correction(g, r0: float, r1: float) -> list[float]:
        """Phi_q^T (Phi_q Phi_q^T)^-1 r."""
        s00 = s01 = s11 = 0.0
        for gj in g:
            s00 += gj[0] * gj[0]
            s01 += gj[0] * gj[1]
            s11 += gj[1] * gj[1]
        det = s00 * s11 - s01 * s01
        y0 = (s11 * r0 - s01 * r1) / det
        y1 = (s00 * r1 - s01 * r0) / det
        return [gj[0] * y0 + gj[1] * y1 for gj in g]

    def project(self, q: list[float], dq: list[float]) -> tuple[list[float], list[float]]:
        """Positions (Newton, <= 3 iterations until |Phi| < 1e-14 m), then velocities, onto the manifold."""
        for _ in range(PROJECTION_MAX_ITER):
            f0, f1 = self.phi(q)
            if math.hypot(f0, f1) < PROJECTION_TOL:
                break
            corr = self._min_norm_correction(self.jac(q), f0, f1)
            q = [q[j] - corr[j] for j in range(4)]
        g = self.jac(q)
        v0 = sum(g[j][0] * dq[j] for j in range(4))
        v1 = sum(g[j][1] * dq[j] for j in range(4))
        corr = self._min_norm_correction(g, v0, v1)
        return q, [dq[j] - corr[j] for j in range(4)]

    def rk4(self, q: list[float], dq: list[float], tau1: float, tau2: float, h: float):
        """One classic RK4 step on (q, q')."""
        k1v = self.accel(q, dq, tau1, tau2)
        q2 = [q[j] + 0.5 * h * dq[j] for j in range(4)]
        dq2 = [dq[j] + 0.5 * h * k1v[j] for j in range(4)]
        k2v = self.accel(q2, dq2, tau1, tau2)
        q3 = [q[j] + 0.5 * h * dq2[j] for j in range(4)]
        dq3 = [dq[j] + 0.5 * h * k2v[j] for j in range(4)]
        k3v = self.accel(q3, dq3, tau1, tau2)
        q4 = [q[j] + h * dq3[j] for j in range(4)]
        dq4 = [dq[j] + h * k3v[j] for j in range(4)]
        k4v = self.accel(q4, dq4, tau1, tau2)
        qn = [q[j] + h / 6.0 * (dq[j] + 2.0 * dq2[j] + 2.0 * dq3[j] + dq4[j]) for j in range(4)]
        dqn = [dq[j] + h / 6.0 * (k1v[j] + 2.0 * k2v[j] + 2.0 * k3v[j] + k4v[j]) for j in range(4)]
        return qn, dqn


def initial_state(p: FiveBarParams, x0: Vec, working_modes: tuple[int, int] = (1, 1),
                  v0: Vec = (0.0, 0.0)) -> tuple[Vec, Vec]:
    """(q, q') in full coordinates from an end-effector pose and velocity (IGM, J_inv, passive map)."""
    s = dyn.State.from_pose(p, np.asarray(x0, dtype=float), np.asarray(v0, dtype=float), tuple(working_modes))
    return s.full(p)


class Plant:
    """The plant FMU's behaviour in Python: ``step(tau, H)`` advances one communication step."""

    def __init__(self, params: FiveBarParams | ParameterSet | str, init_x: float = 0.0, init_y: float = 0.12,
                 working_modes: tuple[int, int] = (1, 1), init_v: tuple[float, float] = (0.0, 0.0),
                 h_max: float = 1e-4, counts_per_rev: float = 0, with_friction: bool = True,
                 q0: Vec | None = None, dq0: Vec | None = None):
        self.params = as_model(params)
        if not h_max > 0:
            raise ValueError(f"Plant: solver.h_max = {h_max!r} must be > 0")
        if counts_per_rev < 0:
            raise ValueError(f"Plant: encoder.counts_per_rev = {counts_per_rev!r} must be >= 0 (0 = ideal)")
        self.h_max = float(h_max)
        self.counts_per_rev = float(counts_per_rev)
        self.with_friction = with_friction
        self._m = _Model(self.params, with_friction)
        if q0 is None:
            q, dq = initial_state(self.params, (init_x, init_y), working_modes, init_v)
        else:
            q, dq = np.asarray(q0, dtype=float), np.asarray(dq0 if dq0 is not None else np.zeros(4), dtype=float)
        self._q = [float(v) for v in q]
        self._dq = [float(v) for v in dq]
        self.t = 0.0

    @property
    def state(self) -> tuple[Vec, Vec]:
        """(q, q') in full coordinates (copies)."""
        return np.array(self._q), np.array(self._dq)

    @state.setter
    def state(self, value: tuple[Vec, Vec]) -> None:
        self._q = [float(v) for v in value[0]]
        self._dq = [float(v) for v in value[1]]

    def step(self, tau: tuple[float, float] | Vec, H: float) -> None:
        """Advance by one communication step H with tau held (n RK4 substeps, each followed by projection)."""
        if not H > 0:
            raise ValueError(f"Plant.step: communication step H = {H!r} must be > 0")
        n = max(1, math.ceil(H / self.h_max - 1e-12))
        h = H / n
        tau1, tau2 = float(tau[0]), float(tau[1])
        q, dq, m = self._q, self._dq, self._m
        for _ in range(n):
            q, dq = m.rk4(q, dq, tau1, tau2, h)
            q, dq = m.project(q, dq)
        self._q, self._dq = q, dq
        self.t += H

    def measured_angles(self) -> tuple[float, float]:
        """(q11, q21) as the encoders read them."""
        q11, q21 = self._q[0], self._q[2]
        if self.counts_per_rev > 0:
            D = 2.0 * math.pi / self.counts_per_rev
            q11, q21 = D * _round_half_away(q11 / D), D * _round_half_away(q21 / D)
        return q11, q21

    def outputs(self) -> dict[str, float]:
        """The plant FMU's outputs (design section 6) at the current state."""
        m, q, dq = self._m, self._q, self._dq
        a1, b1, a2, b2 = q
        q11, q21 = self.measured_angles()
        x = m.xa1 + m.lp1 * math.cos(a1) + m.ld1 * math.cos(b1)
        y = m.lp1 * math.sin(a1) + m.ld1 * math.sin(b1)
        vx = -m.lp1 * math.sin(a1) * dq[0] - m.ld1 * math.sin(b1) * dq[1]
        vy = m.lp1 * math.cos(a1) * dq[0] + m.ld1 * math.cos(b1) * dq[1]
        k = math.sin(b2 - b1)
        f0, f1 = m.phi(q)
        return {
            "q11": q11, "q21": q21, "dq11": dq[0], "dq21": dq[2], "x": x, "y": y, "vx": vx, "vy": vy,
            "p1": b1, "p2": b2, "kappa": k, "assembly_mode": float((k > 0) - (k < 0)),
            "constraint_error": math.hypot(f0, f1),
            "energy": dyn.energy(self.params, np.array(q), np.array(dq)),
        }


def simulate_open_loop(params: FiveBarParams | ParameterSet | str, init_x: float, init_y: float,
                       working_modes: tuple[int, int] = (1, 1), init_v: tuple[float, float] = (0.0, 0.0),
                       tau_of_t: Callable[[float], tuple[float, float]] | None = None, t_end: float = 1.0,
                       comm_step: float = 1e-3, h_max: float = 1e-4, counts_per_rev: float = 0,
                       with_friction: bool = True) -> dict[str, Vec]:
    """Open-loop run of the reference plant: outputs at t = 0, H, 2H, ..., t_end, keyed by FMU output name.

    tau_of_t(t) is sampled at each communication step's start and held (zero torque when None).
    """
    if not comm_step > 0:
        raise ValueError(f"simulate_open_loop: comm_step = {comm_step!r} must be > 0")
    if not t_end >= 0:
        raise ValueError(f"simulate_open_loop: t_end = {t_end!r} must be >= 0")
    plant = Plant(params, init_x, init_y, working_modes, init_v, h_max, counts_per_rev, with_friction)
    n_steps = max(0, math.ceil(t_end / comm_step - 1e-9))
    rows: dict[str, list[float]] = {name: [] for name in ("time",) + OUTPUT_NAMES}

    def record(t: float) -> None:
        rows["time"].append(t)
        for key, v in plant.outputs().items():
            rows[key].append(v)

    record(0.0)
    for k in range(n_steps):
        t = k * comm_step
        tau = (0.0, 0.0) if tau_of_t is None else tau_of_t(t)
        plant.step(tau, comm_step)
        record((k + 1) * comm_step)
    return {key: np.asarray(v, dtype=float) for key, v in rows.items()}


def outputs_table(result: Mapping[str, Vec]) -> np.ndarray:
    """The result of simulate_open_loop as one (N, 15) array: time then OUTPUT_NAMES."""
    return np.column_stack([result["time"]] + [result[k] for k in OUTPUT_NAMES])


__all__ = ["Plant", "simulate_open_loop", "initial_state", "OUTPUT_NAMES", "as_model", "outputs_table"]
