"""`fivebar bench --section controller` measures one controller doStep (paper law, EKF, encoder readings of a
robot on the default trajectory through both crossings) through FMPy and the C driver. No timing assert (speed
belongs to the benchmark); the run must be a real one: every step ran without a fault."""

from __future__ import annotations

import json

from fivebar.ssp.bench import fmu_step as bench
from fivebar.ssp.cli import main


def test_bench_quick_writes_controller_step_costs(fmu_build, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--section", "controller", "--json", str(out)]) == 0
    ctrl = json.loads(out.read_text())["controller"]
    assert ctrl["fmpy"]["median_us"] > 0 and ctrl["fmpy"]["final_status"] == 0
    assert ctrl["c"]["median_us"] > 0 and ctrl["c"]["n_steps"] > 4000 and ctrl["c"]["target_us"] == bench.CONTROLLER_TARGET_US
    assert "controller doStep" in capsys.readouterr().out
