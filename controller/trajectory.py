"""The trajectory file format that the controller FMU plays back (``ref.file``).

``<name>.csv``: one header line ``t,x,y,vx,vy,ax,ay``, then one row per sample of numbers in SI units
(s, m, m/s, m/s^2), comma separated, no comments and no blank lines, on a uniform grid t_k = k dt from 0
(dt = 0.5 ms by default: two rows per 1 kHz control period). The last row is the end of the trajectory;
the robot stays there afterwards.

``<name>.json`` (the sidecar, same stem): what the plan promises, for the controller and the checker::

    {"format": "fivebar-trajectory", "version": 1, "csv": "<name>.csv", "columns": [...], "units": {...},
     "params": "dextar_like",
     "robot": {"name": "dextar_like", "source": "shipped", "path": null, "model": {"base.d": 0.118, ...}},
     "working_modes": [-1, 1], "criterion": "ts" | "wd" | "none",
     "objective": "jerk" | "effort" | "time" (what the planner minimised),
     "duration": s, "dt": s, "rows": N, "start": [x, y], "goal": [x, y], "return_trip": bool,
     "initial_assembly_mode": +1 | -1, "final_assembly_mode": +1 | -1,
     "crossings": [{"t", "x", "y", "vx", "vy", "speed", "speed_along_ts", "t_s": [..],
                    "direction_normal": [..], "assembly_mode_before", "assembly_mode_after"}],
     "feedforward": {"peak_tau_eq9": N m, "peak_tau_eq4": N m, "eps_sing": ..}}

``robot`` binds the trajectory to the robot it was planned for (version 2): the set's name, where it comes from
(``source``: "shipped", a set of plant/data found by its name; "file", the TOML at ``path``; "values", a bare
model given to the planner, rebuilt from the values here) and every model value (plant.params.MODEL_KEYS). A
run on a robot whose model values differ is refused (``check_robot``) unless the user asks for a mismatch
study. Version 1 sidecars (no ``robot``) are bound by the name in ``params`` alone.

``direction_normal`` is the unit normal of the Type 2 locus at the crossing point (grad kappa, pointing to
assembly mode +1); ``t_s`` the unit kernel direction of A_r there (kinematics.t_s sign convention).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fivebar.plant import exit_codes, params

COLUMNS = ("t", "x", "y", "vx", "vy", "ax", "ay")
HEADER = ",".join(COLUMNS)
UNITS = {"t": "s", "x": "m", "y": "m", "vx": "m/s", "vy": "m/s", "ax": "m/s^2", "ay": "m/s^2"}
FORMAT = "fivebar-trajectory"
VERSION = 2  # 2: the "robot" block (name, path, model values); 1: bound by the set's name alone
DEFAULT_DT = 5e-4
FLOAT_FMT = "%.15g"
DATA_DIR = Path(__file__).resolve().parent / "data"


class TrajectoryFileError(ValueError):
    """A trajectory file that cannot be played back; the message names the file and the line."""

    exit_status = exit_codes.BAD_INPUT


class RobotMismatch(ValueError):
    """A run whose robot is not the one its trajectory was planned for; the message names both and the first
    differing value."""

    exit_status = exit_codes.BAD_INPUT


@dataclass
class TrajectoryTable:
    """A sampled trajectory: t, x (N, 2), x', x'' and the sidecar's metadata (empty dict if none)."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def sidecar_path(csv_path: str | Path) -> Path:
    return Path(csv_path).with_suffix(".json")


