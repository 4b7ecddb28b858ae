"""A gateway run's summary (``RunSummary``) and, with simulated drives, its verdict: the plant's truth judged by the
project's one definition (``controller.metrics``), on the gateway's cyclic time, and no gateway fault."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from fivebar.controller import metrics


@dataclass
class RunSummary:
    protocol: str
    clock: dict[str, Any]
    cycles: int
    startup_cycles: int
    faults: list[dict]
    latched: dict | None
    counters: dict[str, int]
    crossed: bool | None = None  # only with simulated drives (the plant's truth is known)
    modes: list[int] | None = None
    planned_modes: list[int] | None = None
    final_error_mm: float | None = None
    wall_time_s: float = 0.0
    cycle_cost_us: float | None = None  # median wall time of a cycle: gateway + controller + simulated world
    metrics: dict | None = None  # controller.metrics.evaluate of the plant's truth (simulated drives only)
    late: dict[str, Any] = field(default_factory=dict)  # real time: late cycles held, budget, longest run
    realtime: dict[str, str] = field(default_factory=dict)  # what the OS granted (SCHED_FIFO, affinity, mlockall)
    drives: str = ""  # "in process (lock-step)", "out of process over udp_loopback ...", "real"
    frame_log: str | None = None
    cycle_log: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(gw) -> dict[str, Any]:
        return dict(gw.__dict__)


def summarize(gw: Any, wall: float = 0.0) -> RunSummary:
    """The summary of a gateway's run; with simulated drives, its verdict. ``gw``: a ``loop.Gateway`` (not
    imported: the loop imports this module)."""
    s = gw.sup.summary()
    out = RunSummary(protocol=gw.cfg.protocol, clock=gw.clock.stats(), cycles=gw.cycles,
                     startup_cycles=gw.k0 or 0, faults=s["faults"], latched=s["latched"],
                     counters={k: s[k] for k in ("dropped_feedback", "malformed_frames", "unknown_frames",
                                                  "emcy_frames", "controller_waiting")},
                     wall_time_s=wall,
                     cycle_cost_us=float(np.median(gw.cost.column(0)) * 1e6) if len(gw.cost) else None,
                     frame_log=str(gw.recorder.frame_log) if gw.recorder.frame_log else None,
                     cycle_log=str(gw.recorder.cycle_log) if gw.recorder.cycle_log else None)
    out.counters["feedback_held"] = gw.fb_held
    if gw.c_cycle is not None:  # the C records: what their rings overwrote before it was read
        out.counters["rows_lost"], out.counters["frames_lost"] = gw.rows_lost, gw.frames_lost
        if gw.c_cycle.ring_log is not None:
            out.counters["fmu_messages_lost"] = gw.c_cycle.ring_log.lost
    out.extra["controller_gaps"] = dict(gw.gaps)
    out.late = gw.late_stats() if gw.clock.realtime else {}
    out.realtime = dict(gw.granted)
    truth = gw.truth
    if truth is None and gw.world is not None:
        truth = gw.world.truth.values()
        gw.truth_dropped = gw.world.truth.dropped
    if gw.rows_lost:
        out.extra["crossed_unknown"] = (f"{gw.rows_lost} cycle rows of the C cycle's record were overwritten "
                                        "before they were read: no verdict")
    elif gw.truth_dropped:
        out.extra["crossed_unknown"] = (f"the plant's record kept the last {len(truth)} steps of the run, "
                                        f"{gw.truth_dropped} were dropped: no verdict")
    elif truth is not None and len(truth):
        truth = np.array(truth, dtype=float)
        truth[:, 0] -= gw.truth_shift
        # the run's own span, on cyclic time: before it the controller had not started; after the safe stop
        # the drives are off and the plant coasts
        end = gw.cycles * gw.cfg.period + (gw.clock.slip - gw.slip_origin if gw.slip_origin is not None
                                               else 0.0)
        truth = truth[(truth[:, 0] >= -1e-9) & (truth[:, 0] <= end + 1e-9)]
        out.modes = assembly_modes(truth[:, 3])
        ref = gw.cfg.controller.get("params", {}).get("ref.file")
        try:
            from fivebar.controller.python_controller import DEFAULT_REF_FILE
            from fivebar.controller.reference_player import ReferencePlayer

            player = ReferencePlayer(ref or DEFAULT_REF_FILE)
            goal, _, _ = player.last()
            out.final_error_mm = float(np.hypot(truth[-1, 1] - goal[0], truth[-1, 2] - goal[1]) * 1e3)
            m = judge(gw, truth, ref)
            out.planned_modes = list(gw._plan.modes)
            out.metrics = m.as_dict()
            # the run's verdict: the project's one definition (controller.metrics) and no gateway fault
            out.crossed = bool(m.crossed and not gw.sup.faults)
        except (KeyError, FileNotFoundError, ValueError) as exc:
            out.extra["crossed_unknown"] = str(exc)
    return out


def judge(gw: Any, truth: np.ndarray, ref_file: str | None = None) -> metrics.Metrics:
    """fivebar.controller.metrics' verdict on a simulated-drive run: the plant's truth (pose, kappa) at every plant step,
    the controller's commanded torque and status of the cycle at that time, the reference pose x_d(t)."""
    from fivebar.controller.python_controller import CONTROL_DEFAULTS, DEFAULT_REF_FILE
    from fivebar.controller.reference_player import ReferencePlayer

    player = ReferencePlayer(ref_file or DEFAULT_REF_FILE)
    gw._plan = metrics.Plan.from_meta(player.meta)  # the summary reports its modes
    tr = np.asarray(truth, dtype=float)
    H = gw.cfg.period
    if gw.judged.count > gw.judged.capacity:
        raise ValueError(f"the verdict needs every cycle's status: the run is longer than the "
                         f"{gw.judged.capacity} cycles kept")
    rows = {int(round(r[0] / H)): r for r in gw.judged.values()}  # cycle at t = k H
    tau = np.zeros((len(tr), 2))
    status = np.zeros(len(tr))
    for j, t in enumerate(tr[:, 0]):
        r = rows.get(int(round(t / H)))
        if r is not None:
            tau[j] = (r[1], r[2])
            status[j] = r[3]
    x_des = np.array([player.sample(float(t))[0] for t in tr[:, 0]])
    tau_max = float(gw.cfg.controller.get("params", {}).get("ctrl.tau_max", CONTROL_DEFAULTS["ctrl.tau_max"]))
    return metrics.evaluate(tr[:, 0], tr[:, 1:3], x_des, tau, tr[:, 3], gw._plan, tau_max, status)


def assembly_modes(kappa: Sequence[float]) -> list[int]:
    """The sequence of assembly modes sign(kappa) visited (controller.metrics.mode_sequence)."""
    return list(metrics.mode_sequence(np.asarray(kappa, dtype=float))[0])
