"""The source FMU, with its binaries removed, compiles with fmpy's build (what `fmpy compile` runs: CMake on
sources/ as modelDescription <SourceFiles> (FMI 2) or sources/buildDescription.xml (FMI 3) lists them) and
gives the same results as the shipped binary."""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import create_zip_archive


def _simulate(path: Path) -> np.ndarray:
    return simulate_fmu(str(path), stop_time=0.3, output_interval=1e-3,
                        start_values={"tau1": 0.15, "tau2": -0.1, "init.vx": 0.02, "init.vy": -0.3, "init.y": 0.11},
                        output=["x", "y", "kappa", "q11", "energy"])


@pytest.mark.parametrize("which", ["plant_fmu2", "plant_fmu3"])
def test_source_fmu_without_binaries_compiles_with_fmpy_and_gives_the_same_results(request, which, tmp_path,
                                                                                   monkeypatch):
    from fmpy.build import build_platform_binary

    from build_scripts.build import cmake_executable

    if shutil.which("cmake") is None:  # fmpy runs `cmake` from PATH: offer the registry's cmake package
        monkeypatch.setenv("PATH", str(Path(cmake_executable()).parent) + os.pathsep + os.environ["PATH"])

    fmu = request.getfixturevalue(which)
    unzip = tmp_path / "fmu"
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unzip)
    shutil.rmtree(unzip / "binaries")
    build_dir = tmp_path / "build"
    build_dir.mkdir()
    build_platform_binary(unzip, build_dir=build_dir, cmake_options={"CMAKE_COMPILE_WARNING_AS_ERROR:BOOL": "ON"},
                          all_warnings=True)
    assert list((unzip / "binaries").rglob("FiveBarPlant.so")), "no binary built"
    rebuilt = tmp_path / "rebuilt.fmu"
    create_zip_archive(str(rebuilt), str(unzip))
    a, b = _simulate(fmu), _simulate(rebuilt)
    assert np.hypot(a["x"][-1] - a["x"][0], a["y"][-1] - a["y"][0]) > 1e-3
    for key in ("x", "y", "kappa", "q11", "energy"):
        assert np.abs(a[key] - b[key]).max() < 1e-12, key