def write_csv(path: str | Path, t: np.ndarray, x: np.ndarray, v: np.ndarray, a: np.ndarray) -> Path:
    """Write the CSV of the format above."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = np.column_stack((t, x, v, a))
    # np.savetxt writes "-0" for negative zeros; harmless for any strtod, kept as is.
    np.savetxt(path, data, fmt=FLOAT_FMT, delimiter=",", header=HEADER, comments="")
    return path


def save(traj, path: str | Path, dt: float = DEFAULT_DT, feedforward: dict | None = None) -> tuple[Path, Path]:
    """Write a planner.Trajectory as <path>.csv + <path>.json; returns both paths."""
    path = Path(path)
    if path.suffix != ".csv":
        path = path.with_suffix(".csv")
    n = int(round(traj.duration / dt))
    if abs(n * dt - traj.duration) > 1e-9:
        raise ValueError(f"duration {traj.duration:g} s is not a multiple of dt = {dt:g} s")
    t, x, v, a = traj.grid(dt)
    write_csv(path, t, x, v, a)
    meta = metadata(traj, dt, path.name, len(t))
    if feedforward:
        meta["feedforward"] = feedforward
    side = sidecar_path(path)
    side.write_text(json.dumps(meta, indent=2) + "\n")
    return path, side


def robot_meta(robot) -> dict:
    """The sidecar's "robot" block of a parameter set (anything plant.params.resolve takes)."""
    pset = params.resolve(robot)
    source = "shipped" if params.is_shipped(pset) else "values" if pset.path is None else "file"
    path = str(pset.path) if source == "file" else None
    return {"name": pset.model.name, "source": source, "path": path, "model": pset.model.to_dict()}


def metadata(traj, dt: float, csv_name: str, rows: int) -> dict:
    """The sidecar's dictionary for a planner.Trajectory."""
    final = traj.initial_mode * (-1) ** len(traj.crossings)
    robot = traj.robot if getattr(traj, "robot", None) is not None else traj.params_name
    return {
        "format": FORMAT,
        "version": VERSION,
        "csv": csv_name,
        "columns": list(COLUMNS),
        "units": UNITS,
        "params": traj.params_name,
        "robot": robot_meta(robot),
        "working_modes": list(traj.working_modes),
        "criterion": traj.criterion,
        "objective": getattr(traj, "objective", None),
        "duration": traj.duration,
        "dt": dt,
        "rows": rows,
        "start": [float(c) for c in traj.start],
        "goal": [float(c) for c in traj.goal],
        "return_trip": bool(traj.return_trip),
        "initial_assembly_mode": int(traj.initial_mode),
        "final_assembly_mode": int(final),
        "crossings": [
            {"t": c.t, "x": float(c.x[0]), "y": float(c.x[1]), "vx": float(c.v[0]), "vy": float(c.v[1]),
             "speed": c.speed, "speed_along_ts": c.speed_along_ts, "t_s": [float(e) for e in c.t_s],
             "direction_normal": [float(e) for e in c.normal],
             "assembly_mode_before": int(c.mode_before), "assembly_mode_after": int(c.mode_after)}
            for c in traj.crossings],
    }


