"""The claims of issue 5 on the shipped default A -> B -> A trajectory, pure-Python closed loop.

dextar_like, matched model, 2^17 counts/rev, controller at 1 kHz, plant RK4 at h_max = 1e-4 s, Gauss-Seidel.
Each run simulates the 4.3 s trajectory plus 0.5 s of settling (about 3 s of wall time). The perturbed
runs (mass mismatch, delay, payload, offset) use h_max = 5e-4 s to save time; `fivebar study robustness`
shows the same verdicts at 1e-4 s.
"""

from __future__ import annotations


from fivebar.controller import closed_loop as cl
from fivebar.controller import laws
from fivebar.ssp import study
from fivebar.controller import trajectory as trj

_cache: dict = {}


def run(**kw) -> cl.RunResult:
    key = tuple(sorted((k, repr(v)) for k, v in kw.items()))
    if key not in _cache:
        _cache[key] = cl.run(cl.Scenario(**kw))
    return _cache[key]


def test_paper_law_with_our_estimator_crosses_twice_within_1mm():
    m = run(law=0, method=1).metrics
    assert m["planned_modes"] == [1, -1, 1] and m["actual_modes"] == [1, -1, 1]
    assert m["crossed"] and m["settled"] and m["final_error_mm"] < 0.1
    assert m["peak_error_mm"] <= 1.0
    assert m["peak_tau"] <= 4.0 and m["longest_saturation_s"] == 0.0
    assert m["peak_est_error_mm"] < 0.38  # design section 9's first EKF attempt


def test_paper_law_with_the_exact_external_pose_crosses():
    m = run(law=0, method=0, pose_source=1).metrics
    assert m["crossed"] and m["peak_est_error_mm"] == 0.0


def test_classic_law_crosses_but_needs_over_five_times_the_paper_torque_near_the_crossings():
    paper = run(law=0, method=1).metrics
    classic = run(law=1, method=1).metrics
    # measured: it crosses (the planned trajectory respects the criterion, the errors stay small) but the
    # eq. (4) torque near t* is 6.3x the paper law's (0.33 vs 0.052 N m) on the optimiser's trajectory, whose
    # jerk is continuous through t* (15x on the previous planner's, which was not)
    assert classic["crossed"]
    assert classic["peak_tau_raw_near_crossing"] >= 5 * paper["peak_tau_raw_near_crossing"]


def test_multimodel_crosses_on_the_ts_trajectory_and_on_the_wd_one():
    # its tracking penalty on the t_s trajectory (a few per cent of the RMS) is judged against the noise floor
    # of paired seeds in tests/test_multimodel_penalty.py, not from one run
    mm = run(law=2, method=1).metrics
    assert mm["crossed"]
    wd = trj.default_path("wd")
    assert wd.is_file(), f"{wd} must ship with the project"
    mwd = run(law=2, method=1, ref_file=str(wd)).metrics
    assert mwd["crossed"] and mwd["peak_error_mm"] < 1.0


def test_paper_dgm_estimator_at_2_17_counts_errs_along_t_s_and_crosses_under_mass_mismatch():
    ours = run(law=0, method=1).metrics
    dgm = run(law=0, method=0).metrics
    # nominal: crosses, but its estimate errs ~9x ours near kappa = 0 (the DGM amplifies one count there)
    assert dgm["crossed"] and dgm["peak_est_error_mm"] > 5 * ours["peak_est_error_mm"]
    # with every mass 10 % off in the controller it crosses too (issue 22: the branch nearest the reference pose
    # in the band; with the old rule, nearest the predicted pose, it ended ~0.1 m off in the wrong assembly mode:
    # tests/test_dgm_study.py); the model's masses do not enter the DGM estimate
    mm = study.mass_mismatch(1.1)
    m = run(law=0, method=0, mismatch=mm, h_max=5e-4).metrics
    assert m["crossed"] and m["actual_modes"] == m["planned_modes"], m["reason"]


def test_our_estimator_crosses_with_mismatch_delay_payload_and_offset_together():
    m = run(law=0, method=1, mismatch=study.mass_mismatch(1.1), delay=1, payload=0.05,
            init_offset=(1e-3, 0.0), h_max=5e-4).metrics
    assert m["crossed"] and m["final_error_mm"] < 0.1 and m["peak_est_error_mm"] < 0.38


def test_study_runner_is_pluggable_and_prints_one_row_per_scenario():
    calls = []

    def controller_factory(params, log=None):
        calls.append(params["ctrl.law"])
        return cl.python_controller_factory(params, log)

    rows = [study.Row({"law": "paper", "estimator": "ekf"}, cl.Scenario(t_end=0.05, h_max=5e-4)),
            study.Row({"law": "classic", "estimator": "ekf"}, cl.Scenario(law=1, t_end=0.05, h_max=5e-4))]
    res = study.run_rows(rows, controller_factory=controller_factory)
    assert calls == [0, 1] and len(res) == 2
    table = study.format_table(res, ("law", "estimator"))
    assert len(table.splitlines()) == 4 and "classic" in table
    assert len(study.estimator_rows()) >= len(laws.LAW_NAMES) * len(study.LOOP_ESTIMATORS)


def test_cli_registers_the_study_command():
    from fivebar.ssp import cli
    assert cli.COMMANDS["study"][0] == "fivebar.ssp.cli.study"
