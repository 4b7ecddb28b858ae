"""Gateway configuration: one TOML file, loaded and validated here, in one place.

See ``controller/gateway/data/*_sim.toml`` for commented examples of both protocols. Joint quantities are
those of the five-bar (design section 3: q11, q21 absolute from the x axis, torques at the joints); the
drive sees the motor side: ``motor = sign * gear_ratio * (joint - offset)`` for angles and
``tau_motor = sign * tau_joint / gear_ratio`` for torques.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from fivebar.plant import exit_codes

DATA_DIR = Path(__file__).resolve().parent / "data"
EXAMPLES_DIR = DATA_DIR  # shipped with the package (pyproject package-data: gateway/data/*)
DEFAULT_EDS = DATA_DIR / "fivebar_cst_drive.eds"
PROTOCOLS = ("cia402", "odrive")


class ConfigError(ValueError):
    """A configuration that cannot run; the message names the key and the value."""

    exit_status = exit_codes.BAD_INPUT


@dataclass(frozen=True)
class Axis:
    """One joint and its drive."""

    name: str
    node_id: int
    gear_ratio: float = 1.0  # motor turns per joint turn
    sign: int = 1  # +1 or -1: motor direction relative to the joint angle
    offset: float = 0.0  # joint angle [rad] at motor position zero
    counts_per_rev: int = 131072  # motor encoder counts per motor turn (CiA 402 0x6064)
    velocity_unit: float = 0.001  # counts/s per unit of 0x606C (0.001: milli-counts per second)
    rated_torque: float = 1.0  # motor rated torque [N m] (CiA 402 0x6076; 0x6071 is per-mille of it)
    torque_constant: float = 0.0  # N m / A (ODrive; for reporting current, 0 = unknown)
    q_min: float = -math.pi  # joint range [rad]
    q_max: float = math.pi
    tau_max: float = 4.0  # joint torque clamp [N m]
    tau_rate_max: float = 4000.0  # joint torque slew limit [N m / s]

    # --- joint <-> motor ------------------------------------------------------------------------------------
    def motor_angle(self, q: float) -> float:
        return self.sign * self.gear_ratio * (q - self.offset)

    def joint_angle(self, motor: float) -> float:
        return self.sign * motor / self.gear_ratio + self.offset

    def joint_velocity(self, motor_vel: float) -> float:
        return self.sign * motor_vel / self.gear_ratio

    def motor_velocity(self, dq: float) -> float:
        return self.sign * self.gear_ratio * dq

    def motor_torque(self, tau: float) -> float:
        return self.sign * tau / self.gear_ratio

    def joint_torque(self, tau_motor: float) -> float:
        return self.sign * tau_motor * self.gear_ratio


@dataclass(frozen=True)
class Safety:
    # this many consecutive cycles without fresh feedback: fault. Each of them holds the last torque, as a late
    # cycle does (the controller is not stepped on a held reading), so the default is the same budget:
    # floor(drive_watchdog / (2 period)), at least 1
    feedback_timeout_cycles: int | None = None
    heartbeat_timeout: float = 0.35  # s without a heartbeat: fault
    heartbeat_period: float = 0.1  # s, the heartbeat the drives are asked to produce
    frozen_cycles: int = 20  # position bit-identical this many cycles while velocity says it moves: fault
    max_joint_speed: float = 40.0  # rad/s: a position step implying more is implausible
    startup_timeout: float = 0.5  # s (simulated or real) to reach Operation Enabled / closed loop
    stop_timeout: float = 0.1  # s: the safe stop waits this long at most for the drives' quick-stop reaction
    # The drives' own watchdog: a CiA 402 drive's SYNC/RPDO timeout, an ODrive's axis.config.watchdog_timeout.
    # Past it without a frame from the gateway the drive switches its torque off by itself; the simulated
    # drives use this value.
    drive_watchdog: float = 0.01  # s
    # Real-time lateness budget (cyclic phase only): a cycle that starts more than one period late is late; the
    # drive held the last torque meanwhile, and so does the gateway in that cycle (counted, logged). A cycle
    # later than max_late, or more than max_consecutive_late late cycles in a row, is an overrun fault.
    # Defaults (None) derive from drive_watchdog: half of it, so the gap the drive sees stays within its watchdog.
    max_late: float | None = None  # s; default drive_watchdog / 2
    max_consecutive_late: int | None = None  # default floor(drive_watchdog / (2 period)), at least 1

    def late_budget(self, period: float) -> tuple[float, int]:
        """(max_late [s], max_consecutive_late) at this period, the defaults derived from drive_watchdog."""
        ml = self.max_late if self.max_late is not None else self.drive_watchdog / 2
        mc = (self.max_consecutive_late if self.max_consecutive_late is not None
              else max(1, math.floor(self.drive_watchdog / (2 * period) + 1e-9)))
        return ml, mc

    def feedback_timeout(self, period: float) -> int:
        """feedback_timeout_cycles at this period, the default derived from drive_watchdog (as late_budget's)."""
        if self.feedback_timeout_cycles is not None:
            return self.feedback_timeout_cycles
        return max(1, math.floor(self.drive_watchdog / (2 * period) + 1e-9))


@dataclass(frozen=True)
class GatewayConfig:
    protocol: str
    axes: tuple[Axis, Axis]
    interface: str = "virtual"
    channel: str = "fivebar-hil"
    bitrate: int = 1_000_000
    period: float = 0.001
    duration: float = 5.0
    # the one cycle (the C cycle) on one of three clocks: "lockstep" (simulation: the simulated clock, drives in
    # process, nothing injected moves the time on, bit-reproducible), "simulated" (the same clock taking injected
    # stalls: the real-time logic tested whatever the host does), "realtime" (the wall clock: hardware, or drives
    # out of process)
    clock: str = "lockstep"
    spin: float = 0.0003  # realtime: busy-wait this long before each deadline, sleep before that
    feedback_window: float = 0.0007  # realtime: wait at most this long after the cycle start for the feedback
    rt_priority: int = 50  # realtime: SCHED_FIFO priority asked for (0: do not ask)
    cpu: int | None = -1  # realtime: pin the gateway to this CPU (-1: the last one allowed; None: do not pin)
    lock_memory: bool = True  # realtime: mlockall (no page faults in the cycle)
    busy_poll: bool = False  # realtime: poll the socket for the feedback instead of sleeping until it arrives
    eds: Path = DEFAULT_EDS
    sync_id: int = 0x80
    safety: Safety = field(default_factory=Safety)
    controller: dict[str, Any] = field(default_factory=dict)  # backend name + options (see backends)
    plant: dict[str, Any] = field(default_factory=dict)  # simulated drives' plant backend + options
    frame_log: str = "frames.blf"
    cycle_log: str = "cycles.csv"
    path: Path | None = None
    # the robot and its trajectory (top-level ``params = "NAME|TOML"``, ``trajectory = "CSV"``, relative to this
    # file): `fivebar hil` gives both backends that robot's values and the trajectory, as every command does
    # (ssp.scenario.for_robot); None: the FMUs' own start values (dextar_like) and shipped trajectory
    robot: str | None = None
    trajectory: Path | None = None

    def with_(self, **changes: Any) -> "GatewayConfig":
        return replace(self, **changes)


def _num(where: str, key: str, v: Any, *, positive: bool = False, integer: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{where}: {key} = {v!r} is not a number")
    if integer and not float(v).is_integer():
        raise ConfigError(f"{where}: {key} = {v!r} must be an integer")
    if not math.isfinite(v):
        raise ConfigError(f"{where}: {key} = {v} is not finite")
    if positive and not v > 0:
        raise ConfigError(f"{where}: {key} = {v} must be > 0")
    return int(v) if integer else float(v)


# The keys each table accepts (one list, checked for every table: a misspelt key is an error, never a silently
# used default).
TABLES: dict[str, tuple[str, ...]] = {
    "bus": ("interface", "channel", "bitrate"),
    "loop": ("period", "duration", "clock", "spin", "feedback_window", "rt_priority", "cpu", "lock_memory",
             "busy_poll"),
    "protocol": ("name", "eds"),
    "safety": tuple(Safety.__dataclass_fields__),
    "controller": ("backend", "fmu", "params"),
    "plant": ("backend", "fmu", "params"),
    "record": ("frame_log", "cycle_log"),
    "axis": tuple(f for f in Axis.__dataclass_fields__),
}


def check_keys(where: str, table: str, raw: dict[str, Any], valid: tuple[str, ...] | list[str]) -> None:
    """An unknown key is an error naming it and the closest valid key (difflib)."""
    for key in raw:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1, cutoff=0.0)
            prefix = f"{table}." if table else ""
            hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
            raise ConfigError(f"{where}: unknown key {prefix}{key}{hint}; valid keys: {', '.join(valid)}")


def _axis(where: str, raw: dict[str, Any], protocol: str) -> Axis:
    check_keys(where, "", raw, TABLES["axis"])
    if "name" not in raw or "node_id" not in raw:
        raise ConfigError(f"{where}: needs name and node_id")
    vals: dict[str, Any] = {"name": str(raw["name"])}
    nid = _num(where, "node_id", raw["node_id"], integer=True)
    low, top = (1, 127) if protocol == "cia402" else (0, 0x3F)
    if not low <= nid <= top:
        raise ConfigError(f"{where}: node_id = {nid} must be in {low}..{top} for {protocol}")
    vals["node_id"] = nid
    for key in ("gear_ratio", "rated_torque", "tau_max", "tau_rate_max", "velocity_unit"):
        if key in raw:
            vals[key] = _num(where, key, raw[key], positive=True)
    for key in ("offset", "q_min", "q_max", "torque_constant"):
        if key in raw:
            vals[key] = _num(where, key, raw[key])
    if "counts_per_rev" in raw:
        vals["counts_per_rev"] = _num(where, "counts_per_rev", raw["counts_per_rev"], positive=True, integer=True)
    if "sign" in raw:
        s = _num(where, "sign", raw["sign"], integer=True)
        if s not in (1, -1):
            raise ConfigError(f"{where}: sign = {s} must be +1 or -1")
        vals["sign"] = s
    ax = Axis(**vals)
    if not ax.q_min < ax.q_max:
        raise ConfigError(f"{where}: q_min = {ax.q_min} must be < q_max = {ax.q_max}")
    if protocol == "cia402" and 1000.0 * ax.tau_max / ax.gear_ratio / ax.rated_torque > 32767:
        raise ConfigError(f"{where}: tau_max = {ax.tau_max} N m is beyond the int16 per-mille range of "
                          f"rated_torque = {ax.rated_torque} N m")
    return ax


TOP_KEYS = ("params", "trajectory")  # the robot and its trajectory, before the first table


def _robot(where: str, raw: dict[str, Any], path: Path | None) -> dict[str, Any]:
    """params (a set name or TOML, relative to the config file) and trajectory (a CSV with its sidecar)."""
    from fivebar.plant import params as parameters
    out: dict[str, Any] = {}
    for key in TOP_KEYS:
        if key in raw and not isinstance(raw[key], str):
            raise ConfigError(f"{where}: {key} = {raw[key]!r} must be a string (a file or set name)")
    if "params" in raw:
        text = raw["params"]
        rel = Path(text)
        if path is not None and not rel.is_absolute() and (path.parent / rel).is_file():
            text = str(path.parent / rel)
        try:
            parameters.load(text)
        except parameters.ParameterError as exc:
            raise ConfigError(f"{where}: params = {raw['params']!r}: {' '.join(str(exc).split())}") from None
        out["robot"] = text
    if "trajectory" in raw:
        t = Path(raw["trajectory"])
        if path is not None and not t.is_absolute():
            t = path.parent / t
        if t.suffix != ".csv" or not t.is_file() or not t.with_suffix(".json").is_file():
            raise ConfigError(f"{where}: trajectory = {raw['trajectory']!r}: no such trajectory CSV with its "
                              f".json sidecar ({t})")
        out["trajectory"] = t
    return out


def from_dict(raw: dict[str, Any], path: Path | None = None) -> GatewayConfig:
    """Build and validate a configuration from the parsed TOML tables."""
    where = str(path) if path else "gateway config"
    check_keys(where, "", raw, tuple(TABLES) + TOP_KEYS)
    for table, valid in TABLES.items():
        if table != "axis":
            t = raw.get(table, {})
            if not isinstance(t, dict):
                raise ConfigError(f"{where}: {table} must be a table ([{table}]), not {t!r}")
            check_keys(where, table, t, valid)
    if not isinstance(raw.get("axis", []), list):
        raise ConfigError(f"{where}: axis must be an array of tables ([[axis]])")
    proto = raw.get("protocol", {}).get("name")
    if proto not in PROTOCOLS:
        raise ConfigError(f"{where}: protocol.name = {proto!r} must be one of {', '.join(PROTOCOLS)}")
    axes_raw = raw.get("axis", [])
    if len(axes_raw) != 2:
        raise ConfigError(f"{where}: needs exactly two [[axis]] tables (q11, q21), found {len(axes_raw)}")
    axes = tuple(_axis(f"{where} [[axis]] {i + 1}", a, proto) for i, a in enumerate(axes_raw))
    if axes[0].node_id == axes[1].node_id:
        raise ConfigError(f"{where}: both axes have node_id {axes[0].node_id}")
    bus = raw.get("bus", {})
    loop = raw.get("loop", {})
    kw: dict[str, Any] = {"protocol": proto, "axes": axes, "path": path, **_robot(where, raw, path)}
    if "interface" in bus:
        kw["interface"] = str(bus["interface"])
    if "channel" in bus:
        kw["channel"] = str(bus["channel"])
    if "bitrate" in bus:
        kw["bitrate"] = _num(where, "bus.bitrate", bus["bitrate"], positive=True, integer=True)
    for key in ("period", "duration", "spin", "feedback_window"):
        if key in loop:
            kw[key] = _num(where, f"loop.{key}", loop[key], positive=key not in ("spin", "feedback_window"))
    if "rt_priority" in loop:
        kw["rt_priority"] = _num(where, "loop.rt_priority", loop["rt_priority"], integer=True)
        if not 0 <= kw["rt_priority"] <= 99:
            raise ConfigError(f"{where}: loop.rt_priority = {kw['rt_priority']} must be in 0..99 (0: do not ask)")
    if "cpu" in loop:
        kw["cpu"] = _num(where, "loop.cpu", loop["cpu"], integer=True)
        if kw["cpu"] < -1:
            raise ConfigError(f"{where}: loop.cpu = {kw['cpu']} must be a CPU number or -1 (the last one)")
    for key in ("lock_memory", "busy_poll"):
        if key in loop:
            if not isinstance(loop[key], bool):
                raise ConfigError(f"{where}: loop.{key} = {loop[key]!r} must be true or false")
            kw[key] = loop[key]
    if "clock" in loop:
        if loop["clock"] not in ("lockstep", "realtime", "simulated"):
            raise ConfigError(f"{where}: loop.clock = {loop['clock']!r} must be lockstep, realtime or simulated")
        kw["clock"] = loop["clock"]
    p = raw.get("protocol", {})
    if "eds" in p:
        eds = Path(p["eds"])
        if not eds.is_absolute() and path is not None:
            eds = path.parent / eds
        if not eds.is_file():
            raise ConfigError(f"{where}: protocol.eds = {p['eds']} not found")
        kw["eds"] = eds
    s = raw.get("safety", {})
    sv = {k: _num(where, f"safety.{k}", v, positive=True, integer=k.endswith("_cycles") or k.endswith("_late")
                  and k.startswith("max_consecutive")) for k, v in s.items()}
    kw["safety"] = Safety(**sv)
    kw["controller"] = dict(raw.get("controller", {}))
    kw["plant"] = dict(raw.get("plant", {}))
    rec = raw.get("record", {})
    if "frame_log" in rec:
        kw["frame_log"] = str(rec["frame_log"])
    if "cycle_log" in rec:
        kw["cycle_log"] = str(rec["cycle_log"])
    cfg = GatewayConfig(**kw)
    if cfg.safety.heartbeat_timeout <= cfg.safety.heartbeat_period:
        raise ConfigError(f"{where}: safety.heartbeat_timeout = {cfg.safety.heartbeat_timeout} must exceed "
                          f"safety.heartbeat_period = {cfg.safety.heartbeat_period}")
    return cfg


def load(path: str | Path) -> GatewayConfig:
    """Load a gateway configuration file (or the name of a shipped example: ``cia402_sim``, ``odrive_sim``)."""
    p = Path(path)
    if not p.suffix and not p.exists():
        p = EXAMPLES_DIR / f"{path}.toml"
    if not p.is_file():
        raise ConfigError(f"gateway config {path} not found")
    try:
        raw = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
    return from_dict(raw, p.resolve())
