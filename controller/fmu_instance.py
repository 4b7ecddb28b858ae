"""One FMU instance through FMPy: the project's only wrapper of FMU2Slave and FMU3Slave.

Every importer of an FMU (the FMPy master, the study, the gateway's FMU backends, the benches) goes through
``FmuInstance``: the FMU unpacked into a folder that belongs to the instance (``unpack``; the C engine loads the
binary it finds there too), instantiated with a log of its own (``controller.fmu_log``), variables set and read by
name with the setter of their type, every failed call raised in the FMU's own words, freed (and its folder
removed) by ``close()`` or the ``with`` block::

    with FmuInstance("build/fmu/FiveBarPlant.fmu", "plant") as plant:
        plant.set({"ee.m": 0.05})
        plant.initialize(start=0.0)
        plant.fmu.doStep(0.0, 1e-3)         # FMPy's slave, for the raw calls a hot loop makes itself
        plant.get("x")

A wrong name is an UnknownVariable that suggests the closest ones; a value of the wrong type or one the FMU
refuses is a ValueRefused whose ``reason`` is the FMU's own message ("ee.m = -1 must be >= 0").
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from fivebar.controller import tempdirs
from fivebar.controller.fmu_log import FmuLog
from fivebar.plant import exit_codes


class FmuError(RuntimeError):
    """An FMU call failed; the message carries the FMU's own log line."""


class UnsupportedFmu(FmuError):
    """An FMU of a kind the caller cannot run (FMI version, no co-simulation, no binary for this platform)."""

    exit_status = exit_codes.BAD_INPUT


class ValueRefused(FmuError):
    """A value set by name that is not of the variable's type or that the FMU refused; ``reason`` says which, in
    the FMU's own words when it was the FMU."""

    exit_status = exit_codes.BAD_INPUT

    def __init__(self, component: str, name: str, value: object, reason: str, by_fmu: bool = True):
        super().__init__(f"{component}.{name}={value}: the FMU refused it: {reason}")
        self.component, self.name, self.value, self.reason = component, name, value, reason
        self.by_fmu = by_fmu  # False: the value did not convert to the variable's type, the FMU never saw it


class InitializationRefused(FmuError):
    """An FMU refused its parameters at enterInitializationMode or exitInitializationMode (a value each setter
    accepted but the set does not: the FMU's own message names it)."""

    exit_status = exit_codes.BAD_INPUT

    def __init__(self, component: str, call: str, reason: str):
        super().__init__(f"{component}: {call} failed: {reason}")
        self.component, self.call, self.reason = component, call, reason


class UnknownVariable(FmuError, KeyError):
    """A variable name the FMU does not have; the message suggests the closest names."""

    exit_status = exit_codes.BAD_INPUT

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


# Python type each FMI variable type converts through before its setter (FMI 2 names; FMI 3's in _FMI3_TYPES).
_CONVERT = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": bool, "String": str}
_FMI3_TYPES = {"Float64": "Real", "Float32": "Real", "Int32": "Integer", "Int64": "Integer", "Int16": "Integer",
               "Int8": "Integer", "UInt32": "Integer", "UInt64": "Integer", "UInt16": "Integer", "UInt8": "Integer"}


def fmi2_type(v) -> str:
    """The FMI 2 type name (Real, Integer, Enumeration, Boolean, String) of a variable of either FMI version."""
    return _FMI3_TYPES.get(v.type, v.type)


