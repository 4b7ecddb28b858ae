"""The gateway end to end on the virtual bus, lock-step: the default A -> B -> A crossing through simulated
CiA 402 drives and simulated ODrives matches the plain co-simulation of the same scenario within the bound the
payload resolution allows (controller.gateway.resolution), runs are bit-reproducible, and the frame log holds
every torque command the cycle log says was sent."""

import json
import math
import struct

import can
import numpy as np
import pytest

from fivebar.controller.gateway import backends, cia402, config, loop, odrive, resolution
from fivebar.controller.gateway.injection import Injection

CONTROLLER = "fmu" if backends.DEFAULT_CONTROLLER_FMU.is_file() else "python"
PLANT = "fmu" if backends.DEFAULT_PLANT_FMU.is_file() else "python"


def cfg_for(proto, channel, **kw):
    return config.load(f"{proto}_sim").with_(controller={"backend": kw.get("controller", CONTROLLER)},
                                             plant={"backend": kw.get("plant", PLANT)}, channel=channel)


def plain_cosim(cfg, n):
    """The same scenario without CAN: controller before plant each step (Gauss-Seidel, design section 7)."""
    c = backends.make_controller(cfg.controller)
    p = backends.make_plant(cfg.plant)
    H = cfg.period
    truth, taus = [p.truth()], []
    try:
        for k in range(n):
            q11, q21, dq11, dq21 = p.joints()
            c.set_measurements(q11, q21, dq11, dq21)
            assert c.do_step(k * H, H) == 0
            tau = c.torques()
            taus.append(tau)
            p.set_torques(*tau)
            p.do_step(k * H, H)
            truth.append(p.truth())
    finally:
        c.close()
        p.close()
    return np.array([[d["x"], d["y"], d["kappa"]] for d in truth]), np.array(taus)


@pytest.fixture(scope="module")
def cosim():
    cfg = cfg_for("cia402", "cosim")
    return plain_cosim(cfg, round(cfg.duration / cfg.period))


# The bound (controller.gateway.resolution) is torque payload + one encoder count per joint: below one count the
# controllers of both runs read the same counts and do not pull the runs together (the ODrive run's deviation,
# 3e-9 m, is far above its float32 torque term alone, 3e-10 m, and far below one count, 159 um).
PROTOS = ["cia402", "odrive"]


@pytest.mark.parametrize("proto", PROTOS)
def test_crossing_through_simulated_drives_matches_the_plain_cosimulation(proto, cosim):
    xs_ref, tau_ref = cosim
    cfg = cfg_for(proto, f"cross-{proto}")
    summary, gw = loop.run(cfg, sim=True)
    assert summary.faults == [] and summary.cycles == len(tau_ref)
    assert summary.crossed, summary.to_dict()
    assert summary.modes == summary.planned_modes == [1, -1, 1]  # crossed twice, as planned
    # the plant after 0 .. n steps (the safe stop's first tick applies the last torque; its quick-stop ticks
    # follow, after the co-simulation's end)
    tr = gw.world.truth.values()
    assert len(tr) >= len(xs_ref)
    tr = tr[: len(xs_ref)]
    n = len(tr)
    # judged where the bound claims something: out of the singular band (|kappa| >= ctrl.eps_sing)
    out = np.abs(xs_ref[:n, 2]) >= resolution.eps_sing()
    assert 0.9 * n < np.count_nonzero(out) < n  # both crossings' bands left out, nothing else
    dev = float(np.max(np.hypot(tr[out, 1] - xs_ref[:n][out, 0], tr[out, 2] - xs_ref[:n][out, 1])))
    tau_peak = float(np.max(np.abs(tau_ref)))
    terms = resolution.terms(cfg, tau_peak=tau_peak)
    bound = terms["bound_m"]
    print(f"{proto}: deviation {dev * 1e6:.3g} um, {resolution.format_terms(terms)}")
    assert dev <= bound, (dev, resolution.format_terms(terms))
    if proto == "cia402":
        # the torque payload is what separates the runs: 1 mN m per-mille steps leave a visible trace
        torque = resolution.torque_bound(cfg, tau_peak=tau_peak)
        assert dev > 1e-3 * torque
        assert torque < 1e-4  # < 0.1 mm: within the crossing tolerance of design section 11
    else:
        # float32 torques alone would not explain it: the encoder cell term is what holds
        assert dev > resolution.torque_bound(cfg, tau_peak=tau_peak), dev


