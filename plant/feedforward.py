"""Feed-forward torques along a sampled path x, x', x'' by eq. (9) (with the projection band) and by eq. (4),
sample by sample with plant.dynamics: the reference numbers the planner's symbolic evaluation
(controller.plan_model.feedforward) is tested against and the trajectory checker judges with."""

from __future__ import annotations

import numpy as np

from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import FiveBarParams

Vec = np.ndarray


def feedforward_eq9(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int],
                    eps_sing: float) -> Vec:
    """Feed-forward torque of eq. (9) (with the projection band) along sampled x, x', x''; shape (N, 2)."""
    out = np.empty((len(x), 2))
    for i in range(len(x)):
        s = dyn.State.from_pose(p, x[i], v[i], working_modes)
        out[i] = dyn.idm_eq9(p, s, a[i], eps_sing).tau
    return out


def feedforward_eq4(p: FiveBarParams, x: Vec, v: Vec, a: Vec, working_modes: tuple[int, int]) -> Vec:
    """Feed-forward torque of eq. (4), tau = w_b - B^T A_r^-T w_d (nan where A_r is singular to rounding,
    |kappa| < 1e-9: there eq. 4 is rounding noise over rounding noise)."""
    out = np.empty((len(x), 2))
    for i in range(len(x)):
        s = dyn.State.from_pose(p, x[i], v[i], working_modes)
        if abs(kin.kappa(p, s.qa, s.x)) < 1e-9:
            out[i] = np.nan
            continue
        try:
            out[i] = dyn.idm_eq4(p, s, a[i])
        except np.linalg.LinAlgError:
            out[i] = np.nan
    return out


__all__ = ["feedforward_eq9", "feedforward_eq4"]
