"""`fivebar bench`'s statistics and its one table: a section's samples summarised (median, p10/p90; a ratio as
the median of per-pair ratios, A and B alternated in one loop) and its ``rows`` (figure, ours, alternative,
ratio, target, met?) formatted."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def stats(samples: Sequence[float], scale: float = 1.0) -> dict[str, float]:
    """median, p10, p90 (and n) of the samples, times scale."""
    a = np.asarray(samples, dtype=float) * scale
    if a.size == 0:
        return {"median": float("nan"), "p10": float("nan"), "p90": float("nan"), "n": 0}
    p10, p50, p90 = np.percentile(a, [10, 50, 90])
    return {"median": float(p50), "p10": float(p10), "p90": float(p90), "n": int(a.size)}


def paired_ratio(num: Sequence[float], den: Sequence[float]) -> dict[str, float]:
    """Median (p10, p90) of num[i] / den[i]: the ratio of two alternatives measured pair by pair."""
    n, d = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    return stats(n / d)


def _fmt(s: dict[str, float] | None, unit: str = "", digits: int = 3) -> str:
    if not s or not math.isfinite(s.get("median", float("nan"))):
        return "-"
    g = lambda v: f"{v:.{digits}g}"
    return f"{g(s['median'])}{unit} [{g(s['p10'])}, {g(s['p90'])}]"


def row(figure: str, ours: str, alternative: str = "-", ratio: str = "-", target: str = "-",
        met: bool | None = None) -> dict[str, str]:
    """One line of the table."""
    return {"figure": figure, "ours": ours, "alternative": alternative, "ratio": ratio, "target": target,
            "met": "-" if met is None else ("yes" if met else "NO")}


def format_table(rows: list[dict[str, str]]) -> str:
    """The rows as a fixed-width text table."""
    cols = ("figure", "ours", "alternative", "ratio", "target", "met")
    head = {"figure": "figure", "ours": "ours", "alternative": "alternative", "ratio": "ratio", "target": "target",
            "met": "met?"}
    w = {c: max(len(head[c]), *(len(r[c]) for r in rows)) if rows else len(head[c]) for c in cols}
    line = lambda r: " | ".join(r[c].ljust(w[c]) for c in cols).rstrip()
    return "\n".join([line(head), "-+-".join("-" * w[c] for c in cols)] + [line(r) for r in rows])
