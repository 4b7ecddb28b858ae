"""`fivebar build`: generate the model descriptions and C tables from the variable table, compile the FMUs
with CMake against the FMI headers that the installed fmpy ships (warnings are errors), and package
``build/fmu/<Model>.fmu`` (FMI 2.0) and ``build/fmu/fmi3/<Model>.fmu`` (FMI 3.0).

Each archive holds the Linux binary, the Windows binary when the MinGW-w64 cross compiler is on PATH,
``sources/`` (enough for an importer to compile it: FMI 2 ``<SourceFiles>``, FMI 3 ``buildDescription.xml``)
and ``documentation/index.html``. Incremental: unchanged inputs rebuild nothing and rewrite no archive.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

from fivebar.build_scripts import generate as gen
from fivebar.controller import locations
from fivebar.build_scripts.variables import FMUS

ROOT = locations.ROOT
FMU_SRC = locations.FMU_SRC
MINGW_CC = "x86_64-w64-mingw32-gcc"


@dataclass(frozen=True)
class BuildResult:
    """Where the artifacts of one build are."""

    fmus: dict[str, Path]  # "FiveBarPlant", "fmi3/FiveBarPlant" -> .fmu path
    core_library: Path
    bench_driver: Path | None
    cosim_library: Path | None  # the C co-simulation engine (ssp/cengine.py); POSIX only
    windows: bool  # Windows binaries included
    build_dir: Path


def fmi_include_dir() -> Path:
    """The FMI 2/3 headers of the installed fmpy."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi2Functions.h").is_file() or not (d / "fmi3Functions.h").is_file():
        raise FileNotFoundError(f"no FMI headers in {d} (is fmpy installed?)")
    return d


def cmake_executable() -> str:
    """cmake on PATH, else the one of the `cmake` package from the registry."""
    exe = shutil.which("cmake")
    if exe:
        return exe
    try:
        import cmake  # the PyPI package

        cand = Path(cmake.CMAKE_BIN_DIR) / ("cmake.exe" if os.name == "nt" else "cmake")
        if cand.is_file():
            return str(cand)
    except ImportError:
        pass
    raise FileNotFoundError("no cmake: install one on PATH or `pip install cmake`")


def mingw_available() -> bool:
    return shutil.which(MINGW_CC) is not None


def _run(cmd: list[str], quiet: bool) -> None:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        sys.stderr.write(res.stdout + res.stderr)
        raise RuntimeError(f"command failed ({res.returncode}): {' '.join(cmd)}")
    if not quiet and res.stdout.strip():
        print(res.stdout.strip())


def _cmake_build(cmake: str, build_dir: Path, model: str, gen_dir: Path, tools: bool, toolchain: Path | None,
                 jobs: int, quiet: bool) -> None:
    model_sources = ";".join((FMUS[model].model_source, *FMUS[model].extra_sources))
    args = [f"-DFMU_MODEL={model}", f"-DFMU_MODEL_SOURCES={model_sources}",
            f"-DFMU_GEN_DIR={gen_dir.as_posix()}", f"-DFMI_INCLUDE_DIR={fmi_include_dir().as_posix()}",
            f"-DFMU_BUILD_TOOLS={'ON' if tools else 'OFF'}", "-DCMAKE_BUILD_TYPE=Release"]
    if toolchain:
        args.append(f"-DCMAKE_TOOLCHAIN_FILE={toolchain.as_posix()}")
    stamp = build_dir / "fivebar-configure-args.txt"
    if not (build_dir / "CMakeCache.txt").is_file() or not stamp.is_file() or stamp.read_text() != "\n".join(args):
        build_dir.mkdir(parents=True, exist_ok=True)
        _run([cmake, "-S", str(FMU_SRC), "-B", str(build_dir), *args], quiet)
        stamp.write_text("\n".join(args))
    _run([cmake, "--build", str(build_dir), "--parallel", str(jobs)], quiet)


