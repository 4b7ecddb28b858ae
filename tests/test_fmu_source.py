"""The source FMU, with its binaries removed, compiles with `fmpy compile` (CMake on sources/ as the FMI 2
<SourceFiles> or the FMI 3 sources/buildDescription.xml list them; all warnings on, warnings as errors) and
gives the same results as the shipped binary."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu


def _simulate(path: Path) -> np.ndarray:
    return simulate_fmu(str(path), stop_time=0.3, output_interval=1e-3,
                        start_values={"tau1": 0.15, "tau2": -0.1, "init.vx": 0.02, "init.vy": -0.3, "init.y": 0.11},
                        output=["x", "y", "kappa", "q11", "energy"])


@pytest.mark.parametrize("which", ["plant_fmu2", "plant_fmu3"])
def test_source_fmu_without_binaries_compiles_with_fmpy_compile_and_gives_the_same_results(request, which,
                                                                                          tmp_path):
    from fivebar.build_scripts.build import cmake_executable

    env = dict(os.environ)
    if shutil.which("cmake") is None:  # fmpy runs `cmake` from PATH: offer the registry's cmake package
        env["PATH"] = str(Path(cmake_executable()).parent) + os.pathsep + env.get("PATH", "")
    fmu = request.getfixturevalue(which)
    source_fmu = tmp_path / "FiveBarPlant.fmu"
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(source_fmu, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
    res = subprocess.run([sys.executable, "-m", "fmpy", "compile", "--all-warnings", "--warning-as-error",
                          str(source_fmu)], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "warning" not in res.stdout.lower() + res.stderr.lower()
    with zipfile.ZipFile(source_fmu) as zf:
        assert any(n.startswith("binaries/") and n.endswith("FiveBarPlant.so") for n in zf.namelist())
    a, b = _simulate(fmu), _simulate(source_fmu)
    assert np.hypot(a["x"][-1] - a["x"][0], a["y"][-1] - a["y"][0]) > 1e-3
    for key in ("x", "y", "kappa", "q11", "energy"):
        assert np.abs(a[key] - b[key]).max() < 1e-12, key
