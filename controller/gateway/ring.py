"""A fixed-size ring buffer of numbers: the gateway's per-cycle statistics over a session of any length.

Memory is allocated once; ``append`` overwrites the oldest row when full. Percentiles are over the rows held
(the last ``capacity`` cycles), counts and the maximum over every row ever appended.
"""

from __future__ import annotations

import numpy as np


class Ring:
    """``capacity`` rows of ``width`` float64 columns."""

    def __init__(self, capacity: int, width: int = 1) -> None:
        if capacity < 1 or width < 1:
            raise ValueError(f"ring of {capacity} x {width}")
        self.buf = np.zeros((capacity, width))
        self.capacity, self.width = capacity, width
        self.count = 0  # rows ever appended
        self.max = np.full(width, -np.inf)  # column maxima over every row ever appended

    def append(self, *row: float) -> None:
        i = self.count % self.capacity
        b = self.buf[i]
        for j, v in enumerate(row):
            b[j] = v
            if v > self.max[j]:
                self.max[j] = v
        self.count += 1

    def set_last(self, j: int, v: float) -> None:
        """Overwrite column j of the newest row (its maximum kept)."""
        if not self.count:
            raise IndexError("empty ring")
        self.buf[(self.count - 1) % self.capacity, j] = v
        if v > self.max[j]:
            self.max[j] = v

    @property
    def dropped(self) -> int:
        """Rows overwritten (appended beyond the capacity)."""
        return max(0, self.count - self.capacity)

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def __getitem__(self, i: int) -> np.ndarray | float:
        """Row i of the rows held (oldest first; negative from the newest); a float for one column."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"ring index {i} of {n}")
        if i < 0:
            i += n
        start = self.count - n
        row = self.buf[(start + i) % self.capacity]
        return float(row[0]) if self.width == 1 else row.copy()

    def values(self) -> np.ndarray:
        """The rows held, oldest first (a copy)."""
        n = len(self)
        if self.count <= self.capacity:
            return self.buf[:n].copy()
        i = self.count % self.capacity
        return np.concatenate((self.buf[i:], self.buf[:i]))

    def column(self, j: int = 0) -> np.ndarray:
        return self.values()[:, j]

    def last(self, j: int = 0) -> float:
        if not self.count:
            raise IndexError("empty ring")
        return float(self.buf[(self.count - 1) % self.capacity, j])
