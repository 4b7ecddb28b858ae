"""The gateway's view of the bus: any python-can bus, wrapped so that every frame in and out is recorded with
the gateway's clock, sends can be made to fail (fault injection: send failure, bus-off), and, in lock-step,
every send lets the simulated drives answer before the call returns (one thread, deterministic order).
"""

from __future__ import annotations

import time
from typing import Callable, Iterator

import can

from fivebar.controller.gateway.faults import SEND_BUS_OFF, SEND_INJECTED

FrameListener = Callable[[can.Message], None]


class GatewayBus(can.BusABC):
    """A wrapper around a python-can bus: recorded, fault-injectable, optionally pumped after each send."""

    def __init__(self, inner: can.BusABC, time_source: Callable[[], float] | None = None) -> None:
        self.inner = inner
        self.time_source = time_source  # lock-step: stamp frames with simulated time (reproducible logs)
        self.on_tx: list[FrameListener] = []
        self.on_rx: list[FrameListener] = []
        self.after_send: Callable[[], None] | None = None
        self.fail_sends = False  # injected: every send raises CanOperationError
        self.bus_off = False  # injected: the controller went bus-off
        self.tx_count = 0
        self.rx_count = 0
        self.channel_info = f"gateway on {getattr(inner, 'channel_info', inner)}"
        super().__init__(channel=getattr(inner, "channel_info", None))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.bus_off:
            raise can.CanOperationError(SEND_BUS_OFF)
        if self.fail_sends:
            raise can.CanOperationError(SEND_INJECTED)
        msg.timestamp = self.time_source() if self.time_source is not None else time.time()
        msg.is_rx = False
        self.inner.send(msg, timeout)
        self.tx_count += 1
        for listener in self.on_tx:
            listener(msg)
        if self.after_send is not None:
            self.after_send()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is not None:
            if self.time_source is not None:
                msg.timestamp = self.time_source()
            msg.is_rx = True
            self.rx_count += 1
            for listener in self.on_rx:
                listener(msg)
        return msg, True

    def pending(self) -> Iterator[can.Message]:
        """Every frame already received, without waiting."""
        q = getattr(self.inner, "queue", None)  # the virtual bus: skip the costly empty poll
        while True:
            if q is not None and q.empty():
                return
            msg = self.recv(0.0)
            if msg is None:
                return
            yield msg

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.bus_off else self.inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.inner.state = new_state

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """A python-can bus of any interface; the virtual interface keeps the timestamps its senders set."""
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate)
