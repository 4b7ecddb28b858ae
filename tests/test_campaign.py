"""`fivebar campaign`: 20 runs on a 2-worker LocalCluster give the same per-run results as the same seeds run
serially (the workers reuse and reset one FMU pair each), and the outputs are written."""

from __future__ import annotations

import csv

import pytest

from fivebar.ssp import campaign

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


def test_a_run_that_raises_is_an_error_counted_apart_never_a_failed_crossing(fmu_build, specs, monkeypatch):
    from fivebar.ssp.cengine import CEngine
    real = CEngine.run_batch

    def flaky(self, *args, **kwargs):  # the engine reports its second run as raised (as a lost FMU would)
        out = real(self, *args, **kwargs)
        out.errors[1] = RuntimeError("worker lost its FMU")
        return out

    monkeypatch.setattr(CEngine, "run_batch", flaky)
    rows, wall = campaign.run_campaign(specs[:3], serial=True)
    assert [bool(r["error"]) for r in rows] == [False, True, False]
    assert rows[1]["crossed"] is None and "worker lost its FMU" in rows[1]["error"]
    s = campaign.summarize(rows)[0]
    assert s["runs"] == 3 and s["errors"] == 1 and s["judged"] == 2
    assert s["crossed"] == sum(bool(r["crossed"]) for r in (rows[0], rows[2]))
    assert s["rate"] == s["crossed"] / 2  # the error is not in the denominator
    assert "errors" in campaign.format_summary([s], wall, 3)


def test_calibrated_runs_identify_the_plant_then_cross(fmu_build):
    specs = campaign.make_specs(1, 7, ["paper"], ["ekf"], campaign.PERTURBATIONS, campaign.Scenario().trajectory,
                                calibrated=True)
    rows, _ = campaign.run_campaign(specs, serial=True)
    r = rows[0]
    assert not r["error"] and r["calibrated"] is True
    # every identified length within four of its standard errors (the camera perturbation's noise and jitter set
    # them: 7-8 um with the default camera, up to ~45 um with 5x its noise and 1 ms of jitter)
    assert r["calibration_error_um"] < 4 * r["calibration_se_um"]
    assert r["crossed"], r["reason"]
    assert campaign.summarize(rows)[0]["calibrated"] is True


def test_progress_bar_writes_nothing_into_a_log(fmu_build, specs, capsys):
    campaign.run_campaign(specs[:1], serial=True, progress=True)
    assert capsys.readouterr().err == ""  # pytest's capture is not a terminal
