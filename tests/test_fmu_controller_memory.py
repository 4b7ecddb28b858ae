"""Real-time safety: the controller FMU allocates nothing in doStep (the FMI 2 importer's allocator is counted over
a run through both crossings, a fault and the start check); the trajectory table is allocated once at
exitInitializationMode and released with the instance (every allocation has its free)."""

from __future__ import annotations

import ctypes


import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller.python_controller import INPUTS, PythonController

REAL_INPUTS = tuple(n for n in INPUTS if n != "cam_valid")  # cam_valid is an Integer


@pytest.mark.parametrize("pose_source,law", [(0, 0), (2, 0), (0, 4)])
def test_do_step_allocates_nothing_and_every_allocation_is_freed(controller_fmu2, controller_unzipdirs,
                                                                 fmi2_callbacks_fn, pose_source, law):
    """pose_source 2 (fused): the camera inputs are the true pose of 5 steps before, a new sample every 5 steps,
    so the history is written and a correction carried through it every 5 steps. law 4 (lqr): its gain schedule is read at
    exitInitializationMode too, and played in doStep without allocating."""
    from fmpy import read_model_description
    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import FMU2Slave

    rows = []

    class Rec(PythonController):
        def do_step(self, t, H):
            rows.append(dict(self.inputs))
            return super().do_step(t, H)

    def factory(params, log=None):
        c = Rec(params, log=log)
        c.initialize()
        return c

    cl.run(cl.Scenario(h_max=5e-4, t_end=3.2), controller_factory=factory)  # both crossings
    counts = {"alloc": 0, "free": 0}
    live: set[int] = set()

    def my_calloc(n, size):
        counts["alloc"] += 1
        p = calloc(n, size)
        live.add(p)
        return p

    def my_free(p):
        if p:
            counts["free"] += 1
            live.discard(p)
        free(p)

    md = read_model_description(str(controller_fmu2))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    cb = fmi2_callbacks_fn(allocate=my_calloc, release=my_free)  # the messages dropped
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(controller_unzipdirs[2]), modelIdentifier="FiveBarController",
                    instanceName="mem")
    fmu.instantiate(callbacks=cb)
    fmu.setupExperiment(startTime=0.0)
    fmu.setInteger([vr["est.pose_source"]], [pose_source])
    fmu.setInteger([vr["ctrl.law"]], [law])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    if pose_source == 2:
        for k, r in enumerate(rows):
            j = max(0, (k // 5) * 5 - 5)  # the sample of t_j, 5 ms old at least
            r.update(x_cam=rows[j]["x_meas"], y_cam=rows[j]["y_meas"], cam_valid=1, cam_age=(k - j) * 1e-3)
    after_init = counts["alloc"]
    assert after_init >= (5 if law == 0 else 8)  # instance, name, message, model state, table (+ rows) (+ schedule)
    in_vr = [vr[n] for n in REAL_INPUTS]
    buf = (ctypes.c_double * len(REAL_INPUTS))()
    vr_arr = (ctypes.c_uint * len(REAL_INPUTS))(*in_vr)
    status = []
    for k, r in enumerate(rows):
        for i, n in enumerate(REAL_INPUTS):
            buf[i] = r[n]
        if k == len(rows) - 1:
            buf[0] = float("nan")  # a fault in the last step: its logging allocates nothing either
        fmu.fmi2SetReal(fmu.component, vr_arr, len(REAL_INPUTS), buf)
        fmu.setInteger([vr["cam_valid"]], [int(r["cam_valid"])])
        fmu.doStep(k * 1e-3, 1e-3)
        status.append(fmu.getInteger([vr["status"]])[0])
    assert counts["alloc"] == after_init, "doStep allocated"
    assert status[-1] == 1 and max(status[:-1]) == 0 and len(rows) > 3000
    if pose_source == 2:
        assert fmu.getInteger([vr["cam_used"]])[0] > 500
    fmu.terminate()
    fmu.freeInstance()
    assert counts["free"] == counts["alloc"] and not live
