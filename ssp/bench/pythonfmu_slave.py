"""The benchmark-only baseline: the Python reference controller packaged as an FMI 3.0 co-simulation FMU with
pythonfmu3 (`fivebar bench` builds it into build/bench/; it is not shipped).

Same inputs and outputs as FiveBarController (design section 6); the parameters come from one JSON file
(``params_file``, the controller's parameters by FMU name, as ``ssp.scenario.Scenario.parameters()`` gives
them), read when the FMU leaves initialization mode. Empty: the Python controller's defaults.

The archive carries only this script (and pythonfmu3's own files): ``controller`` is imported from the host
interpreter's path, which is the case the bench measures (FMPy loads the FMU in the bench's own process).
"""

from __future__ import annotations

import json

from pythonfmu3 import Fmi3Causality, Fmi3Variability, Float64, String
from pythonfmu3.fmi3slave import Fmi3Slave

from fivebar.controller.python_controller import INPUTS, OUTPUTS, PythonController


class FiveBarControllerPy(Fmi3Slave):
    author = "fivebar-fmi"
    description = "controller.python_controller.PythonController through pythonfmu3 (benchmark baseline)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.params_file = ""
        self.time = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(String("params_file", causality=Fmi3Causality.parameter,
                                      variability=Fmi3Variability.tunable))
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Float64(name, causality=Fmi3Causality.input))
        for name in OUTPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Float64(name, causality=Fmi3Causality.output))
        self.ctrl: PythonController | None = None

    def exit_initialization_mode(self):
        params = json.loads(open(self.params_file).read()) if self.params_file else {}
        self.ctrl = PythonController(params)
        self.ctrl.initialize()

    def do_step(self, current_time, step_size):
        c = self.ctrl
        for name in INPUTS:
            c.inputs[name] = getattr(self, name)
        c.do_step(current_time, step_size)
        for name, value in c.outputs().items():
            setattr(self, name, value)
        return True
