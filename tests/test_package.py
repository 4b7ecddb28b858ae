"""The installable package (issue 28): one version everywhere, a wheel that carries the FMUs, the .ssp, the C
libraries and every data file, and (slow) that wheel installed offline into a fresh venv runs `fivebar` from an
empty folder without writing into site-packages.

The wheel is built from this checkout without build isolation (the backend and the FMU build's requirements
are in the test environment: the `test` extra), so no index is needed; its FMU build is `fivebar build`'s,
incremental on build/.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from importlib import metadata
from dataclasses import dataclass
from pathlib import Path

import pytest

from fivebar.controller import locations
from fivebar.build_scripts.version import GENERATION_TOOL, VERSION

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("plant", "controller", "ssp", "build_scripts")
FMUS = ("FiveBarPlant", "FiveBarController")
NAMESPACE = "fivebar"  # the one import name the wheel installs (pyproject package-dir: fivebar.plant is plant/)
ARTIFACTS = f"{NAMESPACE}/build_scripts/artifacts"  # where setup.py puts them; controller.locations.SHIPPED


def _python_build(out: Path, *what: str) -> Path:
    """`python -m build <what> --no-isolation` of this checkout into `out`; the one artifact it wrote."""
    res = subprocess.run([sys.executable, "-m", "build", *what, "--no-isolation", "--outdir", str(out), str(REPO)],
                         capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    (made,) = out.iterdir()
    return made


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    return _python_build(tmp_path_factory.mktemp("wheel"), "--wheel")


@pytest.fixture(scope="module")
def sdist(tmp_path_factory) -> Path:
    return _python_build(tmp_path_factory.mktemp("sdist"), "--sdist")


def _ssd_root(ssp: Path) -> ET.Element:
    with zipfile.ZipFile(ssp) as z:
        return ET.fromstring(z.read("SystemStructure.ssd"))


# ---------------------------------------------------------------------------------------------- one version

def test_the_package_metadata_the_fmus_the_ssp_and_the_cli_carry_one_version(fmu_build, tmp_path):
    """build_scripts/version.py is the only place the number is written: the installed metadata, both FMUs'
    modelDescription (FMI 2 and 3: version, generationTool), the .ssp's SSD (fileversion, generationTool) and
    `fivebar --version` all say it."""
    from fmpy import read_model_description

    from fivebar.ssp.fmus import build_system_ssp
    assert metadata.version("fivebar-fmi") == VERSION
    assert VERSION in GENERATION_TOOL
    for key, path in fmu_build.fmus.items():
        md = read_model_description(str(path), validate=False)
        assert (md.version, md.generationTool) == (VERSION, GENERATION_TOOL), key
    ssd = _ssd_root(build_system_ssp(tmp_path / "system.ssp"))
    assert (ssd.get("fileversion"), ssd.get("generationTool")) == (VERSION, GENERATION_TOOL)
    res = subprocess.run([sys.executable, "-m", "fivebar.ssp.cli", "--version"], capture_output=True, text=True, timeout=120)
    assert (res.returncode, res.stdout.strip()) == (0, f"fivebar {VERSION}"), res.stderr


def test_the_version_is_written_in_one_place():
    """pyproject.toml reads the version from build_scripts/version.py; no other file of the project spells it."""
    pyproject = (REPO / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in pyproject and 'attr = "fivebar.build_scripts.version.VERSION"' in pyproject
    literal = re.compile(r"""\bVERSION\s*=\s*["']\d""")
    hits = [str(p.relative_to(REPO)) for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")
            if literal.search(p.read_text())]
    assert hits == ["build_scripts/version.py"]


# ---------------------------------------------------------------------------------------------- the wheel

def test_the_wheel_is_tagged_for_this_platform_and_any_python3(wheel):
    """Native code inside (FMU binaries, the C engine), no Python extension: py3-none-<platform>."""
    assert re.fullmatch(rf"fivebar_fmi-{re.escape(VERSION)}-py3-none-linux_x86_64\.whl", wheel.name), wheel.name


