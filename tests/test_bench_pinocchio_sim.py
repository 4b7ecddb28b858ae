"""The pinocchio-based plant stepper (the benchmark's Python alternative to the plant FMU) follows the same
trajectory as the reference simulation: same scheme, dynamics from pinocchio instead of plant.dynamics."""

from __future__ import annotations

import math

import numpy as np

from fivebar.plant.params import load
from fivebar.plant.pinocchio_sim import PinocchioPlant
from fivebar.plant.simulation import Plant


def test_pinocchio_plant_tracks_reference_simulation_within_1e9_m_under_torque():
    p = load("dextar_like").model
    ref = Plant(p, 0.0, 0.12, (-1, 1), h_max=1e-4, counts_per_rev=2 ** 17)
    pin_ = PinocchioPlant(p, 0.0, 0.12, (-1, 1), h_max=1e-4, counts_per_rev=2 ** 17)
    worst = 0.0
    for k in range(60):  # 60 ms with a torque that moves the end effector by millimetres
        t = k * 1e-3
        tau = (0.1 * math.sin(20 * t), -0.08 * math.cos(15 * t))
        ref.step(tau, 1e-3)
        pin_.step(tau, 1e-3)
        a, b = ref.outputs(), pin_.outputs()
        worst = max(worst, math.hypot(a["x"] - b["x"], a["y"] - b["y"]))
    moved = math.hypot(a["x"] - 0.0, a["y"] - 0.12)
    assert moved > 1e-3, "the torque should move the robot, or the comparison shows nothing"
    assert worst < 1e-9
    assert b["constraint_error"] < 1e-12
    assert np.isclose(a["energy"], b["energy"], rtol=1e-8, atol=1e-12)
