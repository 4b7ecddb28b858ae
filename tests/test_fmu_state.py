"""FMU state: save, step, restore, step again gives bit-identical outputs (noise generator included); a
serialized state restores in a freshly instantiated FMU; reset returns to the start; noise is deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest

OUT = ("q11", "q21", "dq11", "dq21", "x", "y", "vx", "vy", "p1", "p2", "kappa", "constraint_error", "energy")
NOISY = {"encoder.noise_std": 1e-4, "encoder.counts_per_rev": 131072, "seed": 42, "init.vx": 0.02,
         "init.vy": -0.3, "init.x": 0.0, "init.y": 0.11}


def _api(inst):
    f = inst.fmu
    if inst.version == 2:
        return f.getFMUstate, f.setFMUstate, f.freeFMUstate, f.serializeFMUstate, f.deSerializeFMUstate
    return f.getFMUState, f.setFMUState, f.freeFMUState, f.serializeFMUState, f.deserializeFMUState


def _steps(inst, n, h=1e-3):
    rows = []
    for k in range(n):
        t = inst.t
        inst.set(tau1=0.1 * math.sin(20 * t), tau2=-0.05)
        inst.step(h)
        rows.append(inst.get(OUT))
    return np.array(rows)


@pytest.mark.parametrize("version", [2, 3])
def test_restore_state_and_step_again_is_bit_identical(plant_fmu, version):
    inst = plant_fmu(version)
    inst.initialize(NOISY)
    _steps(inst, 50)
    get, set_, free, _, _ = _api(inst)
    state = get()
    t0 = inst.t
    a = _steps(inst, 100)
    set_(state)
    inst.t = t0
    b = _steps(inst, 100)
    free(state)
    assert np.array_equal(a, b)
    assert np.std(np.diff(a[:, 0])) > 0  # noise and motion were on: the comparison is not trivial


@pytest.mark.parametrize("version", [2, 3])
def test_serialized_state_restores_in_a_fresh_instance(plant_fmu, version):
    inst = plant_fmu(version, name="first")
    inst.initialize(NOISY)
    _steps(inst, 30)
    get, set_, free, ser, _ = _api(inst)
    state = get()
    blob = bytes(ser(state))
    free(state)
    t0 = inst.t
    a = _steps(inst, 60)
    inst.free()
    fresh = plant_fmu(version, name="second")  # only instantiated: no parameters set, not initialized
    _, set2, free2, _, deser = _api(fresh)
    st2 = deser(blob)
    set2(st2)
    free2(st2)
    fresh.t = t0
    b = _steps(fresh, 60)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("version", [2, 3])
def test_reset_returns_to_start_values_and_reproduces_the_run(plant_fmu, version):
    inst = plant_fmu(version)
    inst.initialize(NOISY)
    a = _steps(inst, 40)
    inst.fmu.reset()
    if version == 2:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
    else:
        inst.fmu.enterInitializationMode(startTime=0.0)
    assert inst.get(["leg1.lp"])[0] == 0.09 and inst.get(["seed"])[0] == 1.0  # start values again
    inst.set_values(NOISY)
    inst.fmu.exitInitializationMode()
    inst.t = 0.0
    b = _steps(inst, 40)
    assert np.array_equal(a, b)


def test_noise_is_deterministic_per_seed_and_has_the_declared_std(plant_fmu):
    runs = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        inst = plant_fmu(2, name=name)
        inst.initialize({**NOISY, "seed": seed, "encoder.counts_per_rev": 0, "encoder.noise_std": 1e-3})
        rows = []
        for _ in range(400):
            inst.step(1e-3)
            q11, q21, x = inst.get(["q11", "q21", "x"])
            rows.append((q11, q21))
        runs[name] = np.array(rows)
    assert np.array_equal(runs["a"], runs["b"])
    assert not np.array_equal(runs["a"], runs["c"])
    # the noise is the difference between two seeds' readings of the same motion: std sqrt(2) * 1e-3
    d = runs["a"] - runs["c"]
    assert np.std(d) == pytest.approx(math.sqrt(2) * 1e-3, rel=0.1)
    assert abs(np.mean(d)) < 2e-4


@pytest.mark.parametrize("version", [2, 3])
def test_corrupted_or_foreign_serialized_state_is_refused(plant_fmu, version):
    from fmpy.fmi1 import FMICallException

    inst = plant_fmu(version)
    inst.initialize(NOISY)
    get, _, free, ser, deser = _api(inst)
    state = get()
    blob = bytearray(ser(state))
    free(state)
    blob[len(blob) // 2] ^= 0x40
    fresh = plant_fmu(version, name="fresh")
    with pytest.raises(FMICallException):
        _api(fresh)[4](bytes(blob))
    assert any("corrupted" in m for m in fresh.errors())
    other = plant_fmu(version, name="other")
    with pytest.raises(FMICallException):
        _api(other)[4](bytes(blob[:-8]))
    assert any("bytes, a state of this FMU has" in m for m in other.errors())