def test_the_wheel_carries_both_fmus_in_fmi2_and_fmi3_and_fmpy_validates_them(wheel, tmp_path):
    """Each FMU of the wheel validates with fmpy, has the Linux binary, and the Windows one when MinGW-w64 is
    here (the wheel build cross-compiles it as `fivebar build` does)."""
    from fmpy.validation import validate_fmu

    from fivebar.build_scripts.build import mingw_available
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for model in FMUS:
            for sub, linux, win in (("", "linux64", "win64"), ("fmi3/", "x86_64-linux", "x86_64-windows")):
                member = f"{ARTIFACTS}/fmu/{sub}{model}.fmu"
                assert member in names
                fmu = tmp_path / sub.strip("/") / f"{model}.fmu"
                fmu.parent.mkdir(exist_ok=True)
                fmu.write_bytes(z.read(member))
                assert validate_fmu(str(fmu)) == [], member
                with zipfile.ZipFile(fmu) as f:
                    inside = set(f.namelist())
                assert f"binaries/{linux}/{model}.so" in inside
                assert (f"binaries/{win}/{model}.dll" in inside) == mingw_available(), member


def test_the_wheel_carries_the_ssp_and_the_c_libraries(wheel):
    """The .ssp (its two FMUs inside) and the C libraries the commands load (the C engine, the gateway's
    cycle): a command of the installed package compiles nothing."""
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        ssp = z.read(f"{ARTIFACTS}/ssp/FiveBarCrossing.ssp")
    assert {f"{ARTIFACTS}/lib/libfivebar_core.so", f"{ARTIFACTS}/lib/libfivebar_cosim.so",
            f"{ARTIFACTS}/lib/libfivebar_gwcycle.so"} <= names
    import io
    with zipfile.ZipFile(io.BytesIO(ssp)) as s:
        assert {"SystemStructure.ssd", "resources/FiveBarPlant.fmu", "resources/FiveBarController.fmu"} <= set(
            s.namelist())


