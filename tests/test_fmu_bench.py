"""`fivebar bench` runs and reports the plant doStep cost through FMPy and the C driver (no timing assert:
speed belongs to the benchmark, not to the tests)."""

from __future__ import annotations

import json

from fivebar.ssp.cli import main


def test_bench_quick_writes_plant_step_costs(fmu_build, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--section", "plant", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    plant = res["plant"]
    assert plant["fmpy"]["median_us"] > 0 and plant["fmpy"]["step"] == 1e-3 and plant["fmpy"]["h_max"] == 1e-4
    assert plant["c"]["median_us"] > 0 and plant["c"]["n_steps"] >= 1000
    assert "machine" in res and res["machine"]["cores"] >= 1
    assert "C median" in capsys.readouterr().out
