"""Controller FMU logging: with logging on, the decisions the Python reference logs reach the importer (working
modes, initial assembly mode, estimator and law, every assembly-mode change of the estimate with its time, the
table read); with logging off only errors do (the run-time faults are warnings: silent then, the status output
still says it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar.controller import closed_loop as cl
from fivebar.controller.python_controller import INPUTS, PythonController


@pytest.fixture(scope="module")
def logged():
    rows, msgs = [], []

    class Rec(PythonController):
        def do_step(self, t, H):
            rows.append(dict(self.inputs))
            return super().do_step(t, H)

    def factory(params, log=None):
        c = Rec(params, log=lambda m: (msgs.append(m), log and log(m)))
        c.initialize()
        return c

    cl.run(cl.Scenario(h_max=5e-4, t_end=1.2), controller_factory=factory)
    return {k: np.array([r[k] for r in rows]) for k in INPUTS}, msgs


@pytest.mark.parametrize("version", [2, 3])
def test_decisions_are_logged_like_the_python_reference(controller_fmu, logged, version):
    inputs, py_msgs = logged
    inst = controller_fmu(version, logging_on=True)
    inst.initialize({})
    for k in range(len(inputs["q11_meas"])):
        inst.set_values({n: float(inputs[n][k]) for n in INPUTS})
        inst.step(1e-3)
    msgs = [m for _, _, m in inst.messages]
    for fragment in ("working modes (-1, 1) (IGM of the first reference pose nearest the encoders)",
                     "initial assembly mode +1 (DGM branch nearest the first reference pose)",
                     "estimator ekf, law paper"):
        assert any(fragment in m for m in msgs), fragment
        assert any(fragment in m for m in py_msgs), fragment
    flips = [m for m in msgs if "assembly mode +1 -> -1" in m]
    py_flips = [m for m in py_msgs if "assembly mode +1 -> -1" in m]
    assert len(flips) == len(py_flips) == 1
    assert flips[0].split("DoStep: ")[1][:12] == py_flips[0][:12]  # "t = 0.9xxx s" the same instant
    assert any("ref.file:" in m and "8601 rows" in m for m in msgs)


@pytest.mark.parametrize("version", [2, 3])
def test_logging_off_passes_only_errors(controller_fmu, logged, version):
    inputs, _ = logged
    inst = controller_fmu(version, logging_on=False)
    inst.initialize({})
    for k in range(50):
        inst.set_values({n: float(inputs[n][k]) for n in INPUTS})
        inst.step(1e-3)
    inst.set_values({"q11_meas": math.nan})
    inst.step(1e-3)
    assert inst.get(["status"])[0] == 1
    assert inst.messages == []
