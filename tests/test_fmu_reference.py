"""The plant FMU reproduces the Python reference simulation (plant.simulation) and conserves what physics
says it must, through a Type 2 singularity; results do not depend on the communication step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.plant import params
from fivebar.plant.simulation import simulate_open_loop

P = params.dextar_like()
WM = (-1, 1)  # elbows out
X0, V0 = (0.0, 0.11), (0.02, -0.3)  # above the Type 2 loop of (-1, +1), moving down through it
FRICTIONLESS = {f"leg{i}.{k}": 0.0 for i in (1, 2) for k in ("fv", "fc")}


def _start(x0=X0, v0=(0.0, 0.0), wm=WM, counts=0, **extra):
    return {"init.x": x0[0], "init.y": x0[1], "init.vx": v0[0], "init.vy": v0[1], "init.working_mode1": wm[0],
            "init.working_mode2": wm[1], "encoder.counts_per_rev": counts, "solver.h_max": 1e-4, **extra}


PROFILES = {
    "sines": lambda t: (0.15 * math.sin(2 * math.pi * 3 * t), -0.1 * math.cos(2 * math.pi * 5 * t)),
    "steps": lambda t: (0.1 if t < 0.15 else -0.12, -0.08 if t < 0.25 else 0.1),
}


@pytest.mark.parametrize("profile", sorted(PROFILES))
@pytest.mark.parametrize("version", [2, 3])
def test_open_loop_torque_profile_matches_python_reference_to_1e6_m(plant_fmu, run_plant_fn, profile, version):
    tau = PROFILES[profile]
    counts = 131072
    ref = simulate_open_loop(P, *X0, working_modes=WM, tau_of_t=tau, t_end=0.4, comm_step=1e-3, h_max=1e-4,
                             counts_per_rev=counts)
    out = run_plant_fn(plant_fmu(version), _start(counts=counts), 0.4, 1e-3, tau)
    assert np.allclose(out["time"], ref["time"], atol=1e-12)
    pos_err = np.hypot(out["x"] - ref["x"], out["y"] - ref["y"]).max()
    assert pos_err < 1e-6, pos_err
    # the robot moved (a test of a motionless robot would pass trivially)
    assert np.hypot(out["x"] - out["x"][0], out["y"] - out["y"][0]).max() > 1e-3
    for key in ("q11", "q21", "p1", "p2", "dq11", "dq21", "kappa", "energy"):
        assert np.abs(out[key] - ref[key]).max() < 1e-6, key
    # encoders: quantized to 2 pi / 2^17 (one count in a few may differ where the true angle sits on a tie)
    delta = 2 * math.pi / counts
    assert np.allclose(out["q11"] / delta, np.round(out["q11"] / delta), atol=1e-6)


@pytest.fixture(scope="module")
def coast_ref():
    return simulate_open_loop(P, *X0, working_modes=WM, init_v=V0, t_end=2.0, comm_step=1e-3, h_max=1e-4,
                              with_friction=False)


@pytest.mark.parametrize("version", [2, 3])
def test_frictionless_coast_through_type2_flips_assembly_mode_conserves_energy_and_constraint(
        plant_fmu, run_plant_fn, coast_ref, version):
    out = run_plant_fn(plant_fmu(version), _start(v0=V0, **FRICTIONLESS), 2.0, 1e-3)
    k = out["kappa"]
    assert k[0] > 0.0
    assert np.any(np.diff(np.sign(k)) != 0), "kappa never crossed 0"
    assert out["assembly_mode"][0] == 1 and -1 in out["assembly_mode"]
    assert np.abs(k).min() < 0.05  # it went through the singularity, not around it
    E = out["energy"]
    drift = np.abs(E - E[0]).max() / abs(E[0])
    assert drift < 1e-6, drift
    assert out["constraint_error"].max() < 1e-9
    pos_err = np.hypot(out["x"] - coast_ref["x"], out["y"] - coast_ref["y"]).max()
    assert pos_err < 1e-6, pos_err
    assert np.array_equal(np.sign(k), np.sign(coast_ref["kappa"]))


def test_results_do_not_depend_on_communication_step(plant_fmu, run_plant_fn):
    """1 ms, 0.1 ms and 0.7 ms steps (all give 1e-4 s substeps) and 0.25 ms (substeps of 83 us: differs by
    the RK4 error only), constant torque, friction on, a coast through Type 2."""
    start = _start(v0=V0, tau1=0.01, tau2=-0.005)
    t_end = 0.21  # a multiple of 1, 0.1 and 0.7 ms
    runs = {H: run_plant_fn(plant_fmu(2, name=f"H{H}"), start, t_end, H) for H in (1e-3, 1e-4, 7e-4, 2.5e-4)}
    ref = runs[1e-3]
    assert np.any(np.diff(np.sign(ref["kappa"])) != 0)
    for H, r in runs.items():
        # compare at the common points t = 7 ms, 14 ms, ...
        for t in np.arange(0.007, t_end + 1e-9, 0.007):
            i, j = int(round(t / 1e-3)), int(round(t / H))
            assert abs(r["time"][j] - ref["time"][i]) < 1e-9
            for key in ("x", "y", "vx", "vy"):
                assert abs(r[key][j] - ref[key][i]) < 1e-9, (H, t, key)


def test_substeps_follow_the_ceil_rule_for_non_multiple_steps(plant_fmu, run_plant_fn):
    """A 0.25 ms step with h_max = 1e-4 s takes 3 substeps of 83.3 us, exactly as the reference."""
    tau = PROFILES["sines"]
    ref = simulate_open_loop(P, *X0, working_modes=WM, init_v=V0, tau_of_t=tau, t_end=0.1, comm_step=2.5e-4,
                             h_max=1e-4)
    out = run_plant_fn(plant_fmu(2), _start(v0=V0), 0.1, 2.5e-4, tau)
    assert np.hypot(out["x"] - ref["x"], out["y"] - ref["y"]).max() < 1e-9


@pytest.mark.parametrize("version", [2, 3])
def test_start_time_shifts_nothing_but_time_and_stop_time_is_enforced(plant_fmu, version):
    """The plant is time-invariant: starting at t0 = 2.5 s gives the run started at 0; stepping past a declared
    stopTime is refused."""
    from fmpy.fmi1 import FMICallException

    runs = []
    for t0 in (0.0, 2.5):
        inst = plant_fmu(version, name=f"t{t0}")
        inst.initialize(_start(v0=V0), start_time=t0)
        rows = []
        for _ in range(50):
            inst.step(1e-3)
            rows.append(inst.get(["x", "y", "time"] if version == 3 else ["x", "y"]))
        runs.append(np.array(rows))
    assert np.allclose(runs[0][:, :2], runs[1][:, :2], rtol=0, atol=1e-15)
    if version == 3:
        assert runs[1][-1, 2] == pytest.approx(2.55, abs=1e-12)
    inst = plant_fmu(version, name="stop")
    if version == 2:
        inst.fmu.setupExperiment(startTime=0.0, stopTime=0.002)
        inst.fmu.enterInitializationMode()
    else:
        inst.fmu.enterInitializationMode(startTime=0.0, stopTime=0.002)
    inst.fmu.exitInitializationMode()
    inst.step(1e-3)
    inst.step(1e-3)
    with pytest.raises(FMICallException):
        inst.step(1e-3)
    assert any("goes past stopTime = 0.002" in m for m in inst.errors())
