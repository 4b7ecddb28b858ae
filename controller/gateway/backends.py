"""What sits behind the bus: the controller the gateway steps (``ControllerAdapter``) and the plant the simulated
drives move (``PlantBackend``), each chosen by name.

Controllers: ``fmu`` (FiveBarController.fmu through controller.fmu_instance), ``python`` (the Python reference,
``controller.python_controller.PythonController``, same variable names). Plants: ``fmu`` (FiveBarPlant.fmu),
``python`` (``plant.simulation.Plant``, the plant FMU's behaviour in Python).
Both FMU adapters speak the names of design section 6 only, so any FMU with that interface plugs in.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, Mapping

from fivebar.controller import locations
from fivebar.controller.fmu_instance import FmuError, FmuInstance, ValueRefused
from fivebar.plant import exit_codes

DEFAULT_PLANT_FMU = locations.artifacts_dir() / "fmu" / "FiveBarPlant.fmu"
DEFAULT_CONTROLLER_FMU = locations.artifacts_dir() / "fmu" / "FiveBarController.fmu"


class BackendError(RuntimeError):
    """A backend that cannot be built or stepped; the message names it."""


class BackendRefused(BackendError):
    """A backend its configuration cannot build: an unknown backend name or variable, or a parameter value the
    FMU refused (when set, or at initialization); the message names the key and the value. Bad input: `fivebar
    hil` exits 2."""

    exit_status = exit_codes.BAD_INPUT


# --- FMI 2.0 co-simulation through the project's FMU wrapper ------------------------------------------------
class _Fmu2(FmuInstance):
    """The wrapper (controller.fmu_instance) with the configuration's parameters set before initialization at
    t0, its errors as BackendError / BackendRefused naming the configuration key (``<instance>.params``)."""

    def __init__(self, path: str | Path, instance: str, start: Mapping[str, Any], t0: float = 0.0) -> None:
        path = Path(path)
        if not path.is_file():
            raise BackendError(f"{instance}: FMU {path} not found (build it with `fivebar build`)")
        self.instance, self.start = instance, dict(start)
        # the unpacked folder goes with this object even when instantiate raises
        super().__init__(path, instance, instantiate=False, runner="the gateway")
        self.vars = self.variables
        self.can_get_and_set_state = bool(self.md.coSimulation.canGetAndSetFMUstate)
        try:
            self.instantiate(t0)
        except Exception:
            self.close()
            raise

    def instantiate(self, t0: float = 0.0) -> None:  # type: ignore[override]
        """A fresh instance from the unpacked FMU, parameters set, initialized at t0 (also after an error)."""
        try:
            super().instantiate()
        except FmuError as exc:
            raise BackendError(str(exc)) from exc
        for name, value in self.start.items():  # parameters are "fixed": set them before initialization
            self.set_param(name, value)
        self.call("fmi2SetupExperiment", self.fmu.setupExperiment, startTime=t0)
        for what, fn in (("fmi2EnterInitializationMode", self.fmu.enterInitializationMode),
                         ("fmi2ExitInitializationMode", self.fmu.exitInitializationMode)):
            try:
                fn()
            except Exception as exc:  # the FMU refused its parameters as a set: its message names the value
                raise BackendRefused(f"{self.instance}.params refused by the FMU at {what}: "
                                     f"{self.log.reason()}") from exc

    def call(self, what: str, fn, *args, error: type[BackendError] = BackendError, **kwargs):
        """fn(*args), an FMI error raised as ``error`` in the FMU's own words."""
        return super().call(what, fn, *args, error=error, **kwargs)

    def vr(self, name: str) -> int:
        try:
            return self.vars[name].valueReference
        except KeyError:
            raise BackendError(f"{self.md.modelName}: no variable {name}") from None

    def set_param(self, name: str, value: Any) -> None:
        """A parameter of the configuration (``<instance>.params``): an unknown name, a value of the wrong type
        or one the FMU refuses is a BackendRefused naming it."""
        if name not in self.vars:
            from fivebar.plant.cli_args import closest
            raise BackendRefused(f"{self.instance}.params: {self.md.modelName} has no variable {name!r}"
                                 f"{closest(name, self.vars)}")
        where = f"{self.instance}.params: {name} = {value!r}"
        try:
            self.set({name: value})
        except ValueRefused as exc:
            if not exc.by_fmu:
                raise BackendRefused(f"{where} is not a {self.vars[name].type} value") from None
            raise BackendRefused(f"{where} refused by the FMU: {exc.reason}") from exc

    def get_reals(self, names: tuple[str, ...]) -> list[float]:
        reals = [n for n in names if self.vars[n].type == "Real"]
        vals = dict(zip(reals, self.fmu.getReal([self.vr(n) for n in reals]))) if reals else {}
        for n in names:
            if n not in vals:
                vals[n] = float(self.fmu.getInteger([self.vr(n)])[0])
        return [vals[n] for n in names]