class Unpacked:
    """An FMU's archive unpacked into a folder ``fivebar-<kind>-*`` that is removed with this object (``close``, its
    collection or the end of the process): its model description, variables by name, this platform's binary and
    resources folder as FMPy passes it.

    ``minimal``: only what running it needs (the description, this platform's binary, resources/), on a RAM disk
    when there is one: for an engine that makes many, unzipping the sources and the other platforms' binaries
    would cost more than the run."""

    def __init__(self, fmu: str | Path, kind: str = "fmu", minimal: bool = False) -> None:
        from fmpy import platform, platform_tuple, read_model_description, sharedLibraryExtension

        self.fmu_path = Path(fmu)
        if not self.fmu_path.is_file():
            raise FileNotFoundError(f"FMU {self.fmu_path} not found (run `fivebar build`)")
        self.dir = tempdirs.owned_dir(self, kind, ram=minimal)
        try:
            with zipfile.ZipFile(self.fmu_path) as zf:
                names = [n for n in zf.namelist() if not minimal or n == "modelDescription.xml"
                         or n.startswith((f"binaries/{platform}/", f"binaries/{platform_tuple}/", "resources/"))]
                zf.extractall(self.dir, names)
            self.md = read_model_description(str(self.dir / "modelDescription.xml"), validate=False)
        except Exception:
            self.close()
            raise
        self.variables = {v.name: v for v in self.md.modelVariables}
        cs = self.md.coSimulation
        self.platform = platform_tuple if self.md.fmiVersion.startswith("3") else platform  # FMI 3: x86_64-linux
        self.binary = (self.dir / "binaries" / self.platform / (cs.modelIdentifier + sharedLibraryExtension)
                       if cs is not None else None)
        (self.dir / "resources").mkdir(exist_ok=True)
        self.resources = (self.dir / "resources").as_uri()  # the resourceLocation FMPy's FMU2Slave passes

    def require_cs(self, versions: Iterable[str], who: str) -> None:
        """UnsupportedFmu unless the FMU is co-simulation in one of ``versions`` and has this platform's binary."""
        versions = tuple(versions)
        if self.md.fmiVersion not in versions or self.md.coSimulation is None:
            raise UnsupportedFmu(f"{self.fmu_path}: FMI {self.md.fmiVersion}"
                                 f"{'' if self.md.coSimulation else ' without co-simulation'}; {who} runs "
                                 f"FMI {' or '.join(versions)} co-simulation FMUs")
        if not self.binary.is_file():
            raise FmuError(f"{self.fmu_path} has no binary for {self.platform}")

    def close(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


class FmuInstance:
    """One co-simulation instance of an FMU (FMI 2, or FMI 3 with ``versions=("3.0",)``): variables by name, the
    FMU's messages in ``log``, ``fmu`` the FMPy slave for raw calls. Its unpacked folder goes with it unless
    ``unpacked`` (shared by several instances, e.g. a study's per-process cache) is given."""

    def __init__(self, fmu: str | Path, name: str, *, debug: bool | None = None, kind: str = "fmu",
                 unpacked: Unpacked | None = None, versions: Iterable[str] = ("2.0",),
                 c_logger: tuple[int, int] | None = None, instantiate: bool = True,
                 runner: str = "the FMPy master") -> None:
        self.name, self.debug = name, debug
        self.fmu_path = Path(fmu)
        if not self.fmu_path.is_file():
            raise FileNotFoundError(f"{name}: FMU {self.fmu_path} not found (run `fivebar build`)")
        self._own = unpacked is None
        self.unpacked = unpacked or Unpacked(self.fmu_path, kind)
        self.md, self.variables = self.unpacked.md, self.unpacked.variables
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.fmu = None
        self.log = FmuLog(name, debug=debug)
        # (fmi2CallbackLogger address, its environment): a logger in C instead of the log's Python one (the
        # gateway's real-time ring, which hands its messages on to ``log``)
        self.c_logger = c_logger
        try:
            self.unpacked.require_cs(versions, runner)
            if instantiate:
                self.instantiate()
        except Exception:
            self.close()
            raise

    @property
    def unzipdir(self) -> str:
        return str(self.unpacked.dir)

    # --- life cycle ------------------------------------------------------------------------------------
    def instantiate(self) -> None:
        """A fresh FMPy slave and log (freeing the previous instance first), logging only warnings and errors
        unless debug (``FmuLog.filter_categories``)."""
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        if self.fmu is not None:
            self.free()
        slave = (FMU3Slave if self.fmi3 else FMU2Slave)(
            guid=self.md.guid, unzipDirectory=self.unzipdir,
            modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        self.log = FmuLog(self.name, debug=self.debug)
        try:
            if self.fmi3:
                slave.instantiate(loggingOn=True, logMessage=self.log.fmi3_logger())
            else:
                callbacks = self.log.fmi2_callbacks()
                if self.c_logger is not None:
                    import ctypes

                    from fmpy.fmi2 import fmi2CallbackLoggerTYPE
                    callbacks.logger = ctypes.cast(self.c_logger[0], fmi2CallbackLoggerTYPE)
                    callbacks.componentEnvironment = self.c_logger[1]
                slave.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception as exc:
            raise FmuError(f"{self.name}: {'fmi3' if self.fmi3 else 'fmi2'}Instantiate failed: "
                           f"{self.log.reason()}") from exc
        self.fmu = slave
        self.log.filter_categories(slave, self.md)

    def call(self, what: str, fn: Callable, *args, error: Callable[[str], Exception] = FmuError, **kwargs):
        """fn(*args, **kwargs); a failure raised as ``error`` with the FMU's own last word."""
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            raise error(f"{self.name}: {what} failed: {self.log.reason()}") from exc

    def initialize(self, start: float = 0.0, stop: float | None = None,
                   parameters: Mapping[str, object] | None = None) -> None:
        """setupExperiment, the parameters, enter and exit initialization mode; a refusal there is an
        InitializationRefused in the FMU's words."""
        if not self.fmi3:
            self.call("setupExperiment", self.fmu.setupExperiment, None, start, stop)
        if parameters:
            self.set(parameters)
        enter = ((lambda: self.fmu.enterInitializationMode(startTime=start, stopTime=stop)) if self.fmi3
                 else self.fmu.enterInitializationMode)
        for what, fn in (("enterInitializationMode", enter),
                         ("exitInitializationMode", self.fmu.exitInitializationMode)):
            try:
                fn()
            except Exception as exc:
                raise InitializationRefused(self.name, what, self.log.reason()) from exc

    def reset(self) -> None:
        self.call("reset", self.fmu.reset)
        self.log.clear()

    def terminate(self) -> None:
        self.call("terminate", self.fmu.terminate)

    def free(self) -> None:
        """Terminate (an instance in the error state may refuse it: freed anyway) and free the instance."""
        fmu, self.fmu = self.fmu, None
        if fmu is None:
            return
        try:
            fmu.terminate()
        except Exception:
            pass
        try:
            fmu.freeInstance()
        except Exception:
            pass

    def close(self) -> None:
        """Free the instance and remove its unpacked folder (unless it was shared)."""
        try:
            self.free()
        finally:
            if self._own:
                self.unpacked.close()

    def __enter__(self) -> "FmuInstance":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- variables by name -----------------------------------------------------------------------------
    def variable(self, name: str):
        """The model variable called ``name``; UnknownVariable names the closest ones."""
        v = self.variables.get(name)
        if v is None:
            from fivebar.plant.cli_args import closest
            raise UnknownVariable(f"{self.name} ({self.fmu_path.name}) has no variable '{name}'"
                                  f"{closest(name, self.variables)}")
        return v

    def vr(self, name: str) -> int:
        return self.variable(name).valueReference

    def _accessors(self, v) -> tuple[Callable, Callable]:
        f = self.fmu
        if self.fmi3:  # FMI 3 has one setter per type name (setFloat64, setInt32, ...); enumerations are Int64
            t = "Int64" if v.type == "Enumeration" else v.type
            return getattr(f, f"set{t}"), getattr(f, f"get{t}")
        table = {"Real": (f.setReal, f.getReal), "Integer": (f.setInteger, f.getInteger),
                 "Enumeration": (f.setInteger, f.getInteger), "Boolean": (f.setBoolean, f.getBoolean)}
        return table.get(v.type, (f.setString, f.getString))  # fmpy encodes strings to UTF-8

    def set(self, values: Mapping[str, object]) -> None:
        """Set variables by name, each with the setter of its type: an unknown name is an UnknownVariable, a value
        of the wrong type or one the FMU refuses a ValueRefused (the FMU's message as its reason)."""
        for name, value in values.items():
            v = self.variable(name)
            setter, _ = self._accessors(v)
            try:
                converted = _CONVERT.get(fmi2_type(v), str)(value)
            except (TypeError, ValueError):
                raise ValueRefused(self.name, name, value, f"not a {v.type} value", by_fmu=False) from None
            try:
                setter([v.valueReference], [converted])
            except Exception as exc:
                raise ValueRefused(self.name, name, value, self.log.reason()) from exc

    def get(self, name: str) -> Any:
        """The value of variable ``name``."""
        v = self.variable(name)
        return self.call(f"get {name}", self._accessors(v)[1], [v.valueReference])[0]

    def get_many(self, names: Iterable[str]) -> dict[str, Any]:
        """{name: value}, one FMI call per variable type."""
        by: dict[Callable, list] = {}
        for n in names:
            by.setdefault(self._accessors(self.variable(n))[1], []).append(n)
        out: dict[str, Any] = {}
        for getter, ns in by.items():
            vals = self.call(f"get {', '.join(ns)}", getter, [self.variables[n].valueReference for n in ns])
            out.update(zip(ns, vals))
        return out


__all__ = ["FmuInstance", "Unpacked", "FmuError", "UnsupportedFmu", "ValueRefused", "InitializationRefused",
           "UnknownVariable", "fmi2_type"]