def test_the_encoder_cell_term_is_what_one_count_does(cosim):
    """The bound's cell term is tight: the same co-simulation with one joint's encoder one count off (a run on
    the other side of a count edge, held there) drifts, out of the band, by at most the term and by more than half
    of it (the torque term's tightness is the CiA 402 check above)."""
    xs_ref, _ = cosim
    cfg = cfg_for("cia402", "cosim")
    n = round(cfg.duration / cfg.period)
    cell = resolution.cell_bound()
    out = np.abs(xs_ref[:, 2]) >= resolution.eps_sing()
    devs = []
    for j in (1, 2):
        xs, _ = plain_cosim(cfg.with_(plant={"backend": PLANT, "params": {f"encoder.offset{j}": resolution.encoder_cell()}}), n)
        devs.append(float(np.max(np.hypot(*(xs[out, :2] - xs_ref[out, :2]).T))))
    print(f"one count off: {devs[0] * 1e6:.3g} um (q11), {devs[1] * 1e6:.3g} um (q21); cell term {cell * 1e6:.3g} um")
    assert max(devs) <= cell and max(devs) > 0.5 * cell, (devs, cell)


def _run_to(tmp_path, proto, name, frame_log="frames.blf", duration=0.3, inject=("drop:0.1",)):
    cfg = cfg_for(proto, "repro").with_(frame_log=frame_log)
    out = tmp_path / name
    summary, gw = loop.run(cfg, sim=True, duration=duration, out_dir=out,
                           injections=[Injection.parse(s) for s in inject])
    return summary, gw, out


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
@pytest.mark.parametrize("frame_log", ["frames.blf", "frames.log"])
def test_two_identical_lockstep_runs_write_identical_logs(tmp_path, proto, frame_log):
    _, _, a = _run_to(tmp_path, proto, "a", frame_log)
    _, _, b = _run_to(tmp_path, proto, "b", frame_log)
    assert (a / "cycles.csv").read_bytes() == (b / "cycles.csv").read_bytes()
    assert (a / frame_log).read_bytes() == (b / frame_log).read_bytes()
    assert len((a / frame_log).read_bytes()) > 1000


@pytest.mark.parametrize("proto", ["cia402", "odrive"])
def test_every_torque_command_is_in_the_frame_log_and_agrees_with_the_cycle_log(tmp_path, proto):
    summary, gw, out = _run_to(tmp_path, proto, "log", inject=())
    H, k0 = gw.cfg.period, summary.startup_cycles
    axes = gw.cfg.axes
    frames = list(can.LogReader(str(out / "frames.blf")))
    assert len(frames) == len(gw.recorder.frames)
    cmd_ids = {(0x200 + ax.node_id) if proto == "cia402" else odrive.arbitration_id(ax.node_id, 0x0E): i
               for i, ax in enumerate(axes)}
    logged: dict[tuple[int, int], object] = {}
    stop: list[can.Message] = []
    for m in frames:
        if m.arbitration_id in cmd_ids and not m.is_rx:
            k = round(m.timestamp / H) - k0
            if k >= summary.cycles:
                stop.append(m)  # the safe stop on exit, in the tick after the last cycle
            elif k >= 0:
                i = cmd_ids[m.arbitration_id]
                assert (k, i) not in logged
                logged[(k, i)] = (struct.unpack("<Hh", m.data)[1] if proto == "cia402"
                                  else struct.unpack("<f", m.data)[0])
    rows = [line.split(",") for line in (out / "cycles.csv").read_text().splitlines()]
    header, rows = rows[0], rows[1:]
    col = {name: j for j, name in enumerate(header)}
    assert len(rows) == summary.cycles == 300
    assert len(logged) == 2 * len(rows)  # every cycle's two torque commands are in the frame log
    for r in rows:
        k = int(r[col["cycle"]])
        for i in range(2):
            payload = logged[(k, i)]
            assert float(r[col[f"payload{i + 1}"]]) == payload
            tau = float(r[col[f"tau_cmd{i + 1}"]])
            if proto == "cia402":
                assert payload == cia402.torque_to_permille(axes[i].motor_torque(tau), axes[i].rated_torque)
            else:
                assert payload == odrive.float32(axes[i].motor_torque(tau))
    assert any(float(r[col["tau_cmd1"]]) != 0.0 for r in rows)
    # safe stop on exit: zero torque to both drives (CiA 402: quick stop; disable voltage only in a later tick,
    # once the drives report their quick-stop reaction finished: the ramp is not cut)
    assert {cmd_ids[m.arbitration_id] for m in stop} == {0, 1}
    if proto == "cia402":
        assert all(struct.unpack("<Hh", m.data)[1] == 0 for m in stop)
        assert [struct.unpack("<Hh", m.data)[0] for m in stop] == [0x0002, 0x0002, 0x0000, 0x0000]
        assert stop[2].timestamp > stop[1].timestamp
    else:
        assert all(struct.unpack("<f", m.data)[0] == 0.0 for m in stop)