# --- controllers -------------------------------------------------------------------------------------------
class ControllerAdapter(ABC):
    """The controller as the gateway sees it: measurements in, one step, torques and status out."""

    @abstractmethod
    def set_measurements(self, q11: float, q21: float, dq11: float, dq21: float, age1: float = 0.0,
                         age2: float = 0.0) -> None:
        """The joint readings and each one's age [s] at the step's time (q11_meas_age, q21_meas_age)."""

    @abstractmethod
    def do_step(self, t: float, H: float) -> int:
        """One step; returns the controller's status (0 ok). Raises on an FMI error."""

    @abstractmethod
    def torques(self) -> tuple[float, float]: ...

    def outputs(self) -> dict[str, float]:
        return {}

    @abstractmethod
    def restart(self, t: float) -> None:
        """A fresh controller that starts at time t (after a fault reset: estimator and latches cleared)."""

    def close(self) -> None:
        pass

    # the step before held cycles is redone over the time its torque was really held, from the state saved
    # before it (loop.py, gw_cycle.c controller_step): a controller that cannot save its state is refused in real
    # time (the Python reference has none: a deep copy of it took 200 us here, longer than its step)
    can_save_state = False

    def save_state(self) -> None:
        """Save the state (one slot, overwritten by the next save)."""
        raise NotImplementedError(f"{type(self).__name__} cannot save its state")

    def restore_state(self) -> None:
        """Back to the state of the last save_state."""
        raise NotImplementedError(f"{type(self).__name__} cannot restore its state")


class FmuController(ControllerAdapter):
    OUT = ("tau1", "tau2", "status", "x_est", "y_est", "kappa_est")

    def __init__(self, path: str | Path = DEFAULT_CONTROLLER_FMU, params: Mapping[str, Any] | None = None) -> None:
        self._state = None
        self.f = _Fmu2(path, "controller", params or {})
        # the joints and, in an FMU that has them (issue 23), each reading's age at the step's time
        self._in = [self.f.vr(n) for n in ("q11_meas", "q21_meas", "dq11_meas", "dq21_meas", "q11_meas_age",
                                           "q21_meas_age") if n in self.f.vars or not n.endswith("_age")]
        self._out: dict[str, float] = {}

    def set_measurements(self, q11: float, q21: float, dq11: float, dq21: float, age1: float = 0.0,
                         age2: float = 0.0) -> None:
        self.f.call("fmi2SetReal", self.f.fmu.setReal, self._in, [q11, q21, dq11, dq21, age1, age2][:len(self._in)])

    def do_step(self, t: float, H: float) -> int:
        self.f.call(f"fmi2DoStep at t={t:g}", self.f.fmu.doStep, currentCommunicationPoint=t,
                    communicationStepSize=H)
        self._out = dict(zip(self.OUT, self.f.get_reals(self.OUT)))
        return int(self._out["status"])

    def torques(self) -> tuple[float, float]:
        return self._out["tau1"], self._out["tau2"]

    def outputs(self) -> dict[str, float]:
        return dict(self._out)

    def restart(self, t: float) -> None:
        self._drop_state()
        self.f.instantiate(t)
        self._out = {}

    @property
    def can_save_state(self) -> bool:
        return self.f.can_get_and_set_state

    def save_state(self) -> None:
        self._drop_state()
        self._state = self.f.call("fmi2GetFMUstate", self.f.fmu.getFMUstate)

    def restore_state(self) -> None:
        self.f.call("fmi2SetFMUstate", self.f.fmu.setFMUstate, self._state)

    def _drop_state(self) -> None:
        state, self._state = getattr(self, "_state", None), None
        if state is not None:
            try:
                self.f.fmu.freeFMUstate(state)
            except Exception:  # an instance in the error state: it goes with the instance
                pass

    def close(self) -> None:
        self._drop_state()
        self.f.close()


