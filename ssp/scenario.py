"""A closed-loop scenario: a planned trajectory, a parameter set, a law and a pose source, turned into each
component's parameters and into what `controller.metrics` needs to judge the run."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from controller import metrics, pose_sources
from plant import params as parameters
from ssp import system

LAWS = {"paper": 0, "classic": 1, "multimodel": 2}
# pose-source name -> (est.method, est.pose_source): the one vocabulary (controller.pose_sources)
ESTIMATORS = {name: pose_sources.codes(name) for name in pose_sources.NAMES}
SETTLE_TIME = 0.5  # s simulated after the trajectory ends, for the settling check
DEFAULT_TRAJECTORY = Path(__file__).resolve().parent.parent / "controller" / "data" / "default_crossing.csv"
WD_TRAJECTORY = DEFAULT_TRAJECTORY.with_name("default_crossing_wd.csv")
VERTICAL_TRAJECTORY = DEFAULT_TRAJECTORY.with_name("vertical_like_crossing.csv")  # for the vertical_like set


@dataclass(frozen=True)
class Scenario:
    trajectory: Path = DEFAULT_TRAJECTORY
    set_name: str = parameters.DEFAULT_SET
    law: str = "paper"
    estimator: str = "ekf"  # a pose-source name (controller.pose_sources)
    counts_per_rev: int | None = None  # None: the parameter set's encoder
    step: float = 1e-3
    settle: float = SETTLE_TIME
    plant_overrides: dict = field(default_factory=dict)
    controller_overrides: dict = field(default_factory=dict)
    master: str = "gauss-seidel"

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ValueError(f"law '{self.law}' must be one of {', '.join(LAWS)}")
        pose_sources.get(self.estimator)  # a clear error for an unknown name

    def with_(self, **changes) -> "Scenario":
        return replace(self, **changes)

    @property
    def meta(self) -> dict:
        path = Path(self.trajectory).with_suffix(".json")
        if not path.is_file():
            raise FileNotFoundError(f"trajectory sidecar {path} not found")
        return json.loads(path.read_text())

    @property
    def label(self) -> str:
        return f"{self.law}/{self.estimator}"

    @property
    def t_end(self) -> float:
        return float(self.meta["duration"]) + self.settle

    @property
    def plan(self) -> metrics.Plan:
        """What the trajectory promises (modes, crossing times, goal): what controller.metrics judges against."""
        return metrics.Plan.from_meta(self.meta)

    @property
    def goal(self) -> np.ndarray:
        """Where the robot must settle: the trajectory's last point."""
        return np.asarray(self.plan.goal, dtype=float)

    @property
    def planned_modes(self) -> tuple[int, ...]:
        return self.plan.modes

    @property
    def tau_max(self) -> float:
        return float(self.parameters()[system.CONTROLLER].get("ctrl.tau_max", 4.0))

    def parameters(self) -> dict[str, dict[str, object]]:
        """Per-component parameters: the set's values, the scenario's initial pose, law and estimator (``fused``
        also switches the plant's external sensor on: cam.enabled = 1)."""
        ps = parameters.load(self.set_name)
        m = self.meta
        model = ps.model.to_dict()
        wm = [int(w) for w in m["working_modes"]]
        plant = {**model, **ps.sensors, **ps.solver,
                 "init.x": float(m["start"][0]), "init.y": float(m["start"][1]),
                 "init.working_mode1": wm[0], "init.working_mode2": wm[1]}
        if self.counts_per_rev is not None:
            plant["encoder.counts_per_rev"] = int(self.counts_per_rev)
        if self.estimator in pose_sources.CAMERA_ON:
            # the fused estimator's delayed external sensor, at its defaults (rate, latency, noise); every other
            # pose source leaves it off (the plant's default)
            plant["cam.enabled"] = 1
        plant["encoder.counts_per_rev"] = int(plant.get("encoder.counts_per_rev", 0))
        method, source = ESTIMATORS[self.estimator]
        ctrl = {**model, **{k: v for k, v in ps.control.items() if k != "ctrl.period"},
                "ctrl.law": LAWS[self.law], "est.method": method, "est.pose_source": source,
                "ref.source": 0, "ref.file": str(Path(self.trajectory).resolve())}
        plant.update(self.plant_overrides)
        ctrl.update(self.controller_overrides)
        return {system.PLANT: plant, system.CONTROLLER: ctrl}
