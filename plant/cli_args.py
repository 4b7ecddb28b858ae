"""Argument checks shared by every `fivebar` command: one definition per kind of argument, used as argparse
``type=`` so a bad value is refused before any work, in one line that names the argument, the value and what
is allowed (``fivebar campaign: argument --runs: got '0', expected an integer >= 1``).

- numbers: ``integer(lo, hi)`` and ``real(lo, hi, ...)``, with the common ``COUNT``, ``SEED``, ``WORKERS``,
  ``TIME`` (a finite time > 0 s);
- files: ``input_file(*suffixes)``, ``output_file(*suffixes)``, ``output_dir``, ``TRAJECTORY`` (a CSV with its
  .json sidecar), ``PARAM_SET`` (a parameter-set name or TOML file, loaded and validated);
- names: ``one_of(choices)``, ``names(choices)`` (a comma list), closest names suggested;
- the system-level ones (laws by name, ``--set COMPONENT.NAME=VALUE`` against the FMUs' variable table) are in
  ssp/cli_args.py, which re-exports these: they live here, in the lowest layer, because plant, controller and
  build_scripts parse arguments too and a layer imports only itself and those below.

Errors found later, when the arguments are combined, raise ``UsageError``; ``ssp.cli.main`` turns every exception
whose class has ``exit_status = exit_codes.BAD_INPUT`` (2) into that status and one line.
"""

from __future__ import annotations

import argparse
import difflib
import math
from pathlib import Path
from typing import Callable, Iterable, Sequence

from fivebar.plant import exit_codes


class BadValue(argparse.ArgumentTypeError, ValueError):
    """A value an argument does not accept (argparse adds 'argument --NAME: ')."""

    exit_status = exit_codes.BAD_INPUT