class PythonReferenceController(ControllerAdapter):
    def __init__(self, params: Mapping[str, Any] | None = None) -> None:
        self.params = dict(params or {})
        self.restart(0.0)

    def restart(self, t: float) -> None:
        from fivebar.controller.python_controller import PythonController

        self.c = PythonController(dict(self.params))
        self.c.initialize()
        self._out: dict[str, float] = {}

    def set_measurements(self, q11: float, q21: float, dq11: float, dq21: float, age1: float = 0.0,
                         age2: float = 0.0) -> None:
        self.c.set_inputs(q11_meas=q11, q21_meas=q21, dq11_meas=dq11, dq21_meas=dq21, q11_meas_age=age1,
                          q21_meas_age=age2)

    def do_step(self, t: float, H: float) -> int:
        status = self.c.do_step(t, H)
        self._out = self.c.outputs()
        return int(status)

    def torques(self) -> tuple[float, float]:
        return self._out["tau1"], self._out["tau2"]

    def outputs(self) -> dict[str, float]:
        return dict(self._out)


# --- plants ------------------------------------------------------------------------------------------------
class PlantBackend(ABC):
    """The robot the simulated drives move: torques in, one step, encoder readings and the truth out."""

    @abstractmethod
    def set_torques(self, tau1: float, tau2: float) -> None: ...

    @abstractmethod
    def do_step(self, t: float, H: float) -> None: ...

    @abstractmethod
    def joints(self) -> tuple[float, float, float, float]:
        """(q11, q21, dq11, dq21): angles as the encoders read them, velocities."""

    @abstractmethod
    def truth(self) -> dict[str, float]:
        """x, y, kappa, assembly_mode of the true state."""

    def close(self) -> None:
        pass


class FmuPlant(PlantBackend):
    JOINTS = ("q11", "q21", "dq11", "dq21")
    TRUTH = ("x", "y", "kappa", "assembly_mode")

    def __init__(self, path: str | Path = DEFAULT_PLANT_FMU, params: Mapping[str, Any] | None = None) -> None:
        self.f = _Fmu2(path, "plant", params or {})
        self._tau = [self.f.vr("tau1"), self.f.vr("tau2")]
        self._j = [self.f.vr(n) for n in self.JOINTS]

    def set_torques(self, tau1: float, tau2: float) -> None:
        self.f.call("fmi2SetReal", self.f.fmu.setReal, self._tau, [tau1, tau2])

    def do_step(self, t: float, H: float) -> None:
        self.f.call(f"fmi2DoStep at t={t:g}", self.f.fmu.doStep, currentCommunicationPoint=t,
                    communicationStepSize=H)

    def joints(self) -> tuple[float, float, float, float]:
        return tuple(self.f.fmu.getReal(self._j))  # type: ignore[return-value]

    def truth(self) -> dict[str, float]:
        return dict(zip(self.TRUTH, self.f.get_reals(self.TRUTH)))

    def close(self) -> None:
        self.f.close()


