"""Physics the plant FMU must get right beyond the reference comparison: Coulomb friction brings the robot to
rest without chattering at zero speed; in-plane gravity does work and energy is conserved without friction;
encoders read multiples of one count."""

from __future__ import annotations

import math

import numpy as np

START = {"init.x": 0.0, "init.y": 0.12, "init.working_mode1": -1, "init.working_mode2": 1,
         "encoder.counts_per_rev": 0}


def test_coulomb_friction_stops_the_robot_without_chattering(plant_fmu, run_plant_fn):
    out = run_plant_fn(plant_fmu(2), {**START, "init.vx": 0.05, "init.vy": 0.02}, 1.5, 1e-3)
    dq = out["dq11"]
    assert abs(dq[0]) > 0.1
    tail = dq[len(dq) // 2:]
    assert np.abs(tail).max() < 1e-3  # at rest
    # no sign flipping step after step around zero speed (a discontinuous sign(dq) friction would)
    flips = np.count_nonzero(np.diff(np.sign(tail[np.abs(tail) > 1e-12])) != 0)
    assert flips <= 2, flips
    # and the energy only decreased
    assert np.all(np.diff(out["energy"]) <= 1e-15)


def test_torque_below_coulomb_level_creeps_slowly_and_smoothly(plant_fmu, run_plant_fn):
    """Smoothed Coulomb friction fc tanh(dq / 0.01): a torque of fc/3 gives a creep of about 0.01 atanh(1/3)."""
    fc = 0.03
    out = run_plant_fn(plant_fmu(2), START, 1.0, 1e-3, lambda t: (fc / 3, -fc / 3))
    dq = out["dq11"][-200:]
    assert np.all(np.abs(dq) < 0.02)
    assert np.std(np.diff(dq)) < 1e-5


def test_in_plane_gravity_does_work_and_conserves_energy_without_friction(plant_fmu, run_plant_fn):
    no_friction = {f"leg{i}.{k}": 0.0 for i in (1, 2) for k in ("fv", "fc")}
    out = run_plant_fn(plant_fmu(3), {**START, **no_friction, "gravity.y": -9.81}, 0.5, 1e-3)
    assert out["y"].min() < out["y"][0] - 0.01  # it fell
    v2 = out["vx"] ** 2 + out["vy"] ** 2
    assert v2.max() > 0.01
    E = out["energy"]
    assert np.abs(E - E[0]).max() < 1e-6 * np.abs(E).max()
    assert out["constraint_error"].max() < 1e-9


def test_encoders_read_whole_counts_and_true_rates_are_unquantized(plant_fmu, run_plant_fn):
    counts = 4096
    out = run_plant_fn(plant_fmu(2), {**START, "encoder.counts_per_rev": counts, "init.vx": 0.05}, 0.1, 1e-3)
    delta = 2 * math.pi / counts
    n = out["q11"] / delta
    assert np.allclose(n, np.round(n), atol=1e-9)
    assert len(np.unique(out["q11"])) > 3  # it moved over several counts
    # the readings are the truth rounded to the nearest count (truth: the same run with ideal encoders)
    true = run_plant_fn(plant_fmu(2, name="ideal"), {**START, "init.vx": 0.05}, 0.1, 1e-3)
    assert np.abs(out["q11"] - true["q11"]).max() <= delta / 2 + 1e-12
    assert np.array_equal(out["x"], true["x"])  # quantization touches only the readings