def _zip_bytes(files: dict[str, bytes]) -> bytes:
    """A deterministic zip (fixed timestamps, sorted), so identical inputs give identical archives."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, files[name])
    return buf.getvalue()


def _write_if_changed(path: Path, data: bytes) -> bool:
    if path.is_file() and path.read_bytes() == data:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return True


def package(model: str, fmi_version: int, gen_dir: Path, linux_bin: Path, windows_bin: Path | None,
            out: Path) -> bool:
    """Write one .fmu; returns whether the archive changed."""
    spec = FMUS[model]
    files: dict[str, bytes] = {
        "modelDescription.xml": (gen_dir / f"fmi{fmi_version}" / "modelDescription.xml").read_bytes(),
        "documentation/index.html": (gen_dir / "documentation" / "index.html").read_bytes(),
    }
    plat_linux, plat_win = ("linux64", "win64") if fmi_version == 2 else ("x86_64-linux", "x86_64-windows")
    files[f"binaries/{plat_linux}/{model}.so"] = linux_bin.read_bytes()
    if windows_bin is not None:
        files[f"binaries/{plat_win}/{model}.dll"] = windows_bin.read_bytes()
    for rel in gen.sources(spec, fmi_version):
        src = gen_dir / rel if rel in gen.GENERATED_SOURCES else FMU_SRC / rel
        files[f"sources/{rel}"] = src.read_bytes()
    for rel in (*gen.HEADERS, *spec.extra_headers):
        files[f"sources/{rel}"] = (FMU_SRC / rel).read_bytes()
    for rel in spec.resources:
        files[f"resources/{Path(rel).name}"] = (ROOT / rel).read_bytes()
    for rel in gen.GENERATED_HEADERS:
        files[f"sources/{rel}"] = (gen_dir / rel).read_bytes()
    if fmi_version == 3:
        files["sources/buildDescription.xml"] = (gen_dir / "fmi3" / "buildDescription.xml").read_bytes()
    return _write_if_changed(out, _zip_bytes(files))


def build(build_dir: Path | None = None, windows: bool | None = None, jobs: int | None = None,
          quiet: bool = True, models: list[str] | None = None) -> BuildResult:
    """Generate, compile and package every FMU; returns the artifact paths."""
    locations.require_sources()  # an installed fivebar ships its FMUs and has nothing to compile
    build_dir = Path(build_dir or locations.CHECKOUT_BUILD)
    cmake = cmake_executable()
    jobs = jobs or os.cpu_count() or 2
    windows = mingw_available() if windows is None else windows
    if windows and not mingw_available():
        raise FileNotFoundError(f"--windows: {MINGW_CC} is not on PATH")
    models = models or list(FMUS)
    fmus: dict[str, Path] = {}
    tools_dir = build_dir / "cmake" / models[0]
    for i, model in enumerate(models):
        gen_dir = gen.generate(model, build_dir / "gen" / model)
        linux_dir = build_dir / "cmake" / model
        _cmake_build(cmake, linux_dir, model, gen_dir, i == 0, None, jobs, quiet)
        win_dir = build_dir / "cmake-win64" / model
        if windows:
            _cmake_build(cmake, win_dir, model, gen_dir, False, FMU_SRC / "cmake" / "mingw-w64-x86_64.cmake",
                         jobs, quiet)
        for v in (2, 3):
            out = build_dir / "fmu" / (f"{model}.fmu" if v == 2 else f"fmi3/{model}.fmu")
            changed = package(model, v, gen_dir, linux_dir / f"fmi{v}" / f"{model}.so",
                              win_dir / f"fmi{v}" / f"{model}.dll" if windows else None, out)
            fmus[model if v == 2 else f"fmi3/{model}"] = out
            if not quiet or changed:
                print(f"{'wrote' if changed else 'up to date'}: {out.relative_to(build_dir.parent)}"
                      if out.is_relative_to(build_dir.parent) else str(out))
    core = tools_dir / "lib" / ("libfivebar_core.so" if sys.platform != "darwin" else "libfivebar_core.dylib")
    lib_dir = build_dir / "lib"
    lib_dir.mkdir(parents=True, exist_ok=True)
    _write_if_changed(lib_dir / core.name, core.read_bytes())
    bench = tools_dir / "bin" / "bench_driver"
    cosim = tools_dir / "lib" / core.name.replace("fivebar_core", "fivebar_cosim")
    if cosim.is_file():
        _write_if_changed(lib_dir / cosim.name, cosim.read_bytes())
    gwcycle = tools_dir / "lib" / core.name.replace("fivebar_core", "fivebar_gwcycle")  # the gateway's C cycle
    if gwcycle.is_file():
        _write_if_changed(lib_dir / gwcycle.name, gwcycle.read_bytes())
    return BuildResult(fmus, lib_dir / core.name, bench if bench.is_file() else None,
                       lib_dir / cosim.name if cosim.is_file() else None, windows, build_dir)


__all__ = ["build", "BuildResult", "package", "cmake_executable", "fmi_include_dir", "mingw_available",
           "add_arguments"]
