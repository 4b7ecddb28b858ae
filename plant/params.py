"""Five-bar parameter sets: one data file per set, loaded and validated here, in one place.

The keys of the data file are the FMU parameter names of design section 6 (``base.d``, ``leg1.lp``, ...),
so the same file feeds the Python model and the FMUs' start values.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from fivebar.plant import exit_codes

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_SET = "dextar_like"


class ParameterError(ValueError):
    """A parameter set that cannot describe a five-bar robot; the message names the value."""

    exit_status = exit_codes.BAD_INPUT


@dataclass(frozen=True)
class Leg:
    """One 2R leg: proximal link (actuated at the base) and distal link (to the end effector)."""

    lp: float  # proximal length [m]
    ld: float  # distal length [m]
    m_p: float  # proximal mass [kg]
    c_p: float  # proximal CoM distance from the base joint [m]
    I_p: float  # proximal inertia about its CoM [kg m^2]
    m_d: float  # distal mass [kg]
    c_d: float  # distal CoM distance from the elbow [m]
    I_d: float  # distal inertia about its CoM [kg m^2]
    Ia: float  # rotor inertia on the actuated joint [kg m^2]
    fv: float  # viscous friction [N m s/rad]
    fc: float  # Coulomb friction [N m]


# FMU name suffix -> Leg field
_LEG_KEYS = {
    "lp": "lp", "ld": "ld",
    "prox.m": "m_p", "prox.c": "c_p", "prox.Izz": "I_p",
    "dist.m": "m_d", "dist.c": "c_d", "dist.Izz": "I_d",
    "Ia": "Ia", "fv": "fv", "fc": "fc",
}
MODEL_KEYS: tuple[str, ...] = (
    ("base.d",)
    + tuple(f"leg{i}.{k}" for i in (1, 2) for k in _LEG_KEYS)
    + ("ee.m", "gravity.x", "gravity.y")
)


@dataclass(frozen=True)
class FiveBarParams:
    """The model of design sections 3-5: base width, two legs, end-effector mass, in-plane gravity."""

    d: float
    leg1: Leg
    leg2: Leg
    m_e: float
    gx: float = 0.0
    gy: float = 0.0
    name: str = "custom"

    @property
    def legs(self) -> tuple[Leg, Leg]:
        return (self.leg1, self.leg2)

    @property
    def base(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """A11 and A21."""
        return ((-self.d / 2.0, 0.0), (self.d / 2.0, 0.0))

    def to_dict(self) -> dict[str, float]:
        """Flat mapping with the FMU parameter names."""
        out: dict[str, float] = {"base.d": self.d}
        for i, leg in ((1, self.leg1), (2, self.leg2)):
            for key, field in _LEG_KEYS.items():
                out[f"leg{i}.{key}"] = getattr(leg, field)
        out.update({"ee.m": self.m_e, "gravity.x": self.gx, "gravity.y": self.gy})
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, float], name: str = "custom", where: str | None = None) -> "FiveBarParams":
        """Build and validate from a flat mapping with the FMU parameter names; errors name `where` (the file
        and table, e.g. ``my.toml [model]``) or else the set."""
        where = where or f"parameter set '{name}'"
        missing = [k for k in MODEL_KEYS if k not in values]
        if missing:
            raise ParameterError(f"{where}: missing {', '.join(missing)}")
        unknown = [k for k in values if k not in MODEL_KEYS]
        if unknown:
            raise ParameterError(f"{where}: unknown parameter {', '.join(unknown)}")
        vals = {k: _as_float(where, k, values[k]) for k in MODEL_KEYS}
        legs = [Leg(**{f: vals[f"leg{i}.{k}"] for k, f in _LEG_KEYS.items()}) for i in (1, 2)]
        p = cls(vals["base.d"], legs[0], legs[1], vals["ee.m"], vals["gravity.x"], vals["gravity.y"], name)
        validate(p, where)
        return p

    def replace(self, **overrides: float) -> "FiveBarParams":
        """A copy with some FMU-named parameters changed (``p.replace(**{"ee.m": 0.08})``), validated."""
        vals = self.to_dict()
        for k, v in overrides.items():
            if k not in vals:
                raise ParameterError(f"unknown parameter {k}")
            vals[k] = v
        return FiveBarParams.from_dict(vals, self.name)


@dataclass(frozen=True)
class ParameterSet:
    """A whole data file: the model plus sensor, control and solver settings."""

    model: FiveBarParams
    sensors: Mapping[str, float]
    control: Mapping[str, float]
    solver: Mapping[str, float]
    path: Path | None = None

    def flat(self) -> dict[str, float]:
        """Every value under its FMU name."""
        return {**self.model.to_dict(), **self.sensors, **self.control, **self.solver}


def _as_float(where: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{where}: {key} = {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{where}: {key} = {v} is not finite")
    return v


def validate(p: FiveBarParams, where: str | None = None) -> None:
    """Raise ParameterError naming the first value that cannot describe a working five-bar."""
    where = where or f"parameter set '{p.name}'"

    def bad(key: str, value: float, why: str) -> ParameterError:
        return ParameterError(f"{where}: {key} = {value:g} {why}")

    if not p.d > 0:
        raise bad("base.d", p.d, "must be > 0")
    for i, leg in ((1, p.leg1), (2, p.leg2)):
        for key in ("lp", "ld", "prox.m", "dist.m"):
            v = getattr(leg, _LEG_KEYS[key])
            if not v > 0:
                raise bad(f"leg{i}.{key}", v, "must be > 0")
        for key in ("prox.Izz", "dist.Izz", "Ia", "fv", "fc"):
            v = getattr(leg, _LEG_KEYS[key])
            if v < 0:
                raise bad(f"leg{i}.{key}", v, "must be >= 0")
        if not 0 <= leg.c_p <= leg.lp:
            raise bad(f"leg{i}.prox.c", leg.c_p, f"must lie on the link, in [0, leg{i}.lp = {leg.lp:g}]")
        if not 0 <= leg.c_d <= leg.ld:
            raise bad(f"leg{i}.dist.c", leg.c_d, f"must lie on the link, in [0, leg{i}.ld = {leg.ld:g}]")
    if p.m_e < 0:
        raise bad("ee.m", p.m_e, "must be >= 0")
    # Reachable geometry: the two legs' annuli (around A11, A21) must overlap in a region of positive area.
    r1 = (abs(p.leg1.lp - p.leg1.ld), p.leg1.lp + p.leg1.ld)
    r2 = (abs(p.leg2.lp - p.leg2.ld), p.leg2.lp + p.leg2.ld)
    if p.d >= r1[1] + r2[1]:
        raise bad("base.d", p.d, f"is too wide: the legs reach at most {r1[1] + r2[1]:g} together")
    if p.d + r1[1] <= r2[0] or p.d + r2[1] <= r1[0]:
        raise bad("base.d", p.d, "leaves no reachable point: one leg's reach lies inside the other's hole")


def load(name_or_path: str | Path = DEFAULT_SET) -> ParameterSet:
    """Load a parameter set by name (``dextar_like``) or path, validated."""
    path = Path(name_or_path)
    if not path.suffix:
        path = DATA_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        known = ", ".join(sorted(f.stem for f in DATA_DIR.glob("*.toml")))
        raise ParameterError(f"parameter set '{name_or_path}' not found (known sets: {known})")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from exc
    name = str(raw.get("name", path.stem))
    if "model" not in raw:
        raise ParameterError(f"{path}: no [model] table")
    model = FiveBarParams.from_dict(raw["model"], name, where=f"{path} [model]")
    sections = {}
    for section in ("sensors", "control", "solver"):
        table = raw.get(section, {})
        sections[section] = {k: _as_float(f"{path} [{section}]", k, v) for k, v in table.items()}
    sensors, control, solver = sections["sensors"], sections["control"], sections["solver"]
    if sensors.get("encoder.counts_per_rev", 0) < 0:
        raise ParameterError(f"{path} [sensors]: encoder.counts_per_rev = "
                             f"{sensors['encoder.counts_per_rev']:g} must be >= 0 (0 = ideal)")
    for section, key in (("control", "ctrl.tau_max"), ("control", "ctrl.period"), ("solver", "solver.h_max")):
        v = {**control, **solver}.get(key)
        if v is not None and not v > 0:
            raise ParameterError(f"{path} [{section}]: {key} = {v:g} must be > 0")
    return ParameterSet(model, sensors, control, solver, path.resolve())


def resolve(robot: "str | Path | ParameterSet | FiveBarParams" = DEFAULT_SET) -> ParameterSet:
    """A robot given as a set name, a TOML path, a ParameterSet or a bare model (FiveBarParams: its sensor,
    control and solver settings are the shipped set's) -> its ParameterSet, validated."""
    if isinstance(robot, ParameterSet):
        return robot
    if isinstance(robot, FiveBarParams):
        validate(robot)
        shipped = load(DEFAULT_SET)
        return ParameterSet(robot, shipped.sensors, shipped.control, shipped.solver, None)
    return load(robot)


def is_shipped(pset: ParameterSet) -> bool:
    """True for a set of plant/data (named by its name alone in sidecars: no path on the user's disk)."""
    return pset.path is not None and pset.path.parent == DATA_DIR.resolve() and pset.path.stem == pset.model.name


def label(pset: ParameterSet) -> str:
    """'dextar_like' for a shipped set, 'name (path)' for a user's file, 'name (no file)' for a bare model."""
    if is_shipped(pset):
        return pset.model.name
    return f"{pset.model.name} ({pset.path if pset.path is not None else 'no file'})"


# relative tolerance of a model value: equal values read from TOML and JSON agree to the bit; this allows a
# value written by another program with a few digits of round-off, and nothing a robot could differ by
MODEL_RTOL = 1e-12


def first_difference(a: Mapping[str, float], b: Mapping[str, float]) -> tuple[str, float, float] | None:
    """The first model parameter (MODEL_KEYS order) whose values differ beyond round-off: (key, a, b)."""
    for k in MODEL_KEYS:
        va, vb = a.get(k), b.get(k)
        if va is None or vb is None:
            return (k, float("nan") if va is None else float(va), float("nan") if vb is None else float(vb))
        if not math.isclose(float(va), float(vb), rel_tol=MODEL_RTOL, abs_tol=1e-300):
            return (k, float(va), float(vb))
    return None


def to_toml(pset: ParameterSet) -> str:
    """The set as a data file that load() reads back to the same values."""
    def fmt(v: float) -> str:
        return repr(float(v))  # the shortest text that reads back to the same double
    lines = [f'name = "{pset.model.name}"', "", "[model]"]
    lines += [f'"{k}" = {fmt(v)}' for k, v in pset.model.to_dict().items()]
    for section, table in (("sensors", pset.sensors), ("control", pset.control), ("solver", pset.solver)):
        lines += ["", f"[{section}]"] + [f'"{k}" = {fmt(v)}' for k, v in table.items()]
    return "\n".join(lines) + "\n"


def dextar_like() -> FiveBarParams:
    """The reference model of design section 5."""
    return load(DEFAULT_SET).model


__all__ = ["Leg", "FiveBarParams", "ParameterSet", "ParameterError", "load", "dextar_like", "validate",
           "MODEL_KEYS", "resolve", "is_shipped", "label", "first_difference", "to_toml"]