def test_cli_hil_prints_a_json_summary_and_exits_3_on_a_fault(tmp_path, capsys):
    from fivebar.ssp.cli import main

    args = ["hil", "--config", "odrive_sim", "--sim", "odrive", "--controller", "python", "--plant", "python",
            "--duration", "0.1", "--out", str(tmp_path), "--json"]
    from fivebar.plant import exit_codes
    assert main(args) == exit_codes.NOT_CROSSED  # 0.1 s: the run ends before the planned crossing
    d = json.loads(capsys.readouterr().out)
    assert d["cycles"] == 100 and d["faults"] == [] and d["crossed"] is False and d["protocol"] == "odrive"
    assert (tmp_path / "cycles.csv").is_file() and (tmp_path / "frames.blf").is_file()
    assert main(args + ["--inject", "controller_error@0.05"]) == exit_codes.SAFE_STOP
    d = json.loads(capsys.readouterr().out)
    assert d["latched"]["fault"] == "controller_error" and math.isclose(d["latched"]["t"], 0.05)


def test_cli_refuses_a_protocol_mismatch_with_one_line(capsys):
    from fivebar.ssp.cli import main

    assert main(["hil", "--config", "cia402_sim", "--sim", "odrive"]) == 2  # bad arguments: status 2 (issue 16)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--sim asks for odrive" in err[0]


@pytest.mark.parametrize("trans_type,delay", [(255, 0), (1, 1)])
def test_event_rpdo_applies_the_torque_in_its_cycle_a_sync_rpdo_one_cycle_later(trans_type, delay):
    # 255: Gauss-Seidel, tau_k drives the plant over [t_k, t_k+1); 1 (synchronous): the drive waits for the next
    # SYNC, so tau_k acts over [t_k+1, t_k+2): one step of delay, the Jacobi master of design section 7
    cfg = cfg_for("cia402", f"rpdo-{trans_type}")
    gw = loop.build(cfg, sim=True)
    gw.proto.rpdo_trans_type = trans_type
    try:
        gw.start()
        gw.run(0.3)
    finally:
        gw.close()
    rated = cfg.axes[0].rated_torque
    applied = list(gw.world.truth.column(5))  # joint 1 torque held over each plant step
    sent = [r[12] * rated / 1000.0 for r in gw.recorder.rows]  # payload of cycle k, in N m
    assert any(s != 0.0 for s in sent)
    for k in range(delay, len(sent)):
        assert applied[k] == sent[k - delay]
    assert all(a == 0.0 for a in applied[:delay])


@pytest.mark.skipif(not (backends.DEFAULT_CONTROLLER_FMU.is_file() and backends.DEFAULT_PLANT_FMU.is_file()),
                    reason="needs both FMUs (fivebar build)")
@pytest.mark.parametrize("proto", PROTOS)
def test_crossing_with_both_fmus_matches_the_project_fmpy_master(proto):
    """The same scenario through ssp.master.CoSimulation (Gauss-Seidel) and through the gateway."""
    from fivebar.ssp.master import CoSimulation
    from fivebar.ssp.scenario import Scenario

    sc = Scenario()
    params = sc.parameters()
    sim = CoSimulation(parameters=params, master="gauss-seidel")
    try:
        ref = sim.run(sc.t_end, sc.step)
    finally:
        sim.close()
    cfg = config.load(f"{proto}_sim").with_(
        controller={"backend": "fmu", "params": params["controller"]},
        plant={"backend": "fmu", "params": params["plant"]}, channel=f"fmus-{proto}", period=sc.step)
    summary, gw = loop.run(cfg, sim=True, duration=sc.t_end)
    assert summary.faults == [] and summary.crossed, summary.to_dict()
    tr = gw.world.truth.values()[: summary.cycles + 1]  # the plant at t_0 .. t_n (the safe stop's ticks follow)
    x_ref, y_ref = ref["plant.x"], ref["plant.y"]  # row k: the plant at t_k (t_0 .. t_n-1; older masters: t_n too)
    n = min(len(tr), len(x_ref))
    assert n >= len(tr) - 1
    out = np.abs(ref["plant.kappa"][:n]) >= resolution.eps_sing()  # where the bound claims something
    assert 0.9 * n < np.count_nonzero(out) < n
    dev = float(np.max(np.hypot(tr[:n, 1][out] - x_ref[:n][out], tr[:n, 2][out] - y_ref[:n][out])))
    tau_peak = float(np.max(np.abs(np.column_stack((ref["controller.tau1"], ref["controller.tau2"])))))
    terms = resolution.terms(cfg, tau_peak=tau_peak, ref_file=params["controller"]["ref.file"])
    assert dev <= terms["bound_m"], (dev, resolution.format_terms(terms))
