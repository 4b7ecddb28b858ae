"""Controller FMU state: save, step, restore, step again is bit-identical (estimator, integral, latched status
included); a serialized state restores in a freshly instantiated FMU, which reads the state's trajectory table
again (the table is owned by the instance, not part of the state); fmi2Reset reproduces the run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller import trajectory as trj
from fivebar.controller.python_controller import INPUTS, PythonController

OUT = ("tau1", "tau2", "x_est", "y_est", "vx_est", "vy_est", "x_des", "y_des", "err", "kappa_est",
       "assembly_mode_est", "criterion", "projecting", "saturated", "status")


@pytest.fixture(scope="module")
def logged():
    """Controller inputs of a Python closed loop over the first crossing (paper law, EKF, 2^17 encoders)."""
    rows = []

    class Rec(PythonController):
        def do_step(self, t, H):
            rows.append(dict(self.inputs))
            return super().do_step(t, H)

    def factory(params, log=None):
        c = Rec(params, log=log)
        c.initialize()
        return c

    cl.run(cl.Scenario(h_max=5e-4, t_end=1.0), controller_factory=factory)
    return {k: np.array([r[k] for r in rows]) for k in INPUTS}


def _api(inst):
    f = inst.fmu
    if inst.version == 2:
        return f.getFMUstate, f.setFMUstate, f.freeFMUstate, f.serializeFMUstate, f.deSerializeFMUstate
    return f.getFMUState, f.setFMUState, f.freeFMUState, f.serializeFMUState, f.deserializeFMUState


def _steps(inst, logged, k0, k1, H=1e-3):
    rows = []
    for k in range(k0, k1):
        inst.set_values({n: float(logged[n][k]) for n in INPUTS})
        inst.step(H)
        rows.append(inst.get(OUT))
    return np.array(rows)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("method", [0, 1])
def test_restore_state_and_step_again_is_bit_identical(controller_fmu, logged, version, method):
    inst = controller_fmu(version)
    inst.initialize({"est.method": method})
    _steps(inst, logged, 0, 700)
    get, set_, free, _, _ = _api(inst)
    state = get()
    t0 = inst.t
    a = _steps(inst, logged, 700, 1000)  # through the crossing at 0.90 s
    set_(state)
    inst.t = t0
    b = _steps(inst, logged, 700, 1000)
    free(state)
    assert np.array_equal(a, b)
    assert np.ptp(a[:, OUT.index("kappa_est")]) > 0.05 and np.ptp(a[:, 0]) > 0  # not a trivial comparison


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("fresh_init", [None, "wd"])
def test_serialized_state_restores_in_a_fresh_instance(controller_fmu, logged, version, fresh_init):
    """fresh_init None: the new instance is only instantiated; 'wd': it was initialized with another table,
    which setFMUstate replaces by the state's."""
    inst = controller_fmu(version, name="first")
    inst.initialize({})
    _steps(inst, logged, 0, 600)
    get, _, free, ser, _ = _api(inst)
    state = get()
    blob = bytes(ser(state))
    free(state)
    t0 = inst.t
    a = _steps(inst, logged, 600, 1000)
    inst.free()
    fresh = controller_fmu(version, name="second")
    if fresh_init:
        fresh.initialize({"ref.file": str(trj.default_path(fresh_init))})
    _, set2, free2, _, deser = _api(fresh)
    st2 = deser(blob)
    set2(st2)
    free2(st2)
    fresh.t = t0
    b = _steps(fresh, logged, 600, 1000)
    assert np.array_equal(a, b)
    assert fresh.get(["ref.file"])[0] in ("", b"")  # the state's parameters came back too


@pytest.mark.parametrize("version", [2, 3])
def test_latched_fault_is_part_of_the_state(controller_fmu, logged, version):
    inst = controller_fmu(version)
    inst.initialize({})
    _steps(inst, logged, 0, 50)
    get, set_, free, _, _ = _api(inst)
    ok_state = get()
    inst.set_values({"q11_meas": float("nan")})
    inst.step(1e-3)
    assert inst.get(["status"])[0] == 1
    set_(ok_state)
    free(ok_state)
    inst.t = 0.05
    b = _steps(inst, logged, 50, 60)
    assert (b[:, OUT.index("status")] == 0).all() and np.abs(b[:, 0]).max() > 0


@pytest.mark.parametrize("version", [2, 3])
def test_reset_returns_to_start_values_and_reproduces_the_run(controller_fmu, logged, version):
    inst = controller_fmu(version)
    inst.initialize({"ctrl.Ki": 50.0})
    a = _steps(inst, logged, 0, 300)
    inst.fmu.reset()
    if version == 2:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
    else:
        inst.fmu.enterInitializationMode(startTime=0.0)
    assert inst.get(["ctrl.Ki"])[0] == 0.0  # start value again
    inst.set_values({"ctrl.Ki": 50.0})
    inst.fmu.exitInitializationMode()
    inst.t = 0.0
    b = _steps(inst, logged, 0, 300)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("version", [2, 3])
def test_state_saved_by_an_instance_unzipped_elsewhere_restores_with_this_instances_resources(
        controller_fmu, controller_fmu2, controller_fmu3, logged, version, tmp_path):
    """The state names the saving instance's resources/ path; when that is gone (another process, another
    unzip), the restoring instance resolves ref.file in its own resources/."""
    import shutil

    from fmpy import extract

    from conftest import ControllerFactory

    other = Path(extract(str(controller_fmu2 if version == 2 else controller_fmu3), str(tmp_path / "other")))
    f = ControllerFactory({version: other})
    a_inst = f(version, name="elsewhere")
    a_inst.initialize({})
    _steps(a_inst, logged, 0, 400)
    get, _, free, ser, _ = _api(a_inst)
    st = get()
    blob = bytes(ser(st))
    free(st)
    t0 = a_inst.t
    a = _steps(a_inst, logged, 400, 600)
    a_inst.free()
    shutil.rmtree(other)
    fresh = controller_fmu(version, name="here")
    _, set2, free2, _, deser = _api(fresh)
    st2 = deser(blob)
    set2(st2)
    free2(st2)
    fresh.t = t0
    b = _steps(fresh, logged, 400, 600)
    assert np.array_equal(a, b)