def test_the_wheel_carries_every_data_file_of_the_packages(wheel):
    """Every file git tracks under a package that is not Python source (parameter sets, trajectories, gateway
    configurations, templates) is in the wheel at the same place."""
    tracked = subprocess.run(["git", "ls-files", *PACKAGES], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    data = {p for p in tracked if not p.endswith(".py")}
    assert data, "no data file found: the check would pass on nothing"
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert sorted({f"{NAMESPACE}/{p}" for p in data} - names) == []


def test_the_wheel_holds_the_packages_and_no_sources_tests_or_build_tree(wheel):
    """Top level: the `fivebar` namespace and the metadata, nothing named plant, controller, ssp or build_scripts
    (PyPI has packages of those names); inside the namespace the four packages and no __init__.py of its own (a
    PEP 420 namespace); no C sources, tests or build/ (the FMUs carry their own sources/)."""
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {NAMESPACE, f"fivebar_fmi-{VERSION}.dist-info"}
    assert {n.split("/")[1] for n in names if n.startswith(f"{NAMESPACE}/") and n.count("/") > 1} == set(PACKAGES)
    assert f"{NAMESPACE}/__init__.py" not in names


def test_the_sdist_carries_the_c_sources_and_the_build_step(sdist):
    """pip builds the wheel from the sdist: it needs fmu_src/ (CMake, the C layers, the MinGW toolchain file)
    and setup.py."""
    import tarfile
    with tarfile.open(sdist) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    tracked = subprocess.run(["git", "ls-files", "fmu_src"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    assert tracked and sorted(set(tracked) - names) == []
    assert {"setup.py", "pyproject.toml", "build_scripts/version.py"} <= names


def test_a_checkout_builds_into_and_reads_from_its_build_folder(fmu_build):
    """The editable developer install (make demo / make test) keeps build/ at the checkout's root: where
    `fivebar build` writes is where every runner reads (ssp.system, the C engine, the gateway)."""
    from fivebar.controller.gateway import backends, ccycle_lib
    from fivebar.ssp import cengine, system
    assert locations.source_checkout() and locations.artifacts_dir() == REPO / "build"
    assert fmu_build.build_dir == REPO / "build"  # build() with no folder given, as `fivebar build`
    assert system.FMU_DIR == REPO / "build" / "fmu" and system.SSP_PATH.parent == REPO / "build" / "ssp"
    assert backends.DEFAULT_PLANT_FMU.parent == system.FMU_DIR
    assert cengine.library_path().parent == ccycle_lib.library_path().parent == REPO / "build" / "lib"


def test_an_installed_fivebar_refuses_to_compile_with_the_reason(monkeypatch, tmp_path):
    """Without fmu_src/ beside the packages (site-packages), `fivebar build` says where the shipped FMUs are
    instead of failing in CMake (the error of issue 28)."""
    from fivebar.build_scripts import build
    monkeypatch.setattr(locations, "FMU_SRC", tmp_path / "fmu_src")
    with pytest.raises(locations.NoSources, match="fmu_src/ of a source checkout.*ships its FMUs prebuilt in"):
        build.build(tmp_path / "build")
    assert not (tmp_path / "build").exists()


def test_an_installed_fivebar_refuses_to_rewrite_its_shipped_trajectories(monkeypatch, tmp_path):
    """`fivebar plan --write-defaults` rewrites controller/data/: in site-packages it refuses, writing nothing."""
    from fivebar.ssp.cli import plan as plan_cli
    monkeypatch.setattr(locations, "FMU_SRC", tmp_path / "fmu_src")
    monkeypatch.setattr(plan_cli, "write_defaults", lambda plot=False: pytest.fail("it wrote the defaults"))
    args = plan_cli_args(plan_cli, ["--write-defaults", "--no-plot"])
    with pytest.raises(locations.NoSources, match="--write-defaults rewrites controller/data/"):
        plan_cli.run(args)


def plan_cli_args(plan_cli, argv: list[str]):
    import argparse
    parser = argparse.ArgumentParser()
    plan_cli.add_arguments(parser)
    return parser.parse_args(argv)


# ---------------------------------------------------------------------------------------------- installed

def _tree(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob("*") if p.is_file()}


@dataclass
class FreshVenv:
    """A venv made for this module: its python, fivebar, site-packages, and the wheelhouse it installs from."""

    python: Path
    fivebar: Path
    site: Path
    house: Path

    def pip_install(self, *argv: str) -> None:
        subprocess.run([str(self.python), "-m", "pip", "install", "-q", "--no-index", "--find-links",
                        str(self.house), *argv], check=True, timeout=1800)

    def run_in(self, work: Path, *argv: str) -> str:
        """`fivebar argv` in `work` with PATH = the venv's bin/ alone (no compiler or CMake within reach)."""
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
        env["PATH"] = str(self.fivebar.parent)
        res = subprocess.run([str(self.fivebar), *argv], cwd=work, env=env, capture_output=True, text=True,
                             timeout=1800)
        assert res.returncode == 0, (argv, res.stdout[-2000:] + res.stderr[-2000:])
        return res.stdout


@pytest.fixture(scope="module")
def fresh_venv(wheel, tmp_path_factory):
    """A venv with the wheel installed offline: its dependencies from a wheelhouse that pip download fills with
    the versions installed here (pip's cache), then --no-index. Removed at the end: it is over 1 GB."""
    import shutil
    root = tmp_path_factory.mktemp("fresh")
    try:
        pins = root / "constraints.txt"
        pins.write_text(subprocess.run([sys.executable, "-m", "pip", "freeze", "--exclude-editable"],
                                       capture_output=True, text=True, check=True).stdout)
        house = root / "wheelhouse"
        # setuptools too: the sdist's test builds the wheel in this venv, without isolation
        subprocess.run([sys.executable, "-m", "pip", "download", "-q", "-d", str(house), "-c", str(pins),
                        "--only-binary=:all:", str(wheel), "setuptools>=70.1"], check=True, timeout=1800)
        subprocess.run([sys.executable, "-m", "venv", str(root / "venv")], check=True, timeout=600)
        py = root / "venv" / "bin" / "python"
        site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                   capture_output=True, text=True, check=True).stdout.strip())
        venv = FreshVenv(py, root / "venv" / "bin" / "fivebar", site, house)
        venv.pip_install(str(wheel))
        yield venv
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.slow
def test_the_wheel_installed_offline_in_a_fresh_venv_runs_every_command_from_an_empty_folder(fresh_venv, tmp_path):
    """From an empty folder `fivebar simulate --json` crosses, and campaign, plan, hil --sim and demo pass,
    their results in that folder; site-packages stays byte for byte what pip installed."""
    before = _tree(fresh_venv.site)
    work = tmp_path / "empty"
    work.mkdir()
    assert json.loads(fresh_venv.run_in(work, "simulate", "--json"))["crossed"] is True
    assert {"simulate.csv", "simulate.npz"} <= {p.name for p in (work / "results").iterdir()}
    assert fresh_venv.run_in(work, "--version").strip() == f"fivebar {VERSION}"
    # the other commands of issue 28 at a small size, each writing into the folder it runs in
    fresh_venv.run_in(work, "campaign", "--runs", "2", "--serial", "--json")
    assert (work / "results" / "campaign" / "runs.csv").is_file()
    fresh_venv.run_in(work, "plan", "--no-plot", "--out", "plan.csv", "--json")
    assert (work / "plan.csv").is_file()
    assert json.loads(fresh_venv.run_in(work, "hil", "--config", "cia402_sim", "--sim", "cia402", "--json"))[
        "faults"] == []
    fresh_venv.run_in(work, "demo")
    assert (work / "results" / "index.html").is_file()
    assert _tree(fresh_venv.site) == before
    for name in PACKAGES:  # one import namespace: the project's folders are not top-level modules once installed
        res = subprocess.run([str(fresh_venv.python), "-c", f"import {name}"], cwd=work, capture_output=True, text=True)
        assert res.returncode != 0 and f"No module named '{name}'" in res.stderr, (name, res.stderr)
    res = subprocess.run([str(fresh_venv.python), "-c", "import fivebar.plant, fivebar.ssp.cli"], cwd=work,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.slow
def test_the_sdist_installed_offline_builds_its_fmus_and_crosses_from_an_empty_folder(fresh_venv, sdist, tmp_path):
    """pip turns the sdist into a wheel (fmu_src/ compiled from scratch, a compiler on the builder's PATH),
    replacing the installed one; that fivebar crosses from an empty folder without touching site-packages."""
    fresh_venv.pip_install("setuptools>=70.1")  # the backend, from the wheelhouse (venv's own is older)
    fresh_venv.pip_install("--force-reinstall", "--no-deps", "--no-build-isolation", str(sdist))
    md = subprocess.run([str(fresh_venv.python), "-c", "from fivebar.controller import locations as l; "
                         "print(l.source_checkout(), l.artifacts_dir())"], cwd=tmp_path, capture_output=True,
                        text=True, check=True)  # not from the checkout: python -c imports from its folder first
    assert md.stdout.split() == ["False", str(fresh_venv.site / NAMESPACE / "build_scripts" / "artifacts")]
    before = _tree(fresh_venv.site)
    work = tmp_path / "empty"
    work.mkdir()
    assert json.loads(fresh_venv.run_in(work, "simulate", "--json"))["crossed"] is True
    assert _tree(fresh_venv.site) == before