class UnknownName(BadValue, KeyError):
    """A name that is not known (KeyError for the callers that look names up)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class UsageError(ValueError):
    """Arguments that are each valid but not together; exits with status 2."""

    exit_status = exit_codes.BAD_INPUT


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (no usage block) and status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        msg = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: {msg} (see {self.prog} --help)\n")


def _got(text: object) -> str:
    return f"got {str(text)!r}"


def closest(name: str, known: Iterable[str], n: int = 3) -> str:
    """'; did you mean a, b?' for the known names closest to name, else ''."""
    close = difflib.get_close_matches(name, list(known), n=n, cutoff=0.6)
    return f"; did you mean {', '.join(close)}?" if close else ""


# --- numbers ---------------------------------------------------------------------------------------------------
def _bounds(lo, hi, lo_open=False, hi_open=False) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts)


def integer(lo: int | None = None, hi: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    """An integer in [lo, hi]."""
    allowed = f"{what} {_bounds(lo, hi)}".strip()

    def parse(text: str) -> int:
        try:
            value = int(str(text).strip(), 10)
        except ValueError:
            raise BadValue(f"{_got(text)}, expected {allowed}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise BadValue(f"{_got(text)}, expected {allowed}")
        return value

    parse.__name__ = what
    return parse


def real(lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
         what: str = "a number", unit: str = "") -> Callable[[str], float]:
    """A finite number in the interval [lo, hi] (each end open on request)."""
    allowed = f"{what} {_bounds(lo, hi, lo_open, hi_open)}".strip() + (f" {unit}" if unit else "")

    def parse(text: str) -> float:
        try:
            value = float(str(text).strip())
        except ValueError:
            raise BadValue(f"{_got(text)}, expected {allowed}") from None
        if not math.isfinite(value):
            raise BadValue(f"{_got(text)}, expected a finite {allowed.removeprefix('a ')}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise BadValue(f"{_got(text)}, expected {allowed}")
        if hi is not None and (value > hi or (hi_open and value == hi)):
            raise BadValue(f"{_got(text)}, expected {allowed}")
        return value

    parse.__name__ = what
    return parse


COUNT = integer(1, what="a count")  # runs, repetitions
SEED = integer(0, 2**63 - 1, what="a seed")  # numpy's SeedSequence takes non-negative integers
WORKERS = integer(1, 1024, what="a number of workers")  # processes, jobs
TIME = real(0.0, lo_open=True, what="a time", unit="s")  # durations, stop times, steps


# --- files -----------------------------------------------------------------------------------------------------
def _suffix_text(suffixes: Sequence[str]) -> str:
    return "/".join(suffixes)


ZIP_SUFFIXES = (".fmu", ".ssp")  # archives: checked to be zip files


def input_file(*suffixes: str, what: str = "file") -> Callable[[str], Path]:
    """An existing file (with one of the suffixes, when given; an .fmu or .ssp must be a zip archive)."""
    def parse(text: str) -> Path:
        path = Path(text)
        if suffixes and path.suffix.lower() not in suffixes:
            raise BadValue(f"{_got(text)}, expected a {_suffix_text(suffixes)} {what}")
        if path.is_dir():
            raise BadValue(f"{_got(text)}: is a directory, expected a {what}")
        if not path.is_file():
            raise BadValue(f"{_got(text)}: no such file, expected an existing {what}")
        if path.suffix.lower() in ZIP_SUFFIXES:
            import zipfile
            if not zipfile.is_zipfile(path):
                raise BadValue(f"{_got(text)}: not a zip archive, so not an {path.suffix.lower()[1:].upper()} file")
        return path

    parse.__name__ = what
    return parse


def _writable_parent(text: str, path: Path) -> None:
    for parent in path.resolve().parents:
        if parent.exists():
            if not parent.is_dir():
                raise BadValue(f"{_got(text)}: {parent} is a file, not a directory")
            return


def output_file(*suffixes: str, what: str = "output file") -> Callable[[str], Path]:
    """A file that can be written: not a directory, no ancestor that is a file (suffix checked when given)."""
    def parse(text: str) -> Path:
        path = Path(text)
        if not str(text).strip():
            raise BadValue(f"{_got(text)}, expected a file name")
        if suffixes and path.suffix.lower() not in suffixes:
            raise BadValue(f"{_got(text)}, expected a {_suffix_text(suffixes)} {what}")
        if path.is_dir():
            raise BadValue(f"{_got(text)}: is a directory, expected a {what}")
        _writable_parent(text, path)
        return path

    parse.__name__ = what
    return parse


def output_dir(text: str) -> Path:
    """A directory that exists or can be created."""
    path = Path(text)
    if not str(text).strip():
        raise BadValue(f"{_got(text)}, expected a directory")
    if path.exists() and not path.is_dir():
        raise BadValue(f"{_got(text)}: is a file, expected a directory")
    _writable_parent(text, path)
    return path


def output_stem(text: str) -> str:
    """An output stem (STEM.csv, STEM.npz are written): its directory must be creatable."""
    path = Path(text)
    if not str(text).strip() or path.is_dir():
        raise BadValue(f"{_got(text)}, expected a file stem (not a directory)")
    _writable_parent(text, path)
    return str(text)


def trajectory(text: str) -> Path:
    """A trajectory CSV with its .json sidecar (what `fivebar plan` writes)."""
    path = input_file(".csv", what="trajectory CSV")(text)
    if not path.with_suffix(".json").is_file():
        raise BadValue(f"{_got(text)}: its sidecar {path.with_suffix('.json').name} is missing "
                       "(write both with `fivebar plan`)")
    return path


TRAJECTORY = trajectory


def param_set(text: str) -> str:
    """A parameter-set name (plant/data/NAME.toml) or a TOML file, loaded and validated now."""
    from fivebar.plant import params
    try:
        params.load(text)
    except params.ParameterError as exc:
        raise BadValue(f"{_got(text)}: {' '.join(str(exc).split())}") from None
    return text


PARAM_SET = param_set


def add_robot_arguments(p: argparse.ArgumentParser, trajectory: bool = True) -> None:
    """--params NAME|TOML and --allow-other-robot (and --trajectory): the one way every command names its robot
    and trajectory; ssp.scenario.for_robot resolves them (default: the trajectory's own robot, else the shipped
    dextar_like, with its shipped crossing)."""
    p.add_argument("--params", type=PARAM_SET, default=None, metavar="NAME|TOML",
                   help="the robot: a parameter-set name or a TOML file (default: the set the trajectory was "
                        "planned for, else dextar_like)")
    p.add_argument("--allow-other-robot", action="store_true",
                   help="run the trajectory on a robot whose model values differ from those it was planned for "
                        "(a mismatch study; refused otherwise)")
    if trajectory:
        p.add_argument("--trajectory", type=TRAJECTORY, default=None,
                       help="trajectory CSV with its .json sidecar (default: the robot's shipped crossing, else "
                            "controller/data/default_crossing.csv)")


def address(text: str) -> str:
    """A network address [SCHEME://]HOST:PORT (e.g. a dask scheduler's tcp://127.0.0.1:8786)."""
    rest = str(text)
    scheme, sep, tail = rest.partition("://")
    if sep:
        if scheme not in ("tcp", "tls", "inproc", "ucx", "ws", "wss"):
            raise BadValue(f"{_got(text)}: unknown scheme {scheme!r}, expected tcp://HOST:PORT")
        rest = tail
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise BadValue(f"{_got(text)}, expected [tcp://]HOST:PORT with a port in 1..65535")
    return str(text)


# --- names -----------------------------------------------------------------------------------------------------
def one_of(choices: Iterable[str], what: str = "name") -> Callable[[str], str]:
    """One of the choices, the closest suggested."""
    choices = tuple(choices)

    def parse(text: str) -> str:
        if text not in choices:
            raise UnknownName(f"{_got(text)}, expected one of {', '.join(choices)}{closest(text, choices)}")
        return text

    parse.__name__ = what
    return parse


def names(choices: Iterable[str], what: str = "names", special: Iterable[str] = ()) -> Callable[[str], tuple]:
    """A comma list of the choices (or one of the special words, returned as a 1-tuple)."""
    choices, special = tuple(choices), tuple(special)

    def parse(text: str) -> tuple[str, ...]:
        if text in special:
            return (text,)
        items = tuple(t.strip() for t in str(text).split(","))
        for t in items:
            if t not in choices:
                extra = f" (or {', '.join(special)})" if special else ""
                raise UnknownName(f"{_got(text)}: unknown {t!r}, expected a comma list of {', '.join(choices)}"
                                  f"{extra}{closest(t, choices)}")
        return items

    parse.__name__ = what
    return parse


def parse_working_modes(text: str) -> tuple[int, int]:
    """'+1,-1' -> (1, -1)."""
    try:
        parts = tuple(int(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        parts = ()
    if len(parts) != 2 or any(v not in (1, -1) for v in parts):
        raise BadValue(f"working modes '{text}' must be two of +1/-1, e.g. +1,-1")
    return parts  # type: ignore[return-value]


__all__ = ["BadValue", "UnknownName", "UsageError", "Parser", "closest", "integer", "real", "COUNT", "SEED",
           "WORKERS", "TIME", "input_file", "output_file", "output_dir", "output_stem", "TRAJECTORY",
           "PARAM_SET", "add_robot_arguments", "address", "one_of", "names", "parse_working_modes"]
