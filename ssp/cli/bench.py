"""``fivebar bench``: our FMUs side by side with pythonfmu3, pinocchio, pure Python and C (ssp.bench holds the
sections and the command; the bench package of issue 25 moves them, this name stays)."""

from __future__ import annotations

from fivebar.ssp.bench import add_arguments, run

__all__ = ["add_arguments", "run"]
