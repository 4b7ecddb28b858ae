"""The FMI 2 plant FMU loads and runs in libcosim (libcosimpy), with the same results as through FMPy."""

from __future__ import annotations

import pytest

# libcosimpy is a test dependency (pyproject [test]): a missing one fails here rather than skipping.
import libcosimpy  # noqa: F401


def test_plant_fmu_runs_in_libcosim_like_in_fmpy(plant_fmu2, plant_fmu, run_plant_fn):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=1_000_000)  # 1 ms in ns
    idx = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(plant_fmu2), instance_name="plant"))
    vrs = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    assert {"tau1", "q11", "kappa", "constraint_error"} <= set(vrs)
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    start = {"tau1": 0.15, "tau2": -0.05, "init.vy": -0.3}
    for name, v in start.items():
        ex.real_initial_value(idx, vrs[name], v)
    assert ex.simulate_until(target_time=300_000_000)
    names = ["x", "y", "kappa", "constraint_error"]
    got = obs.last_real_values(idx, [vrs[n] for n in names])
    ref = run_plant_fn(plant_fmu(2), start, 0.3, 1e-3, outputs=names)
    for n, g in zip(names, got):
        assert g == pytest.approx(ref[n][-1], abs=1e-12), n
    assert abs(ref["x"][-1] - ref["x"][0]) > 1e-3
    assert ex.status().error_code == 0  # CosimErrorCode.SUCCESS


def test_fmi_library_accepts_the_model_description_without_complaint(plant_fmu2, capfd):
    """libcosim reads the XML with FMI Library, which logs (and tolerates) what it considers invalid."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_step_size(step_size=1_000_000)
    ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(plant_fmu2), instance_name="plant2"))
    out, err = capfd.readouterr()
    assert "[error]" not in out + err and "[warning]" not in out + err, out + err
