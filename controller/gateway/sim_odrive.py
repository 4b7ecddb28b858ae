"""A simulated ODrive on python-can's virtual bus, backed by the world's plant: the CAN Simple protocol's axis
state machine (IDLE / CLOSED_LOOP_CONTROL), controller mode, Set_Input_Torque, cyclic encoder estimates (every
cycle) and heartbeats (every 100 ms), RTR requests, Clear_Errors, Estop, Reboot."""

from __future__ import annotations

import math
from typing import Any

import can

from fivebar.controller.gateway import odrive
from fivebar.controller.gateway.config import Axis, GatewayConfig
from fivebar.controller.gateway.injection import DriveFaults


class SimOdrive:
    """An ODrive axis speaking CAN Simple, on its own virtual bus."""

    HEARTBEAT_PERIOD = 0.1  # s (heartbeat_msg_rate_ms = 100, the firmware default)
    ERROR_DRV_FAULT = 0x20  # ODriveError.DRV_FAULT (0.6)
    ERROR_ESTOP = 0x4000  # AxisError ESTOP_REQUESTED
    ERROR_WATCHDOG = odrive.AXIS_ERROR_WATCHDOG_TIMER_EXPIRED
    def __init__(self, axis: Axis, index: int, cfg: GatewayConfig, world: Any, faults: DriveFaults) -> None:
        # world: the sim_drives.SimWorld that owns this drive (not imported: it imports this module)
        self.axis, self.index, self.cfg, self.world, self.faults = axis, index, cfg, world, faults
        # axis.config.watchdog_timeout (safety.drive_watchdog), fed by every command frame to the axis
        self.watchdog_timeout = cfg.safety.drive_watchdog
        self.bus = world.bus
        self.frozen: tuple[float, float] | None = None
        # the drive's own clock: it samples the encoder estimate it sends at a tick this long before the tick (in
        # lock-step, 0 <= sample_lead < the period; 0: at the tick, the gateway's cycle time)
        self.sample_lead = 0.0
        self.sampled: tuple[tuple[float, float], float] | None = None  # ((q, dq), t_abs) of the last sample
        self.sent_sample_t: float | None = None  # t_abs at which the last estimate sent was sampled
        self._boot()

    def _boot(self) -> None:
        self.state = odrive.AxisState.IDLE
        self.error = 0
        self.control_mode = odrive.ControlMode.POSITION_CONTROL  # the firmware default
        self.input_mode = odrive.InputMode.PASSTHROUGH
        self.input_torque = 0.0
        self.next_hb: float | None = None
        self.silent_until = -1.0
        self.last_fed: int | None = None

    def _send(self, msg: can.Message, stamped: bool = False) -> None:
        if not stamped:
            msg.timestamp = self.world.t_abs
        self.bus.send(msg)

    def power_on(self) -> bool:
        return (self.state == odrive.AxisState.CLOSED_LOOP_CONTROL
                and self.control_mode == odrive.ControlMode.TORQUE_CONTROL)

    def applied_joint_torque(self) -> float:
        if not self.power_on():
            return 0.0
        return self.axis.joint_torque(self.input_torque)

    def handle(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id:
            return
        node, cmd = odrive.split_id(msg.arbitration_id)
        if node != self.axis.node_id:
            return
        nid = node
        if msg.is_remote_frame:
            if cmd == odrive.Cmd.GET_ENCODER_ESTIMATES:
                self._send(self._estimates())
            elif cmd == odrive.Cmd.GET_ERROR:
                self._send(odrive.error_frame(nid, self.error, self.error))
            return
        d = bytes(msg.data)
        self.last_fed = self.world.tick()
        if cmd == odrive.Cmd.SET_INPUT_TORQUE and len(d) == 4:
            self.input_torque = max(-self.axis.tau_max, min(self.axis.tau_max, odrive.decode_f32(d)))
        elif cmd == odrive.Cmd.SET_AXIS_STATE and len(d) >= 4:
            req = odrive.decode_u32(d)
            if req == odrive.AxisState.CLOSED_LOOP_CONTROL:
                if not self.error:
                    self.state = odrive.AxisState.CLOSED_LOOP_CONTROL
            elif req == odrive.AxisState.IDLE:
                self.state = odrive.AxisState.IDLE
        elif cmd == odrive.Cmd.SET_CONTROLLER_MODE and len(d) == 8:
            cm, im = odrive.decode_2u32(d)
            self.control_mode, self.input_mode = odrive.ControlMode(cm), odrive.InputMode(im)
        elif cmd == odrive.Cmd.CLEAR_ERRORS:
            self.error = 0
        elif cmd == odrive.Cmd.ESTOP:
            self.error |= self.ERROR_ESTOP
            self.state = odrive.AxisState.IDLE
        elif cmd == odrive.Cmd.REBOOT:
            self._reboot()

    def _reboot(self) -> None:
        self._boot()
        self.silent_until = self.world.t_abs + 0.05 - 1e-9  # the firmware takes a while to come back

    def sample(self, joint: tuple[float, float], t_abs: float) -> None:
        """The world's plant as this drive's clock samples it (``sample_lead`` before the tick)."""
        self.sampled = (joint, t_abs)

    def _estimates(self, cyclic: bool = False) -> can.Message:
        """The encoder estimates; ``cyclic`` (the frame the drive sends at its tick): sampled ``sample_lead``
        before it, stamped with that time (its arrival)."""
        ax, t = self.axis, self.world.plant_time
        q, dq = self.world.joint(self.index)
        t_sample = self.world.t_abs
        if cyclic and self.sample_lead > 0 and self.sampled is not None and self.world.plant_started:
            (q, dq), t_sample = self.sampled
        self.sent_sample_t = t_sample
        pos = ax.motor_angle(q) / (2 * math.pi)
        vel = ax.motor_velocity(dq) / (2 * math.pi)
        if self.faults.active("frozen", t):
            if self.frozen is None:
                self.frozen = (pos, vel)
            pos, vel = self.frozen
        if self.faults.active("nan", t):
            pos = float("nan")
        if self.faults.active("range", t):
            pos = ax.motor_angle(ax.q_max + 0.1) / (2 * math.pi)
        msg = odrive.encoder_estimates(ax.node_id, pos, vel)
        msg.timestamp = t_sample
        return msg

    def on_time(self, t_abs: float) -> None:
        t = self.world.plant_time
        f = self.faults
        nid = self.axis.node_id
        if f.once("drive_fault", t) or f.once("emcy", t):  # ODrive has no EMCY: both are an axis error
            self.error |= self.ERROR_DRV_FAULT
            self.state = odrive.AxisState.IDLE
        if f.once("reboot", t):
            self._reboot()
        if (self.state == odrive.AxisState.CLOSED_LOOP_CONTROL and self.last_fed is not None
                and (self.world.tick() - self.last_fed) * self.world.H > self.watchdog_timeout + 1e-9):
            self.error |= self.ERROR_WATCHDOG  # the master went quiet: disarm
            self.state = odrive.AxisState.IDLE
        if t_abs < self.silent_until:
            return
        if self.next_hb is None:
            self.next_hb = self.world.tick()
        if self.world.plant_started and not f.drop(t):
            m = self._estimates(cyclic=True)
            if f.budget("malformed", t, 3):
                m = can.Message(arbitration_id=m.arbitration_id, data=m.data[:5], is_extended_id=False,
                                timestamp=m.timestamp)
            self._send(m, stamped=True)
        elif not self.world.plant_started:
            self._send(self._estimates())
        if f.budget("unknown_id", t, 3):
            self._send(can.Message(arbitration_id=odrive.arbitration_id(nid, 0x1F), data=b"\x00", is_extended_id=False))
        if self.world.tick() >= self.next_hb:
            if not f.active("heartbeat_loss", t):
                self._send(odrive.heartbeat(nid, odrive.Heartbeat(self.error, int(self.state), 0, False)))
            self.next_hb = self.world.tick() + max(1, round(self.HEARTBEAT_PERIOD / self.world.H))
