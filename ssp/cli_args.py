"""The system's argument checks: a law by name, ``--set COMPONENT.NAME=VALUE`` against the FMUs' variable table,
and every check of plant.cli_args re-exported, so a command imports one module.

- ``law_name``, ``law_names``: a law by name or ctrl.law number (controller.laws.LAW_NAMES);
- ``ASSIGNMENT``: ``--set COMPONENT.NAME=VALUE`` checked against the FMUs' variable table
  (build_scripts/variables.py, which generates the modelDescriptions): component and variable exist, the
  variable can be set, the value parses to its type. Its range is the FMU's to judge: a refused value is
  reported in the FMU's own words (ssp.master.ParameterRefused).

These need controller and build_scripts (and ssp.system's component names), so they sit at the system level;
the generic checks sit in plant.cli_args, below every layer that parses arguments.
"""

from __future__ import annotations

import math
from functools import lru_cache

from fivebar.plant.cli_args import *  # noqa: F401,F403 -- the generic checks, one definition each
from fivebar.plant.cli_args import __all__ as _generic
from fivebar.plant.cli_args import BadValue, UnknownName, _got, closest


def _laws(text: str, expected: str) -> tuple[str, ...]:
    from fivebar.controller import laws
    out = []
    for t in (t.strip() for t in str(text).split(",")):
        try:
            out.append(laws.LAW_NAMES[laws.law_by_name(int(t) if t.isdigit() else t)])
        except ValueError:
            raise UnknownName(f"{_got(text)}: unknown law {t!r}, expected {expected} "
                              f"{laws.describe()}{closest(t, laws.LAW_NAMES.values())}") from None
    return tuple(out)


def law_names(text: str) -> tuple[str, ...]:
    """A comma list of laws, each by name or ctrl.law number (controller.laws.LAW_NAMES): their names."""
    return _laws(text, "a comma list of")


law_names.__name__ = "laws"


def law_name(text: str) -> str:
    """One law by name or ctrl.law number: its name."""
    if "," in str(text):
        raise BadValue(f"{_got(text)}: one law expected")
    return _laws(text, "one of")[0]


law_name.__name__ = "law"


# --- --set COMPONENT.NAME=VALUE --------------------------------------------------------------------------------
SETTABLE = ("parameter", "input")


@lru_cache(maxsize=1)
def variable_table() -> dict[str, dict]:
    """component -> {name: Var} of the FMUs (build_scripts/variables.py: the modelDescriptions' source)."""
    from fivebar.build_scripts.variables import FMUS
    from fivebar.ssp import system
    return {comp: {v.name: v for v in FMUS[ident].variables()} for comp, ident in system.COMPONENTS.items()}


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _typed(key: str, var, text: str):
    t = var.type
    try:
        if t == "Float64":
            value = float(text)
            if not math.isfinite(value) and not var.accept_nonfinite:
                raise ValueError
            return value
        if t in ("Int32", "Int64", "UInt32"):
            return int(text, 10)
        if t == "Boolean":
            low = text.strip().lower()
            if low in _TRUE + _FALSE:
                return low in _TRUE
            raise ValueError
    except ValueError:
        kind = {"Float64": "a finite number", "Boolean": "true or false"}.get(t, "an integer")
        raise BadValue(f"{key}={text}: {text!r} is not {kind} ({key} is {t})") from None
    return text


def assignment(text: str) -> tuple[str, object]:
    """'plant.ee.m=0.08' -> ('plant.ee.m', 0.08); a bare model parameter ('ee.m=0.08') goes to both components."""
    from fivebar.plant.params import MODEL_KEYS
    key, sep, raw = str(text).partition("=")
    key = key.strip()
    if not sep or not key or not raw.strip():
        raise BadValue(f"{_got(text)}, expected COMPONENT.NAME=VALUE, e.g. plant.ee.m=0.08")
    table = variable_table()
    comp, _, name = key.partition(".")
    if comp in table and name:
        targets = [(comp, name)]
    elif key in MODEL_KEYS:
        targets = [(c, key) for c in table]
    else:
        known = [f"{c}.{n}" for c, vs in table.items() for n, v in vs.items() if v.causality in SETTABLE]
        raise UnknownName(f"{_got(text)}: no component or model parameter {key!r}; prefix it with "
                          f"{' or '.join(repr(c + '.') for c in table)} (only model parameters may go to both)"
                          f"{closest(key, known + list(MODEL_KEYS))}")
    value: object = None
    for comp, name in targets:
        v = table[comp].get(name)
        if v is None:
            settable = [n for n, var in table[comp].items() if var.causality in SETTABLE]
            raise UnknownName(f"{_got(text)}: {comp} has no variable {name!r}{closest(name, settable)}")
        if v.causality not in SETTABLE:
            raise BadValue(f"{_got(text)}: {comp}.{name} is an {v.causality}; only parameters and inputs "
                           "can be set")
        if name == "ctrl.law" and not raw.strip().lstrip("+-").isdigit():
            from fivebar.controller import laws  # a law by name: the one table's number
            value = laws.law_by_name(law_name(raw.strip()))
            continue
        value = _typed(key, v, raw.strip())
    return key, value


ASSIGNMENT = assignment


def parse_sets(items: list) -> dict[str, dict[str, object]]:
    """['plant.ee.m=0.08', 'controller.ctrl.Kp=400'] (or the (key, value) pairs `--set` parsed) -> per-component
    dicts, each value of its variable's type (ssp.cli_args.assignment)."""
    from fivebar.ssp import system
    return system.split_overrides(dict(assignment(i) if isinstance(i, str) else i for i in items))


__all__ = [*_generic, "ASSIGNMENT", "parse_sets", "variable_table", "law_name", "law_names"]
