"""`fivebar study --backend fmu` runs the study's closed loop on the two FMUs (ssp.study.fmu_*_factory in
controller.closed_loop's loop): the same rows give the same verdicts and numbers as the Python reference
(controller bit-equivalent, plant FMU vs plant.simulation: the same DAE and integrator)."""

from __future__ import annotations

import pytest

from fivebar.ssp import study


@pytest.fixture(scope="module")
def rows():
    # the middle row fails, so that the backends are shown to agree on a failure too: the classic law with the
    # DGM estimate holds the torque at its limit for 10 ms at the crossing
    picked = [("paper", "ekf", "ts"), ("classic", "dgm", "ts"), ("multimodel", "ekf", "wd")]
    by = {(r.label["law"], r.label["estimator"], r.label["trajectory"]): r for r in study.estimator_rows(quick=True)}
    return [by[k] for k in picked]


def test_fmu_backend_gives_the_python_backends_verdicts_and_numbers(fmu_build, rows):
    assert len(rows) == 3
    py = study.run_rows(rows, *study.BACKENDS["python"])
    fmu = study.run_rows(rows, *study.BACKENDS["fmu"])
    for a, b in zip(py, fmu):
        assert (a["law"], a["estimator"]) == (b["law"], b["estimator"])
        assert a["crossed"] == b["crossed"] and a["modes"] == b["modes"], (a, b)
        for k in ("peak_error_mm", "final_error_mm", "peak_tau", "peak_est_error_mm"):
            assert b[k] == pytest.approx(a[k], rel=1e-3, abs=1e-3), (k, a, b)
    assert [r["crossed"] for r in fmu] == [True, False, True]  # the classic law with the DGM fails


def test_study_command_runs_on_the_fmus(fmu_build, monkeypatch, capsys, rows):
    monkeypatch.setattr(study, "estimator_rows", lambda quick=False: rows[:1])
    from fivebar.ssp.cli import main

    assert main(["study", "estimators", "--quick", "--backend", "fmu"]) == 0
    out = capsys.readouterr().out
    assert "backend: fmu" in out and "ekf" in out and "yes" in out
