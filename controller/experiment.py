"""The default experiment: the shipped crossing, the settling time simulated after it and the communication step.

Defined here, in the controller layer, because two layers above read it: the system's scenario
(ssp.scenario.Scenario's defaults) and the FMUs' variable table (build_scripts.variables: both FMUs'
DefaultExperiment), and a layer imports only itself and those below.
"""

from __future__ import annotations

import json
from pathlib import Path

from fivebar.controller import trajectory as trajectory_file

SETTLE_TIME = 0.5  # s simulated after the trajectory ends, for the settling check
STEP = 1e-3  # s, the communication step: the controller's period (design section 5)
DEFAULT_TRAJECTORY = trajectory_file.default_path("ts")
WD_TRAJECTORY = trajectory_file.default_path("wd")
VERTICAL_TRAJECTORY = trajectory_file.default_path("ts", "vertical_like")  # for the vertical_like set


def stop_time(trajectory=DEFAULT_TRAJECTORY, settle: float = SETTLE_TIME) -> float:
    """The trajectory's duration (its sidecar's) plus the settling time [s]."""
    return float(json.loads(Path(trajectory).with_suffix(".json").read_text())["duration"]) + settle


__all__ = ["SETTLE_TIME", "STEP", "DEFAULT_TRAJECTORY", "WD_TRAJECTORY", "VERTICAL_TRAJECTORY", "stop_time"]
