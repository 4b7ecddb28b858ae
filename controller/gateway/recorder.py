"""The recorder: one CSV row per cycle and every frame on the bus in a python-can log format (by suffix:
.blf, .asc, .csv, .log, .trc; read back with ``can.LogReader``).

In lock-step the frames carry simulated time, so two identical runs write identical files (.blf, .csv, .log;
.asc writes the wall-clock date in its header).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import can

CYCLE_COLUMNS = ("cycle", "t", "q1", "q2", "dq1", "dq2", "fresh1", "fresh2", "tau_ctrl1", "tau_ctrl2",
                 "tau_cmd1", "tau_cmd2", "payload1", "payload2", "state1", "state2", "ctrl_status",
                 "faulted", "fault")


class Recorder:
    """Cycle CSV + frame log. Pass ``None`` paths to keep the rows in memory only (tests, benchmarks)."""

    def __init__(self, cycle_log: Path | None, frame_log: Path | None, keep_in_memory: bool = True) -> None:
        self.rows: list[tuple] = []
        self.frames: list[tuple[float, int, bytes, bool]] = []  # (t, id, data, is_rx)
        self.keep = keep_in_memory
        self._held: list[can.Message] | None = None
        self._csv = None
        self._writer = None
        if cycle_log is not None:
            cycle_log.parent.mkdir(parents=True, exist_ok=True)
            self._csv = open(cycle_log, "w", newline="")
            self._csv.write(",".join(CYCLE_COLUMNS) + "\n")
        if frame_log is not None:
            frame_log.parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(frame_log))
        self.cycle_log, self.frame_log = cycle_log, frame_log

    def hold(self) -> None:
        """Keep the frames of the next calls aside until ``release`` (the frame log stays in time order while
        frames recorded elsewhere, the C cycle's, are still coming in)."""
        self._held = []

    def release(self) -> list[can.Message]:
        """Stop holding; the frames held (the caller records them, ``on_frame``, when their turn comes)."""
        held, self._held = self._held, None
        return held or []

    def on_frame(self, msg: can.Message) -> None:
        if self._held is not None:
            self._held.append(msg)
            return
        if self.keep:
            self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data), bool(msg.is_rx)))
        if self._writer is not None:
            self._writer.on_message_received(msg)

    def cycle(self, row: Sequence[Any]) -> None:
        if self.keep:
            self.rows.append(tuple(row))
        if self._csv is not None:
            # repr() of a float is its shortest round-trip text: exact and deterministic
            self._csv.write(",".join(repr(v) if isinstance(v, float) else str(v) for v in row) + "\n")

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        if self._writer is not None:
            self._writer.stop()
            self._writer = None
