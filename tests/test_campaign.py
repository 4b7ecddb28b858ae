"""`fivebar campaign`: 20 runs on a 2-worker LocalCluster give the same per-run results as the same seeds run
serially (the workers reuse and reset one FMU pair each), and the outputs are written."""

from __future__ import annotations

import csv

import pytest

from ssp import campaign

RESULT_KEYS = ("crossed", "modes_ok", "reason", "peak_error_mm", "rms_error_mm", "final_error_mm", "peak_tau",
               "estimate_peak_error_mm")


@pytest.fixture(scope="module")
def specs():
    return campaign.make_specs(10, 3, ["paper"], ["ekf", "dgm"], campaign.PERTURBATIONS,
                               campaign.Scenario().trajectory)


def test_twenty_runs_on_two_workers_equal_the_serial_runs(fmu_build, specs):
    assert len(specs) == 20
    parallel, _ = campaign.run_campaign(specs, workers=2)
    serial, _ = campaign.run_campaign(specs, serial=True)
    assert [(r["law"], r["estimator"], r["run"]) for r in parallel] == [(r["law"], r["estimator"], r["run"])
                                                                      for r in serial]
    for a, b in zip(parallel, serial):
        assert not a["error"] and not b["error"], (a["error"], b["error"])
        for k in RESULT_KEYS:
            assert a[k] == b[k], (a["run"], k)
        draws = [k for k in a if k.startswith(("ctrl_", "payload", "offset", "noise_seed"))]
        assert draws and all(a[k] == b[k] for k in draws)
    # the draws did something: the runs differ from one another
    assert len({r["peak_error_mm"] for r in serial}) > 15


def test_summary_and_files(fmu_build, specs, tmp_path):
    rows, wall = campaign.run_campaign(specs[:4], serial=True)
    summary = campaign.summarize(rows)
    files = campaign.write_outputs(rows, summary, tmp_path)
    with files["runs"].open() as f:
        back = list(csv.DictReader(f))
    assert len(back) == 4 and {"seed", "crossed", "payload", "offset_x"} <= set(back[0])
    s = summary[0]
    assert s["runs"] == 4 and 0 <= s["ci95_low"] <= s["rate"] <= s["ci95_high"] <= 1
    assert files["histogram"].stat().st_size > 1000
    text = campaign.format_summary(summary, wall, len(rows))
    assert "paper" in text and "runs/s" in text
