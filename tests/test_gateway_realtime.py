"""The hardware code path (real-time clock, no lock-step pump, SDO answered asynchronously through a notifier
thread) against simulated drives that run in their own thread on the virtual bus, as real drives would.

Marked slow: it runs on the wall clock (no timing is asserted, but a stalled host can make the drives miss an
SDO timeout). Run with ``pytest -m slow``."""

import itertools
import sys
import threading
import time

import pytest

from controller.gateway import backends, config
from controller.gateway.loop import Gateway
from controller.gateway.sim_drives import SimWorld

pytestmark = pytest.mark.slow
_channel = itertools.count()


class DrivesThread(threading.Thread):
    """Simulated drives on their own clock: every period, advance the plant and answer the bus."""

    def __init__(self, world: SimWorld, period: float):
        super().__init__(daemon=True)
        self.world, self.period, self.stop_flag = world, period, False

    def run(self):
        t0 = time.perf_counter()
        self.world.start_plant(0.0)
        k = 0
        while not self.stop_flag:
            t = k * self.period
            while time.perf_counter() - t0 < t:
                self.world.pump()
                time.sleep(0.0001)
            self.world.advance_to(t)
            k += 1


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_realtime_gateway_configures_enables_and_commands_drives_on_their_own_thread(proto):
    # 5 ms: the drives, the plant and the controller share one Python process (and its GIL) here; the code
    # path, not the speed, is under test
    cfg = config.load(f"{proto}_sim").with_(controller={"backend": "python"}, plant={"backend": "python"},
                                            clock="realtime", period=0.005, feedback_window=0.002,
                                            channel=f"rt-{next(_channel)}")
    world = SimWorld(cfg, backends.make_plant({**cfg.plant}))
    drives = DrivesThread(world, cfg.period)
    # one process stands in for two machines: let the drives' thread take the GIL promptly
    switch = sys.getswitchinterval()
    sys.setswitchinterval(5e-5)
    drives.start()
    gw = Gateway(cfg, backends.make_controller(cfg.controller), world=None)
    try:
        gw.start()
        for _ in range(100):
            gw.cycle()
    finally:
        gw.safe_stop()
        drives.stop_flag = True
        drives.join(2.0)
        gw.close()
        world.close()
        sys.setswitchinterval(switch)
    rows = gw.recorder.rows
    assert len(rows) == 100
    # feedback arrived through the real-time collection window (on a loaded host, not in every cycle: the
    # drives' thread competes for the CPU and the GIL; a latched overrun or feedback_lost is then expected)
    assert sum(r[6] for r in rows) > 10
    assert any(r[10] != 0.0 for r in rows[:50])  # torques were commanded
