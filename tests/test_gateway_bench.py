"""The numbers `fivebar bench` reports for the gateway come out complete and consistent (no timing is
asserted: speed belongs to the benchmark, not to the tests)."""

import pytest

from controller.gateway import bench


def test_lockstep_cost_splits_the_cycle_into_its_parts():
    r = bench.lockstep_cost("odrive", cycles=50)
    assert r["cycles"] == 50 and r["faults"] == 0
    parts = r["median_controller_us"] + r["median_plant_us"] + r["median_gateway_us"]
    assert all(r[k] > 0 for k in ("median_cycle_us", "median_gateway_master_us", "median_sim_drives_us"))
    assert parts > 0 and r["target_us"] == 300.0 and isinstance(r["within_target"], bool)


def test_realtime_rows_report_the_gateways_own_work_and_the_crossings():
    r = bench.realtime_run("odrive", seconds=0.3)
    assert r["cycles"] == 300 and "out of process" in r["drives"]
    assert 0 < r["work_median_us"] <= r["work_p99_us"] and r["work_target_us"] == 100.0
    assert r["lateness_p50_us"] <= r["lateness_p99_us"] <= r["lateness_max_us"]
    assert set(r["realtime"]) == {"SCHED_FIFO", "affinity", "mlockall"} and len(r["load_average"]) == 2


def test_host_baseline_probes_both_cpus_and_bounds_the_crossings():
    r = bench.host_baseline(runs=2, seconds=0.1)
    cpus = [k for k in r if k.startswith("cpu")]
    assert cpus and all(r[k]["lateness_p50_us"] <= r[k]["lateness_p99_us"] <= r[k]["lateness_max_us"] for k in cpus)
    assert 0 <= r["windows_stalled"] <= 2 and r["crossings_possible"] == 2 - r["windows_stalled"]
    cfg = bench.config.load("cia402_sim")  # the budgets the probe judges by: the shipped configuration's
    assert r["max_late_us"] == cfg.safety.late_budget(cfg.period)[0] * 1e6 and len(r["load_average"]) == 2
    assert r["feedback_timeout_us"] == cfg.safety.feedback_timeout(cfg.period) * cfg.period * 1e6


@pytest.mark.slow
def test_realtime_crossings_row_counts_runs_and_pools_the_lateness():
    r = bench.realtime_crossings("cia402", runs=1)
    assert r["runs"] == 1 and r["crossed"] + len(r["failures"]) == 1
    assert r["lateness_p50_us"] <= r["lateness_p99_us"] <= r["lateness_max_us"]
