"""The controller FMU's reference: the planner's trajectory table played back, or the reference inputs.

``ref.source = 0``: the table ``ref.file`` (format of controller.trajectory: header ``t,x,y,vx,vy,ax,ay``,
uniform grid t_k = k dt from 0). At time t (the start of a communication step):

    i = floor(t / dt) clamped to [0, N - 2];  w = (t - t_i) / dt clamped to [0, 1]
    r(t) = (1 - w) r_i + w r_{i+1}     for each of x, y, vx, vy, ax, ay (linear interpolation)
    t < 0: the first row;  t >= t_{N-1}: the last row, held (the trajectory ends at rest).

The index comes from the uniform grid (O(1), no search), which the C player mirrors.
``ref.source = 1``: the inputs x_ref, y_ref, vx_ref, vy_ref, ax_ref, ay_ref, as given.

A missing or malformed file raises controller.trajectory.TrajectoryFileError naming the file and line.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fivebar.controller import trajectory as trj
from fivebar.controller.trajectory import TrajectoryFileError

Vec = np.ndarray


def grid_sample(rows: np.ndarray, t0: float, dt: float, t: float) -> Vec:
    """Row of a table on the grid t_k = t0 + k dt at time t: linear interpolation, the first row before t0, the
    last held after the end (the trajectory and the LQR gain schedule; C: ctrl_grid_sample)."""
    n = len(rows)
    s = (t - t0) / dt
    i = int(math.floor(s))
    if i < 0:
        i, w = 0, 0.0
    elif i > n - 2:
        i, w = n - 2, 1.0
    else:
        w = min(max(s - i, 0.0), 1.0)
    return (1.0 - w) * rows[i] + w * rows[i + 1]


class ReferencePlayer:
    """Plays a trajectory table (t, x, x', x'') at any time t by linear interpolation on its grid."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        table = trj.load_csv(self.path)
        side = trj.sidecar_path(self.path)
        self.meta = trj.load_meta(side) if side.is_file() else {}
        self.t0 = float(table.t[0])
        self.dt = table.dt
        self.n = len(table.t)
        self.rows = np.hstack((table.x, table.v, table.a))  # (N, 6): x, y, vx, vy, ax, ay

    @property
    def duration(self) -> float:
        return self.t0 + (self.n - 1) * self.dt

    def sample(self, t: float) -> tuple[Vec, Vec, Vec]:
        """(x_d, x_d', x_d'') at time t: linear interpolation, the last row held after the end."""
        r = grid_sample(self.rows, self.t0, self.dt, t)
        return r[0:2].copy(), r[2:4].copy(), r[4:6].copy()

    def first(self) -> tuple[Vec, Vec, Vec]:
        return self.sample(self.t0)

    def last(self) -> tuple[Vec, Vec, Vec]:
        return self.sample(self.duration)


__all__ = ["ReferencePlayer", "TrajectoryFileError", "grid_sample"]