def load_csv(path: str | Path, dt_tol: float = 1e-9) -> TrajectoryTable:
    """Read and validate a trajectory CSV; TrajectoryFileError names the file and line of the first fault."""
    path = Path(path)
    if not path.is_file():
        raise TrajectoryFileError(f"{path}: no such file")
    lines = path.read_text().splitlines()
    if not lines:
        raise TrajectoryFileError(f"{path}: empty file")
    head = [h.strip() for h in lines[0].split(",")]
    if tuple(head) != COLUMNS:
        raise TrajectoryFileError(f"{path}:1: header is '{lines[0]}', expected '{HEADER}'")
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            raise TrajectoryFileError(f"{path}:{i}: blank line")
        cells = line.split(",")
        if len(cells) != len(COLUMNS):
            raise TrajectoryFileError(f"{path}:{i}: {len(cells)} values, expected {len(COLUMNS)} ({HEADER})")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise TrajectoryFileError(f"{path}:{i}: not a number in '{line}'") from None
        bad = [COLUMNS[j] for j, v in enumerate(vals) if not math.isfinite(v)]
        if bad:
            raise TrajectoryFileError(f"{path}:{i}: {', '.join(bad)} not finite")
        rows.append(vals)
    if len(rows) < 2:
        raise TrajectoryFileError(f"{path}: {len(rows)} data row(s); at least 2 are needed")
    data = np.array(rows)
    t = data[:, 0]
    if t[0] != 0.0:
        raise TrajectoryFileError(f"{path}:2: t = {t[0]:g}, the grid must start at 0")
    dt = t[1] - t[0]
    if not dt > 0:
        raise TrajectoryFileError(f"{path}:3: t = {t[1]:g} does not increase")
    k = np.arange(len(t))
    off = np.abs(t - k * dt)
    j = int(np.argmax(off))
    if off[j] > dt_tol + 1e-12 * abs(t[j]):
        raise TrajectoryFileError(f"{path}:{j + 2}: t = {t[j]:.12g} is off the uniform grid "
                                  f"k dt = {k[j] * dt:.12g} (dt = {dt:g} s from the first two rows)")
    if dt > 1e-3 + 1e-12:
        raise TrajectoryFileError(f"{path}: dt = {dt:g} s is coarser than the 1 ms control period")
    return TrajectoryTable(t, data[:, 1:3], data[:, 3:5], data[:, 5:7], {}, path)


_REQUIRED = {"format": str, "version": int, "params": str, "working_modes": list, "criterion": str,
             "duration": (int, float), "dt": (int, float), "crossings": list, "initial_assembly_mode": int}


def load_meta(path: str | Path) -> dict:
    """Read and validate a sidecar JSON; TrajectoryFileError names the file and the key."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise TrajectoryFileError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    for key, typ in _REQUIRED.items():
        if key not in meta:
            raise TrajectoryFileError(f"{path}: missing key '{key}'")
        if not isinstance(meta[key], typ) or isinstance(meta[key], bool):
            raise TrajectoryFileError(f"{path}: '{key}' = {meta[key]!r} has the wrong type")
    if meta["format"] != FORMAT:
        raise TrajectoryFileError(f"{path}: format '{meta['format']}' is not '{FORMAT}'")
    wm = meta["working_modes"]
    if len(wm) != 2 or any(w not in (1, -1) for w in wm):
        raise TrajectoryFileError(f"{path}: working_modes = {wm} must be two of +1/-1")
    for i, c in enumerate(meta["crossings"]):
        for key in ("t", "x", "y", "assembly_mode_before", "assembly_mode_after"):
            if key not in c:
                raise TrajectoryFileError(f"{path}: crossings[{i}] has no '{key}'")
    if meta["version"] >= 2:
        robot = meta.get("robot")
        if not isinstance(robot, dict) or not isinstance(robot.get("name"), str) \
                or not isinstance(robot.get("model"), dict) or not isinstance(robot.get("path"), (str, type(None))):
            raise TrajectoryFileError(f"{path}: 'robot' = {robot!r} must be {{\"name\": str, \"path\": str or null, "
                                      "\"model\": {...}} (version 2)")
        if robot.get("source", "file" if robot["path"] else "shipped") not in ("shipped", "file", "values") \
                or (robot.get("source") == "file" and not robot["path"]):
            raise TrajectoryFileError(f"{path}: robot.source = {robot.get('source')!r} must be 'shipped', 'file' "
                                      "(with robot.path) or 'values'")
        missing = [k for k in params.MODEL_KEYS if k not in robot["model"]]
        if missing:
            raise TrajectoryFileError(f"{path}: robot.model has no '{missing[0]}'")
    return meta


# ---------------------------------------------------------------------------------------------- the robot

def planned_robot(meta: dict, side: str | Path) -> "params.ParameterSet":
    """The parameter set the trajectory was planned for, from where the sidecar says: its TOML (``robot.path``),
    a shipped set by its name, or (a robot planned from a bare model, no file) the model values it carries, with
    the shipped set's sensor, control and solver settings. TrajectoryFileError naming the sidecar, the key and
    the value when that set no longer exists."""
    robot = meta.get("robot") or {"name": meta["params"], "path": None, "source": "shipped"}
    source = robot.get("source") or ("file" if robot["path"] else "shipped")
    gone = "the parameter set this trajectory was planned for no longer exists (give the robot with --params)"
    if source == "values":
        model = params.FiveBarParams.from_dict(robot["model"], robot["name"], where=f"{side} robot.model")
        return params.resolve(model)
    where, key = (robot["path"], "robot.path") if source == "file" else (robot["name"], "robot.name"
                                                                          if "robot" in meta else "params")
    if source == "file" and not Path(where).is_file():
        raise TrajectoryFileError(f"{side}: {key} = '{where}': {gone}")
    try:
        return params.load(where)
    except params.ParameterError as exc:
        missing = source == "shipped" and "not found" in str(exc)
        raise TrajectoryFileError(f"{side}: {key} = '{where}': " + (gone if missing else " ".join(str(exc).split()))
                                  ) from None


def check_robot(meta: dict, side: str | Path, robot) -> None:
    """RobotMismatch unless `robot`'s model values are those the trajectory was planned with (round-off apart);
    a version 1 sidecar (no values) is checked by the set's name."""
    pset = params.resolve(robot)
    planned = meta.get("robot")
    csv = Path(side).with_suffix(".csv").name
    if planned is None:
        if pset.model.name != meta["params"]:
            raise RobotMismatch(f"robot {params.label(pset)} is not the robot {meta['params']} that {csv} was "
                                f"planned for (its sidecar, version 1, names the set only); give --params "
                                f"{meta['params']}, or --allow-other-robot for a mismatch study")
        return
    diff = params.first_difference(pset.model.to_dict(), planned["model"])
    if diff is None:
        return
    k, here, there = diff
    who = planned["name"] + (f" ({planned['path']})" if planned["path"] else "")
    edited = (planned["path"] is not None and pset.path is not None and str(pset.path) == planned["path"])
    why = " (the file was edited after planning)" if edited else ""
    raise RobotMismatch(f"robot {params.label(pset)} is not the robot {who} that {csv} was planned for{why}: "
                        f"{k} = {here:.12g} here, {there:.12g} in {Path(side).name}; give the trajectory's robot "
                        "with --params, plan one for this robot (fivebar plan --params), or --allow-other-robot "
                        "for a mismatch study")


