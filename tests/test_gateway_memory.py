"""The gateway's memory stays flat over a long session: per-cycle statistics live in fixed-size rings, nothing
else grows per cycle (tracemalloc over a long lock-step run, the recorder writing files, not keeping rows)."""

import gc
import tracemalloc

import numpy as np
import pytest

from fivebar.controller.gateway import config, loop
from fivebar.controller.gateway.clock import RealTimeClock
from fivebar.controller.gateway.ring import Ring


def test_ring_keeps_the_last_rows_and_the_all_time_maximum():
    r = Ring(4, 2)
    for k in range(10):
        r.append(float(k), -float(k))
    assert r.count == 10 and len(r) == 4
    assert r.values().tolist() == [[6, -6], [7, -7], [8, -8], [9, -9]]
    assert r[0][0] == 6 and r[-1][0] == 9 and r.last(1) == -9
    assert r.max.tolist() == [9.0, 0.0]
    with pytest.raises(IndexError):
        r[4]


def test_realtime_clock_lateness_is_a_ring():
    c = RealTimeClock(1e-3, capacity=8)
    for k in range(20):
        c.wait_until(c.now() - c.slip - (0.002 if k == 3 else 0.0))  # cycle 3 is 2 ms late
    st = c.stats()
    assert st["cycles"] == 20 and len(c.lateness) == 8 and st["overruns"] >= 1
    assert st["lateness_max_us"] >= 2000  # the maximum outlives the ring's window


def test_memory_is_flat_over_a_long_lockstep_run(tmp_path):
    # its own channel: a virtual bus another test left open on the default one would queue a copy of every frame
    cfg = config.load("odrive_sim").with_(duration=1e9, channel="memory-flat")
    gw = loop.build(cfg, sim=True, out_dir=tmp_path, keep_in_memory=False)
    gw.start()
    try:
        gw.advance(500)  # warm: caches, first-time allocations
        gw.world.record = False  # the simulated world's truth (for the verdict) is not the gateway's memory
        tracemalloc.start()
        try:
            for _ in range(10):
                gw.advance(50)
            gc.collect()  # cyclic garbage (python-can's deepcopy of every frame) waits for a collection: not growth
            first = tracemalloc.take_snapshot()
            w, blf_peak = gw.recorder._writer, 0
            for _ in range(50):  # the C cycle in parts of 50 cycles, the recorder fed after each
                gw.advance(50)
                blf_peak = max(blf_peak, w._buffer_size)
            gc.collect()
            second = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
    finally:
        gw.safe_stop()
        gw.close()
    # python-can's BLF writer fills a container of max_container_size bytes and writes it out when full: bounded,
    # but wherever its fill stands at the two snapshots (the start-up's frames set the phase) it reads as up to
    # 128 KiB of growth. It is checked against its bound below instead.
    import can.io.blf

    keep = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, can.io.blf.__file__)]
    diff = second.filter_traces(keep).compare_to(first.filter_traces(keep), "filename")
    growth = sum(max(d.size_diff, 0) for d in diff)  # what grew (a freed buffer elsewhere must not hide it)
    # 2500 cycles: a list growing by one float tuple per cycle would be ~ 2500 * 100 B = 250 kB (measured here:
    # ~26 kB, one-off: fmpy's buffers, the frame log's block; over 5000 cycles the same)
    assert growth < 50_000, (growth, [str(d) for d in diff if d.size_diff > 0][:6])
    # the BLF container filled and was written out (2500 cycles of ODrive frames are ~4 containers), never more
    assert isinstance(w, can.io.blf.BLFWriter) and 0 < blf_peak <= w.max_container_size
    assert gw.cost.count == 3500 and len(gw.cost) == 3500  # the ring counted every cycle
    assert np.isfinite(gw.cost.values()).all()


def test_the_plant_record_is_a_ring_and_a_run_longer_than_it_gets_no_verdict():
    """The simulated world's truth (what the verdict needs) has a fixed size too; a run that outgrew it is not
    judged on the part it kept."""
    cfg = config.load("odrive_sim").with_(plant={"backend": "python"}, controller={"backend": "python"})
    gw = loop.build(cfg, sim=True)
    try:
        gw.world.truth = Ring(300, 7)  # a small record: the 0.5 s run below outgrows it
        gw.world._record()
        gw.start()
        gw.run(0.5)
        s = gw.summary()
    finally:
        gw.close()
    assert gw.world.truth.count > 300 and len(gw.world.truth) == 300 and gw.world.truth.dropped > 0
    assert s.crossed is None and "dropped" in s.extra["crossed_unknown"]
