"""What the planner takes and gives: its options, its error, a planned Type 2 crossing and the trajectory
(a C2 piecewise cubic in x) that the controller's table, the checker and the CLI read."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fivebar.plant.params import ParameterSet

Vec = np.ndarray


class PlanningError(ValueError):
    """A request the planner cannot satisfy; the message says which constraint and by how much."""


@dataclass(frozen=True)
class PlanOptions:
    """Timing, limits, margins and the objective of a plan."""

    criterion: str = "ts"
    objective: str = "jerk"
    move_time: float = 1.5  # s, each move A -> B (and B -> A); the upper bound for objective "time"
    min_move_time: float = 0.3  # s, lower bound of a move for objective "time"
    rest_start: float = 0.2  # s at A before the first move
    rest_mid: float = 0.5  # s at B between the moves of a return trip
    rest_end: float = 0.6  # s at the end, for the controller to settle
    speed_bounds: tuple[float, float] = (0.04, 0.10)  # m/s, crossing speed |x'(t*)| (design section 9: ~0.08)
    max_speed: float = 0.3  # m/s, |x'| along the whole path (the closed loop tracks it within the torque)
    min_ts_cos: float = 0.3  # |t_s^T x'(t*)| >= min_ts_cos |x'(t*)|
    min_normal_speed: float = 0.01  # m/s, speed across the locus (along its normal) at t*
    type1_margin: float = 0.2  # min |sin(p_i - q_i1)| along the path
    degenerate_margin: float = 0.3  # min |A12 A22| / l_d along the path
    # |kappa| >= band_margin eps_sing along the path away from the crossings, and at the rest poses: out of
    # the paper law's singular band (ctrl.eps_sing), where the projection (eq. 6) removes the wrench along t_s
    # and with it the law's authority there (with gravity along t_s the robot then falls across the locus)
    band_margin: float = 1.2
    # 1/s: near a crossing |kappa| >= band tanh(kappa_rate |t - t*| / band), band = band_margin eps_sing: the
    # path leaves the band at once (measured: a path grazing it re-crossed in closed loop)
    kappa_rate: float = 2.0
    tau_margin: float = 0.5  # the nodes' torques stay within (1 - tau_margin) tau_max: headroom for the feedback
    nodes_per_phase: int = 30  # intervals per phase (a phase: from a rest or crossing to the next)
    grid_dt: float = 5e-4  # s, crossing instants and durations are multiples of this (the CSV's dt)
    check_refine: int = 4  # the numeric check samples each interval this many times
    max_iter: int = 500  # IPOPT iterations per solve
    optimise: bool = True  # False: keep the phase durations of the initial guess (one solve)
    eps_sing: float | None = None  # eq. (9) band; None: ctrl.eps_sing of the parameter set
    tau_max: float | None = None  # None: ctrl.tau_max of the parameter set


@dataclass(frozen=True)
class Crossing:
    """A planned Type 2 crossing: time, point S, velocity, and the assembly modes before and after."""

    t: float
    x: Vec
    v: Vec
    t_s: Vec
    normal: Vec  # unit normal of the locus at S (grad kappa, towards assembly mode +1)
    mode_before: int
    mode_after: int

    @property
    def speed(self) -> float:
        return float(np.hypot(*self.v))

    @property
    def speed_along_ts(self) -> float:
        return float(self.v @ self.t_s)


@dataclass(frozen=True)
class Trajectory:
    """x(t) piecewise cubic: x, x', x'' at the knots and a constant jerk on each interval; rest after the end."""

    knots: Vec  # (K,) s, increasing, from 0
    x: Vec  # (K, 2)
    v: Vec  # (K, 2)
    a: Vec  # (K, 2)
    jerk: Vec  # (K - 1, 2)
    crossings: tuple[Crossing, ...]
    params_name: str
    working_modes: tuple[int, int]
    criterion: str
    start: Vec
    goal: Vec
    initial_mode: int
    return_trip: bool = False
    objective: str = "jerk"
    nodes: Vec | None = None  # the optimiser's node times (the knots inside the moves)
    robot: ParameterSet | None = None  # the parameter set it was planned for (its model values go in the sidecar)

    @property
    def duration(self) -> float:
        return float(self.knots[-1])

    def sample(self, t: Vec) -> tuple[Vec, Vec, Vec]:
        """x, x', x'' at times t (array; clipped to [0, duration]), each of shape (len(t), 2)."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.knots) - 2)
        s = (t - self.knots[i])[:, None]
        j = self.jerk[i]
        a = self.a[i] + s * j
        v = self.v[i] + s * (self.a[i] + 0.5 * s * j)
        x = self.x[i] + s * (self.v[i] + s * (0.5 * self.a[i] + s * j / 6.0))
        return x, v, a

    def grid(self, dt: float) -> tuple[Vec, Vec, Vec, Vec]:
        """t, x, x', x'' on the uniform grid 0, dt, ..., duration."""
        n = int(round(self.duration / dt))
        t = np.arange(n + 1) * dt
        return (t, *self.sample(t))


__all__ = ["PlanningError", "PlanOptions", "Crossing", "Trajectory"]