def load(path: str | Path) -> TrajectoryTable:
    """CSV plus its sidecar if present (meta = {} without one); both validated."""
    table = load_csv(path)
    side = sidecar_path(path)
    if side.is_file():
        table.meta = load_meta(side)
        if abs(table.meta["dt"] - table.dt) > 1e-12:
            raise TrajectoryFileError(f"{side}: dt = {table.meta['dt']:g} s but {path} has dt = {table.dt:g} s")
        if "rows" in table.meta and table.meta["rows"] != len(table.t):
            raise TrajectoryFileError(f"{side}: rows = {table.meta['rows']} but {path} has {len(table.t)}")
    return table


def default_path(criterion: str = "ts", set_name: str = "dextar_like") -> Path:
    """The shipped default trajectory's CSV (``ts``) or its w_d = 0 variant (``wd``); for another parameter
    set than dextar_like, ``<set>_crossing[_wd].csv``."""
    stem = "default_crossing" if set_name == "dextar_like" else f"{set_name}_crossing"
    return DATA_DIR / (f"{stem}.csv" if criterion == "ts" else f"{stem}_{criterion}.csv")


__all__ = ["COLUMNS", "HEADER", "TrajectoryTable", "TrajectoryFileError", "save", "load", "load_csv",
           "load_meta", "write_csv", "metadata", "sidecar_path", "default_path", "DEFAULT_DT", "DATA_DIR",
           "RobotMismatch", "robot_meta", "planned_robot", "check_robot"]
