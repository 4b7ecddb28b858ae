"""`fivebar bench --section step-counts`: valgrind's count of instructions and floating-point operations per FMU
step, with instantiation left out; without valgrind the row says so."""

from __future__ import annotations

import shutil

import pytest

from fivebar.ssp.bench import counts as bench_counts


def test_without_valgrind_the_row_says_why(fmu_build, monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    out = bench_counts.section_step_counts(True, fmu_build)
    assert out["skipped"] == "valgrind not installed" and "skipped: valgrind" in out["rows"][0]["alternative"]


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_rk4_at_1e4_counts_more_work_per_step_than_dp54_at_1e7(fmu_build, tmp_path):
    # RK4: 10 substeps x 4 evaluations of the DAE per 1 ms; DP54 at tol 1e-7: ~1.7 steps x 6 (FSAL) evaluations
    cases = {c["name"].split(" (")[0]: c for c in bench_counts._cases(fmu_build, tmp_path)}
    per = {}
    for name in ("plant RK4 h_max 1e-4 s", "plant DP54 tol 1e-07, h_max 1e-3 s"):
        c = cases[name]
        cmd = [str(fmu_build.bench_driver), *c["args"]]
        one, many = (bench_counts.lackey_counts([*cmd, str(n), c["h_max"]], c["env"]) for n in (1, 41))
        per[name] = {k: (many[k] - one[k]) / 40 for k in one}
        assert 0 < per[name]["fp_ops"] < per[name]["instructions"], per
    rk4, dp = per["plant RK4 h_max 1e-4 s"], per["plant DP54 tol 1e-07, h_max 1e-3 s"]
    assert rk4["fp_ops"] > 2 * dp["fp_ops"], per  # 40 evaluations against at most ~20 in these first steps
