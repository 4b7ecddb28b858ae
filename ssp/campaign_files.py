"""A campaign's files: runs.csv written as the rows come (only the summary's keys stay in memory), the summary
table and the histogram of the peak errors."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


class RunsCsv:
    """runs.csv written as the rows come (run_campaign's on_rows): its columns are those of the rows so far, in
    order of appearance; a row with a new column (a calibrated run after runs whose calibration raised) makes it
    rewrite what it wrote under the wider header, never drop the column."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", newline="")
        self._writer: csv.DictWriter | None = None

    def __call__(self, rows: list[dict]) -> None:
        keys = list(self._writer.fieldnames) if self._writer else []
        for r in rows:
            keys += [k for k in r if k not in keys]
        if self._writer is None or len(keys) > len(self._writer.fieldnames):
            self._widen(keys)
        self._writer.writerows(rows)
        self._file.flush()

    def _widen(self, keys: list[str]) -> None:
        old: list[dict] = []
        if self._writer is not None:
            self._file.close()
            with self.path.open(newline="") as f:
                old = list(csv.DictReader(f))
            self._file = self.path.open("w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=keys, restval="")
        self._writer.writeheader()
        self._writer.writerows(old)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "RunsCsv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_outputs(rows: list[dict], summary: list[dict], out: Path, runs_written: Path | None = None
                  ) -> dict[str, Path]:
    """runs.csv (unless runs_written: already streamed there), summary.csv and the histogram."""
    out.mkdir(parents=True, exist_ok=True)
    if runs_written is None:
        with RunsCsv(out / "runs.csv") as runs:
            runs(rows)
        runs_csv = out / "runs.csv"
    else:
        runs_csv = Path(runs_written)
    summary_csv = out / "summary.csv"
    with summary_csv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for s in summary:
        sel = [r for r in rows if r["law"] == s["law"] and r["estimator"] == s["estimator"]
               and bool(r.get("calibrated")) == s["calibrated"]]
        err = np.array([r["peak_error_mm"] for r in sel], dtype=float)
        tau = np.array([r["peak_tau"] for r in sel], dtype=float)
        label = f'{s["law"]}/{s["estimator"]}{"+cal" if s["calibrated"] else ""} ({s["crossed"]}/{s["judged"]})'
        axes[0].hist(err[np.isfinite(err)], bins=30, alpha=0.6, label=label)
        axes[1].hist(tau[np.isfinite(tau)], bins=30, alpha=0.6, label=label)
    axes[0].set_xlabel("peak Cartesian tracking error [mm]")
    axes[1].set_xlabel("peak |tau| [N m]")
    for ax in axes:
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
    fig.tight_layout()
    hist = out / "histogram.png"
    fig.savefig(hist, dpi=110)
    plt.close(fig)
    return {"runs": runs_csv, "summary": summary_csv, "histogram": hist}


__all__ = ["RunsCsv", "write_outputs"]
