"""The numbers `fivebar bench` reports for the gateway come out complete and consistent (no timing is
asserted: speed belongs to the benchmark, not to the tests)."""

from controller.gateway import bench


def test_lockstep_cost_splits_the_cycle_into_its_parts():
    r = bench.lockstep_cost("odrive", cycles=50)
    assert r["cycles"] == 50 and r["faults"] == 0
    parts = r["median_controller_us"] + r["median_plant_us"] + r["median_gateway_us"]
    assert all(r[k] > 0 for k in ("median_cycle_us", "median_gateway_master_us", "median_sim_drives_us"))
    assert parts > 0 and r["target_us"] == 300.0 and isinstance(r["within_target"], bool)
