"""The injected controller error (``--inject controller_error@T``): the wrapped controller raises from T on, as an
FMU returning fmi2Error does. The C cycle unwraps it (the inner controller steps, the C cycle fails it at T)."""

from __future__ import annotations

from fivebar.controller.gateway import backends
from fivebar.controller.gateway.faults import injected_step_message


class FailingController(backends.ControllerAdapter):
    """Injected: the wrapped controller raises from time t on, as an FMU returning fmi2Error does."""

    def __init__(self, inner: backends.ControllerAdapter, t_fail: float) -> None:
        self.inner, self.t_fail = inner, t_fail

    def set_measurements(self, *a: float) -> None:
        self.inner.set_measurements(*a)

    def do_step(self, t: float, H: float) -> int:
        if t >= self.t_fail - 1e-12:
            raise RuntimeError(injected_step_message(t))
        return self.inner.do_step(t, H)

    def torques(self) -> tuple[float, float]:
        return self.inner.torques()

    def restart(self, t: float) -> None:
        self.inner.restart(t)

    @property
    def can_save_state(self) -> bool:
        return self.inner.can_save_state

    def save_state(self) -> None:
        self.inner.save_state()

    def restore_state(self) -> None:
        self.inner.restore_state()

    def close(self) -> None:
        self.inner.close()