class PythonPlant(PlantBackend):
    def __init__(self, params: Mapping[str, Any] | None = None) -> None:
        from fivebar.plant.params import load
        from fivebar.plant.simulation import Plant

        p = dict(params or {})
        pset = load(str(p.pop("parameter_set", "dextar_like")))
        model = pset.model.replace(**{k: v for k, v in p.items() if k in pset.model.to_dict()}) if p else pset.model
        cpr = float(p.get("encoder.counts_per_rev", pset.sensors.get("encoder.counts_per_rev", 0.0)))
        self.p = Plant(model, float(p.get("init.x", 0.0)), float(p.get("init.y", 0.12)),
                       (int(p.get("init.working_mode1", 1)), int(p.get("init.working_mode2", 1))), (0.0, 0.0),
                       float(p.get("solver.h_max", pset.solver.get("solver.h_max", 1e-4))), cpr)
        self._tau = (0.0, 0.0)
        self._y = self.p.outputs()

    def set_torques(self, tau1: float, tau2: float) -> None:
        self._tau = (tau1, tau2)

    def do_step(self, t: float, H: float) -> None:
        self.p.step(self._tau, H)
        self._y = self.p.outputs()

    def joints(self) -> tuple[float, float, float, float]:
        y = self._y
        return y["q11"], y["q21"], y["dq11"], y["dq21"]

    def truth(self) -> dict[str, float]:
        y = self._y
        return {"x": y["x"], "y": y["y"], "kappa": y["kappa"], "assembly_mode": y["assembly_mode"]}


CONTROLLERS = {"fmu": FmuController, "python": PythonReferenceController}
PLANTS = {"fmu": FmuPlant, "python": PythonPlant}


def scenario_defaults(ref_file: str | None = None) -> dict[str, Any]:
    """Start pose and working modes of the plant from the controller's reference (its first sample and its
    sidecar), as the plain co-simulation does: the plant starts at rest where the trajectory starts."""
    from fivebar.controller.python_controller import DEFAULT_REF_FILE
    from fivebar.controller.reference_player import ReferencePlayer

    player = ReferencePlayer(ref_file or DEFAULT_REF_FILE)
    x0, _, _ = player.first()
    wm = tuple(player.meta.get("working_modes", (-1, 1)))
    return {"init.x": float(x0[0]), "init.y": float(x0[1]), "init.working_mode1": int(wm[0]),
            "init.working_mode2": int(wm[1]), "duration": player.duration}


def make_controller(spec: Mapping[str, Any]) -> ControllerAdapter:
    """A controller by name: ``{"backend": "fmu"|"python", "fmu": path, "params": {...}}``."""
    name = spec.get("backend", "fmu")
    if name not in CONTROLLERS:
        raise BackendRefused(f"controller.backend = {name!r} unknown (known: {', '.join(CONTROLLERS)})")
    params = dict(spec.get("params", {}))
    if isinstance(params.get("ctrl.law"), str):  # a law by name (controller.laws.LAW_NAMES) or by number
        from fivebar.controller.laws import law_by_name
        text = params["ctrl.law"]
        try:
            params["ctrl.law"] = law_by_name(int(text) if text.strip().isdigit() else text.strip())
        except ValueError as exc:
            raise BackendRefused(f"controller.params: {exc}") from None
    if name == "fmu":
        return FmuController(spec.get("fmu", DEFAULT_CONTROLLER_FMU), params)
    return PythonReferenceController(params)


def make_plant(spec: Mapping[str, Any]) -> PlantBackend:
    """A plant by name: ``{"backend": "fmu"|"python", "fmu": path, "params": {...}}``; the start pose defaults
    to the controller reference's first sample."""
    name = spec.get("backend", "fmu")
    if name not in PLANTS:
        raise BackendRefused(f"plant.backend = {name!r} unknown (known: {', '.join(PLANTS)})")
    params = dict(spec.get("params", {}))
    if "init.x" not in params:
        d = scenario_defaults(spec.get("ref_file"))
        for k in ("init.x", "init.y", "init.working_mode1", "init.working_mode2"):
            params.setdefault(k, d[k])
    if name == "fmu":
        return FmuPlant(spec.get("fmu", DEFAULT_PLANT_FMU), params)
    return PythonPlant(params)


def finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)
