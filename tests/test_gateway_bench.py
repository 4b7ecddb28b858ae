"""The numbers `fivebar bench` reports for the gateway come out complete and consistent (no timing is
asserted: speed belongs to the benchmark, not to the tests)."""

import pytest

from fivebar.controller.gateway import bench


def test_lockstep_cost_splits_the_cycle_into_its_parts():
    r = bench.lockstep_cost("odrive", cycles=50)
    assert r["cycles"] == 50 and r["faults"] == 0
    parts = r["median_controller_us"] + r["median_plant_us"] + r["median_gateway_us"]
    assert all(r[k] > 0 for k in ("median_cycle_us", "median_gateway_master_us", "median_sim_drives_us"))
    assert parts > 0 and r["target_us"] == 300.0 and isinstance(r["within_target"], bool)


def test_backends_compare_alternates_our_fmus_and_the_python_backends():
    r = bench.backends_compare("odrive", cycles=30, reps=2)
    assert r["repetitions"] == 2 and len(r["fmu_cycle_us"]) == len(r["python_cycle_us"]) == 2
    assert all(v > 0 for v in r["fmu_cycle_us"] + r["python_cycle_us"])
    split = r["last_fmu_split"]
    assert (split["controller"], split["plant"], split["cycles"]) == ("fmu", "fmu", 30)


def test_a_measurement_that_raises_is_reported_not_lost():
    def broken():
        raise OSError("no such interface")
    assert bench._measured(broken) == {"error": "OSError: no such interface"}
    assert bench._measured(lambda x: {"v": x}, 3) == {"v": 3}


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


def test_fivebar_bench_words_the_gateway_measurements_as_rows(monkeypatch):
    """ssp.bench.gateway, the gateway section of fivebar bench, only words what controller.gateway.bench measured
    (one bench)."""
    from fivebar.ssp.bench import gateway as bc

    split = {"median_cycle_us": 150.0}
    rt = {"work_median_us": 40.0, "work_p99_us": 90.0, "controller_median_us": 8.0}
    cr = {"crossed": 2, "lateness_p50_us": 0.05, "lateness_p99_us": 100.0, "lateness_max_us": 900.0,
          "load_average": [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]}
    measured = {"quick": True, "runs": 2,
                "backends": {"protocol": "cia402", "cycles": 400, "repetitions": 2, "fmu_cycle_us": [150.0, 160.0],
                             "python_cycle_us": [300.0, 320.0], "last_fmu_split": split},
                "cia402": {"lockstep": split, "realtime": rt, "crossings": cr},
                "odrive": {"lockstep": split, "realtime": {"error": "OSError: no bus"},
                           "crossings": {"error": "not measured"}},
                "host": {"error": "PermissionError: no SCHED_FIFO"}}
    monkeypatch.setattr(bench, "section_gateway", lambda quick: measured)
    out = bc.section_gateway(True, None)
    assert out["available"] and out["python_vs_fmu"]["median"] == pytest.approx(2.0)
    figures = [r["figure"] for r in out["rows"]]
    assert len(figures) == 5 and "cia402" in figures[1] and "cia402" in figures[2]
    assert "not available: OSError: no bus" in str(out["rows"][3]) and "no SCHED_FIFO" in str(out["rows"][4])
    assert set(out["crossings"]) == {"cia402"} and "host_baseline" not in out


def test_the_lockstep_cost_split_is_timed_in_the_c_cycles_bus_hooks():
    """On the lock-step clock the world (plant, simulated drives) works inside the C cycle's bus hooks: each
    cycle's row of the cost ring carries the world's time spent in that cycle's hook calls, and over the cyclic
    phase those rows add up to the world's own totals (nothing lost, nothing counted twice); the host's total of
    each cycle holds its parts."""
    import numpy as np

    from fivebar.controller.gateway import config, loop

    cfg = config.load("odrive_sim").with_(controller={"backend": "python"}, plant={"backend": "python"},
                                          channel="bench-hooks")
    gw = loop.build(cfg, sim=True)
    try:
        gw.start()
        p0, d0 = gw.world.step_time, gw.world.sim_time
        gw.advance(60)
        p1, d1 = gw.world.step_time, gw.world.sim_time
    finally:
        gw.safe_stop()
        gw.close()
    c = gw.cost.values()
    assert len(c) == 60 and gw.clock.stats()["clock"] == "lockstep"
    total, ctrl, plant, drives = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    # the plant moves over [t_k-1, t_k) in cycle k's hooks: from cycle 1 on, once a cycle (at cycle 0 it starts)
    assert plant[0] == 0.0 and np.all(plant[1:] > 0) and np.all(drives > 0) and np.all(ctrl > 0)
    assert plant.sum() == pytest.approx(p1 - p0, rel=1e-9) and drives.sum() == pytest.approx(d1 - d0, rel=1e-9)
    assert np.all(ctrl + plant + drives <= total)
