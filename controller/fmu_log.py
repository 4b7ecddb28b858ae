"""FMU log collection: every importer of our FMUs (the co-simulation master, the campaign workers through it, the
gateway's FMU wrapper, a ctypes engine) keeps each instance's error and warning messages, so a failed call can
be reported in the FMU's own words ("ee.m = -1 must be >= 0") whatever the debug-logging setting.

Use::

    log = FmuLog("plant")
    fmu.instantiate(callbacks=log.fmi2_callbacks(), loggingOn=True)   # FMI 2 (fmpy FMU2Slave)
    fmu.instantiate(loggingOn=True, logMessage=log.fmi3_logger())     # FMI 3 (fmpy FMU3Slave)
    log.filter_categories(fmu, md)       # only warning/error categories unless debug: the run is not slowed
    ...
    raise SomeError(f"plant: setReal failed: {log.reason()}")

``fivebar --debug`` calls ``set_debug(True, echo)`` once: every log created afterwards without an explicit
``debug`` (the master's components, the C engine, the gateway's FMU wrapper) enables every category the FMU
declares and echoes each message as one line ``[instance] Status category: message``.

An engine that calls ``fmi2Instantiate`` itself passes ``log.fmi2_callbacks()`` (a ``fmi2CallbackFunctions``) or
wraps ``log.record(status, category, message)`` in its own callback type.

Each log has its own Python callback. fmpy's ``addLoggerProxy`` (which formats printf-style messages in C) is not
used: it keeps one global callback, so with two instances every message went to the last one instantiated (the
plant's "ee.m = -1 must be >= 0" was filed under the controller). Our FMUs format their messages themselves
(fmu_src/fmi/fmi2.c emit2); an FMU that passes printf conversions shows them unformatted.
"""

from __future__ import annotations

from collections import deque
from typing import Callable

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
WARNING = 1  # fmi2Warning = fmi3Warning; everything >= this is kept whatever the debug setting
# Log categories (as the FMU declares them) that carry warnings and errors: the standard names of the FMI 3
# specification and the Reference FMUs, which our FMUs use in FMI 2 as well.
PROBLEM_CATEGORIES = ("logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal")

# The process's debug setting (``set_debug``): the default of every log that is not told otherwise.
_DEBUG: dict[str, object] = {"on": False, "echo": None}


def set_debug(on: bool, echo: Callable[[str], None] | None = None) -> None:
    """Switch the default of the logs created from now on: every category and every message (echoed with
    ``echo``, e.g. a print to stderr) when on; warnings and errors only when off."""
    _DEBUG["on"], _DEBUG["echo"] = bool(on), (echo if on else None)


def debug_setting(debug: bool | None = None) -> tuple[bool, Callable[[str], None] | None]:
    """(debug, echo) for a log or engine: the explicit ``debug`` when given (no echo), else the process's."""
    if debug is None:
        return bool(_DEBUG["on"]), _DEBUG["echo"]  # type: ignore[return-value]
    return bool(debug), None


class FmuLog:
    """The messages of one FMU instance: warnings and errors always (the last ``maxlen``), the rest in debug."""

    def __init__(self, name: str = "", debug: bool | None = None, maxlen: int = 100,
                 echo: Callable[[str], None] | None = None) -> None:
        self.name = name
        self.debug, default_echo = debug_setting(debug)  # None: the process's setting (``set_debug``)
        self.echo = echo or default_echo  # called with each kept message as one line (e.g. print in --debug)
        self.messages: deque[tuple[str, str, str]] = deque(maxlen=maxlen)  # (status, category, message)
        self._keep = []  # ctypes callback objects: alive as long as the log

    # --- collection ------------------------------------------------------------------------------------
    def record(self, status: int, category: str, message: str) -> None:
        if status < WARNING and not self.debug:
            return
        st = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        self.messages.append((st, category, message))
        if self.echo is not None:
            self.echo(f"[{self.name}] {st} {category}: {message}")

    def errors(self) -> list[str]:
        """The kept warning/error/discard/fatal messages, oldest first."""
        return [m for s, _, m in self.messages if s != "OK"]

    def last(self) -> str | None:
        errs = self.errors()
        return errs[-1] if errs else None

    def reason(self) -> str:
        """The FMU's own last word on what went wrong, for an error message."""
        return self.last() or "(the FMU logged nothing)"

    def clear(self) -> None:
        self.messages.clear()

    # --- callbacks -------------------------------------------------------------------------------------
    def fmi2_callbacks(self):
        """``fmi2CallbackFunctions`` with this log as the logger and calloc/free as the memory functions."""
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE, calloc, free)

        def logger(_env, _instance, status, category, message):
            try:
                self.record(int(status), _text(category), _text(message))
            except Exception:  # pragma: no cover - never raise into the FMU
                pass

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._keep.append((logger, cb))
        return cb

    def fmi3_logger(self) -> Callable:
        """A ``logMessage`` callback for fmpy's ``FMU3Slave.instantiate``."""
        def log_message(_env, status, category, message):
            try:
                self.record(int(status), _text(category), _text(message))
            except Exception:  # pragma: no cover
                pass
        self._keep.append(log_message)
        return log_message

    def filter_categories(self, fmu, md=None) -> None:
        """Enable only the warning/error categories the FMU declares (every category it declares in debug), so
        the normal run does not pay for a message per call. An FMU that declares none of them keeps its own
        default (in debug: all, nCategories = 0)."""
        declared = [c.name for c in (getattr(md, "logCategories", None) or [])]
        if self.debug:
            fmu.setDebugLogging(True, declared)
            return
        wanted = [c for c in declared if c in PROBLEM_CATEGORIES]
        if wanted:
            fmu.setDebugLogging(True, wanted)


def _text(b) -> str:
    if b is None:
        return ""
    return b.decode(errors="replace") if isinstance(b, bytes) else str(b)


__all__ = ["FmuLog", "STATUS", "PROBLEM_CATEGORIES", "set_debug", "debug_setting"]
