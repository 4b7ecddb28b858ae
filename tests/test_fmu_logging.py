"""One logging path with categories: errors always reach the logger; events and call traces only when debug
logging is on for their category; unknown categories are refused."""

from __future__ import annotations

import pytest
from fmpy.fmi1 import FMICallException


def _debug(inst, on, cats):
    f = inst.fmu
    if inst.version == 2:
        f.setDebugLogging(on, cats)
    else:
        f.setDebugLogging(on, cats)


@pytest.mark.parametrize("version", [2, 3])
def test_categories_select_what_is_logged(plant_fmu, version):
    quiet = plant_fmu(version, name="quiet")
    quiet.initialize({})
    quiet.step(1e-3)
    assert quiet.messages == []  # logging off: nothing but errors, and there were none

    events = plant_fmu(version, logging_on=True, name="events")
    _debug(events, True, ["logEvents"])
    events.messages.clear()  # the SetDebugLogging call itself was traced under the previous settings
    events.initialize({})
    events.step(1e-3)
    cats = {c for _, c, _ in events.messages}
    assert cats == {"logEvents"}
    assert any("initialized at t = 0" in m for _, _, m in events.messages)

    calls = plant_fmu(version, logging_on=True, name="calls")
    _debug(calls, True, ["logAll"])
    calls.initialize({})
    calls.step(1e-3)
    assert any("DoStep: called in state StepMode" in m for _, _, m in calls.messages)


@pytest.mark.parametrize("version", [2, 3])
def test_errors_are_logged_even_with_logging_off_and_unknown_categories_refused(plant_fmu, version):
    inst = plant_fmu(version)
    with pytest.raises(FMICallException):
        _debug(inst, True, ["logNoSuchThing"])
    assert any("unknown log category 'logNoSuchThing'" in m for m in inst.errors())
    assert all(c == "logStatusError" for s, c, _ in inst.messages if s >= 3)
