"""A closed-loop scenario: a planned trajectory, a parameter set, a law and a pose source, turned into each
component's parameters and into what `controller.metrics` needs to judge the run.

The robot (``params``) is a set name, a TOML path or a parameter-set object (plant.params.resolve); by default
the set the trajectory was planned for (its sidecar's ``robot``). A robot whose model values differ from the
trajectory's is refused (controller.trajectory.RobotMismatch) unless ``allow_other_robot``; the per-run
overrides (``plant_overrides``, ``controller_overrides``: a campaign's perturbations, ``--set``) are mismatch
studies the caller names value by value, applied on top.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fivebar.controller import experiment, laws, metrics, pose_sources
from fivebar.controller import trajectory as trajectory_file
from fivebar.plant import params as parameters
from fivebar.ssp import system

# law name -> ctrl.law: the one table (controller.laws.LAW_NAMES), read by every command
LAWS = {name: code for code, name in laws.LAW_NAMES.items()}
# pose-source name -> (est.method, est.pose_source): the one vocabulary (controller.pose_sources)
ESTIMATORS = {name: pose_sources.codes(name) for name in pose_sources.NAMES}
# the default experiment (trajectories, settling time, step): controller.experiment, which the FMUs' variable
# table reads too
SETTLE_TIME, DEFAULT_TRAJECTORY = experiment.SETTLE_TIME, experiment.DEFAULT_TRAJECTORY
WD_TRAJECTORY, VERTICAL_TRAJECTORY = experiment.WD_TRAJECTORY, experiment.VERTICAL_TRAJECTORY


@dataclass(frozen=True)
class Scenario:
    trajectory: Path = DEFAULT_TRAJECTORY
    # the robot: a set name, a TOML path, a ParameterSet or a FiveBarParams; None = the trajectory's own
    params: object = None
    law: str = "paper"
    estimator: str = "ekf"  # a pose-source name (controller.pose_sources)
    counts_per_rev: int | None = None  # None: the parameter set's encoder
    step: float = experiment.STEP
    settle: float = SETTLE_TIME
    plant_overrides: dict = field(default_factory=dict)
    controller_overrides: dict = field(default_factory=dict)
    master: str = "gauss-seidel"
    allow_other_robot: bool = False  # run the trajectory on a robot it was not planned for (a mismatch study)

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ValueError(f"law '{self.law}' must be one of {', '.join(LAWS)}")
        pose_sources.get(self.estimator)  # a clear error for an unknown name

    def with_(self, **changes) -> "Scenario":
        return replace(self, **changes)

    @property
    def sidecar(self) -> Path:
        return Path(self.trajectory).with_suffix(".json")

    @property
    def meta(self) -> dict:
        path = self.sidecar
        if not path.is_file():
            raise FileNotFoundError(f"trajectory sidecar {path} not found")
        return json.loads(path.read_text())

    @property
    def robot(self) -> parameters.ParameterSet:
        """The robot's parameter set: `params`, or the set the trajectory was planned for."""
        if self.params is None:
            return trajectory_file.planned_robot(trajectory_file.load_meta(self.sidecar), self.sidecar)
        return parameters.resolve(self.params)

    @property
    def set_name(self) -> str:
        return self.robot.model.name

    def check_robot(self) -> parameters.ParameterSet:
        """The robot, refused (RobotMismatch) if it is not the trajectory's, unless allow_other_robot."""
        robot = self.robot
        if not self.allow_other_robot:
            trajectory_file.check_robot(trajectory_file.load_meta(self.sidecar), self.sidecar, robot)
        return robot

    @property
    def label(self) -> str:
        return f"{self.law}/{self.estimator}"

    @property
    def t_end(self) -> float:
        return experiment.stop_time(self.trajectory, self.settle)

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
        ps = self.check_robot()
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


def for_robot(params: object = None, trajectory: str | Path | None = None, allow_other_robot: bool = False,
              **changes) -> Scenario:
    """The scenario of a command or of the API given a robot and a trajectory, either or both omitted: the
    trajectory defaults to the robot's shipped crossing (default_trajectory), the robot to the trajectory's own
    (its sidecar). Checked now (before any work): a sidecar naming a set that no longer exists is a
    TrajectoryFileError, a robot that is not the trajectory's a RobotMismatch (unless allow_other_robot), both
    with exit status 2."""
    traj = Path(trajectory) if trajectory is not None else default_trajectory(params)
    sc = Scenario(trajectory=traj, params=params, allow_other_robot=allow_other_robot, **changes)
    sc.check_robot()
    return sc


def default_trajectory(robot: object = None) -> Path:
    """The trajectory a command runs when none is given: the robot's shipped crossing when it has one planned
    for it (vertical_like), else the default (planned for dextar_like; another robot is then refused, naming
    both)."""
    if robot is not None:
        pset = parameters.resolve(robot)
        if parameters.is_shipped(pset):
            own = trajectory_file.default_path("ts", pset.model.name)
            if own.is_file():
                return own
    return DEFAULT_TRAJECTORY
