"""A plant stepper whose dynamics and loop-closure kinematics come from pinocchio (``plant.pinocchio_model``).

This is what a user who picks pinocchio instead of our plant FMU would write: the same scheme as
``plant.simulation`` (and the C plant FMU), only q'' comes from ``PinFiveBar.forward_dynamics`` (crba,
nonLinearEffects, the tip frames' Jacobians and classical accelerations, a 6x6 KKT solve) and Phi, Phi_q of the
projection from pinocchio's frame placements and Jacobians:

- per communication step H: n = ceil(H / h_max - 1e-12) RK4 substeps of h = H / n, tau held;
- after each substep: positions by Newton (q <- q - Phi_q^T (Phi_q Phi_q^T)^-1 Phi, at most 3 iterations,
  until |Phi| < 1e-14 m), then velocities (q' <- q' - Phi_q^T (Phi_q Phi_q^T)^-1 Phi_q q');
- encoders q_meas = D round(q / D), D = 2 pi / counts_per_rev (round half away from zero).

It has ``plant.simulation.Plant``'s interface (``step(tau, H)``, ``outputs()``, ``state``), so
``controller.closed_loop.run`` takes it as a ``plant_factory``. `fivebar bench` times it against the plant FMU.
"""

from __future__ import annotations

import math

import numpy as np

from fivebar.plant import pinocchio_model as pm
from fivebar.plant.params import FiveBarParams, ParameterSet
from fivebar.plant.simulation import PROJECTION_MAX_ITER, PROJECTION_TOL, _round_half_away, as_model, initial_state

Vec = np.ndarray


class PinocchioPlant:
    """The plant FMU's behaviour with pinocchio's dynamics: ``step(tau, H)`` advances one communication step."""

    def __init__(self, params: FiveBarParams | ParameterSet | str, init_x: float = 0.0, init_y: float = 0.12,
                 working_modes: tuple[int, int] = (1, 1), init_v: tuple[float, float] = (0.0, 0.0),
                 h_max: float = 1e-4, counts_per_rev: float = 0, with_friction: bool = True):
        self.params = as_model(params)
        if not h_max > 0:
            raise ValueError(f"PinocchioPlant: solver.h_max = {h_max!r} must be > 0")
        if counts_per_rev < 0:
            raise ValueError(f"PinocchioPlant: encoder.counts_per_rev = {counts_per_rev!r} must be >= 0")
        self.h_max = float(h_max)
        self.counts_per_rev = float(counts_per_rev)
        self.with_friction = with_friction
        self.pin = pm.build(self.params)
        q, dq = initial_state(self.params, (init_x, init_y), working_modes, init_v)
        self._q, self._dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        self.t = 0.0

    @property
    def state(self) -> tuple[Vec, Vec]:
        """(q, q') in full coordinates (copies)."""
        return self._q.copy(), self._dq.copy()

    @state.setter
    def state(self, value: tuple[Vec, Vec]) -> None:
        self._q, self._dq = np.array(value[0], dtype=float), np.array(value[1], dtype=float)

    def _accel(self, q: Vec, dq: Vec, tau: Vec) -> Vec:
        return self.pin.forward_dynamics(q, dq, tau, self.with_friction)[0]

    def _rk4(self, q: Vec, dq: Vec, tau: Vec, h: float) -> tuple[Vec, Vec]:
        k1 = self._accel(q, dq, tau)
        dq2 = dq + 0.5 * h * k1
        k2 = self._accel(q + 0.5 * h * dq, dq2, tau)
        dq3 = dq + 0.5 * h * k2
        k3 = self._accel(q + 0.5 * h * dq2, dq3, tau)
        dq4 = dq + h * k3
        k4 = self._accel(q + h * dq3, dq4, tau)
        return (q + h / 6.0 * (dq + 2.0 * dq2 + 2.0 * dq3 + dq4),
                dq + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4))

    def _project(self, q: Vec, dq: Vec) -> tuple[Vec, Vec]:
        zero = np.zeros(4)
        for _ in range(PROJECTION_MAX_ITER):
            phi, J, _ = self.pin._tip_kinematics(q, zero)
            if math.hypot(phi[0], phi[1]) < PROJECTION_TOL:
                break
            q = q - J.T @ np.linalg.solve(J @ J.T, phi)
        J = self.pin.constraint_jacobian(q)
        return q, dq - J.T @ np.linalg.solve(J @ J.T, J @ dq)

    def step(self, tau: tuple[float, float] | Vec, H: float) -> None:
        """Advance by one communication step H with tau held (n RK4 substeps, each followed by projection)."""
        if not H > 0:
            raise ValueError(f"PinocchioPlant.step: communication step H = {H!r} must be > 0")
        n = max(1, math.ceil(H / self.h_max - 1e-12))
        h = H / n
        tau = np.array([float(tau[0]), float(tau[1])])
        q, dq = self._q, self._dq
        for _ in range(n):
            q, dq = self._rk4(q, dq, tau, h)
            q, dq = self._project(q, dq)
        self._q, self._dq = q, dq
        self.t += H

    def measured_angles(self) -> tuple[float, float]:
        """(q11, q21) as the encoders read them."""
        q11, q21 = float(self._q[0]), float(self._q[2])
        if self.counts_per_rev > 0:
            D = 2.0 * math.pi / self.counts_per_rev
            q11, q21 = D * _round_half_away(q11 / D), D * _round_half_away(q21 / D)
        return q11, q21

    def outputs(self) -> dict[str, float]:
        """The plant FMU's outputs (design section 6), the pose and its rate from pinocchio's tip frame."""
        q, dq = self._q, self._dq
        q11, q21 = self.measured_angles()
        x, v, _ = self.pin.end_effector_motion(q, dq, np.zeros(4))
        k = math.sin(q[3] - q[1])
        phi = self.pin.constraint(q)
        return {
            "q11": q11, "q21": q21, "dq11": float(dq[0]), "dq21": float(dq[2]), "x": float(x[0]),
            "y": float(x[1]), "vx": float(v[0]), "vy": float(v[1]), "p1": float(q[1]), "p2": float(q[3]),
            "kappa": k, "assembly_mode": float((k > 0) - (k < 0)),
            "constraint_error": float(math.hypot(phi[0], phi[1])), "energy": self.pin.energy(q, dq),
        }


def pinocchio_plant_factory(model: FiveBarParams, x0: Vec, working_modes: tuple[int, int], counts_per_rev: float,
                            h_max: float) -> PinocchioPlant:
    """``controller.closed_loop.run``'s plant_factory with the pinocchio plant, started at rest at x0."""
    return PinocchioPlant(model, float(x0[0]), float(x0[1]), tuple(working_modes), (0.0, 0.0), h_max, counts_per_rev)


__all__ = ["PinocchioPlant", "pinocchio_plant_factory"]
