"""The wheel build step: compile the FMUs with `fivebar build`'s own function (the CMake build of fmu_src/) and
put them, the .ssp and the C libraries into the wheel under fivebar/build_scripts/artifacts/ (controller.locations
reads them there at run time). Everything else is in pyproject.toml.

setuptools rather than scikit-build-core: the FMU build is Python around CMake (it generates the
modelDescription and C tables from the variable table, packages deterministic .fmu archives with their
sources, builds the .ssp from them, cross-compiles win64 when MinGW is present); scikit-build-core would want
all of that inside CMake or run it twice. Here the wheel gets exactly what `fivebar build` makes.

An editable install (``make demo`` / ``make test``) builds nothing here: the developer's commands build into
build/ incrementally, as before.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import Distribution, setup
from setuptools.command.bdist_wheel import bdist_wheel
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent

# In a fresh interpreter (the project's modules import numpy, fmpy, ...; setuptools' process stays clean):
# build every FMU, then the .ssp from the FMI 2.0 ones; stdout is the build log.
# The fivebar namespace is mapped onto this tree's folders (pyproject's package-dir): the build's interpreter gets
# the same mapping by giving the namespace this folder as its path, so fivebar.plant is ./plant, as installed.
_BUILD = ("import sys, types; ns = types.ModuleType('fivebar'); ns.__path__ = [sys.argv[1]]; "
          "sys.modules['fivebar'] = ns; "
          "from fivebar.build_scripts.build import build; from fivebar.ssp.fmus import build_system_ssp; "
          "build(quiet=False); print(build_system_ssp())")


def build_artifacts(dest: Path) -> None:
    """`fivebar build` in this tree (a checkout: incremental; an unpacked sdist: from scratch), then its fmu/,
    ssp/ and lib/ copied into `dest` in build/'s layout."""
    subprocess.run([sys.executable, "-c", _BUILD, str(HERE)], cwd=HERE, check=True)
    if dest.exists():
        shutil.rmtree(dest)
    for name in ("fmu", "ssp"):
        shutil.copytree(HERE / "build" / name, dest / name, ignore=shutil.ignore_patterns("*.tmp"))
    (dest / "lib").mkdir()
    for lib in (HERE / "build" / "lib").glob("libfivebar_*"):  # the core, the C engine, the gateway's cycle
        shutil.copy2(lib, dest / "lib" / lib.name)


class BuildPyWithFmus(build_py):
    """build_py, plus the FMUs, the .ssp and the C libraries for a wheel (not for an editable install)."""

    def run(self) -> None:
        super().run()
        if not self.editable_mode:
            build_artifacts(Path(self.build_lib) / "fivebar" / "build_scripts" / "artifacts")


class NativeDistribution(Distribution):
    """The wheel carries native code (the FMUs' binaries, the C engine): a platform wheel, installed at the root
    of site-packages (platlib)."""

    def has_ext_modules(self) -> bool:
        return True


class PlatformWheel(bdist_wheel):
    """No Python extension inside: any Python 3 on this platform (py3-none-<platform>)."""

    def get_tag(self) -> tuple[str, str, str]:
        return "py3", "none", super().get_tag()[2]


# setuptools' own build tree out of the way of ours: its default build/lib is where `fivebar build` puts the C
# libraries (build/lib/libfivebar_core.so, ...)
setup(distclass=NativeDistribution, cmdclass={"build_py": BuildPyWithFmus, "bdist_wheel": PlatformWheel},
      options={"build": {"build_base": "build/setuptools"}})
