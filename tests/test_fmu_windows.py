"""The Windows binaries (MinGW-w64 cross build) export every FMI function unprefixed and need no DLL beyond
the system's, and under Wine step as the Linux binaries do. Skipped, with the reason, where no cross compiler
(or no Wine) is present (.ci/run installs both)."""

from __future__ import annotations

import re
import struct
import zipfile

import pytest

from fivebar.build_scripts.build import MINGW_CC, fmi_include_dir, mingw_available

pytestmark = pytest.mark.skipif(not mingw_available(),
                                reason=f"{MINGW_CC} not on PATH: no Windows binary to check "
                                       "(apt-get install gcc-mingw-w64-x86-64; .ci/run does)")


def pe_exports_and_imports(data: bytes) -> tuple[set[str], set[str]]:
    """Exported names and imported DLL names of a PE32+ image (a minimal reader, no dependency)."""
    pe = struct.unpack_from("<I", data, 0x3C)[0]
    assert data[pe:pe + 4] == b"PE\0\0", "not a PE image"
    n_sections, opt_size = struct.unpack_from("<H", data, pe + 6)[0], struct.unpack_from("<H", data, pe + 20)[0]
    opt = pe + 24
    assert struct.unpack_from("<H", data, opt)[0] == 0x20B, "not PE32+ (64-bit)"
    exp_rva, _ = struct.unpack_from("<II", data, opt + 112)
    imp_rva, _ = struct.unpack_from("<II", data, opt + 120)
    sections = []
    for k in range(n_sections):
        off = opt + opt_size + 40 * k
        vsize, va, rsize, raw = struct.unpack_from("<IIII", data, off + 8)
        sections.append((va, max(vsize, rsize), raw))

    def at(rva: int) -> int:
        for va, size, raw in sections:
            if va <= rva < va + size:
                return raw + rva - va
        raise ValueError(f"RVA {rva:#x} in no section")

    def cstr(rva: int) -> str:
        o = at(rva)
        return data[o:data.index(b"\0", o)].decode()

    exports = set()
    if exp_rva:
        e = at(exp_rva)
        n_names, names_rva = struct.unpack_from("<I", data, e + 24)[0], struct.unpack_from("<I", data, e + 32)[0]
        exports = {cstr(struct.unpack_from("<I", data, at(names_rva) + 4 * i)[0]) for i in range(n_names)}
    imports = set()
    if imp_rva:
        d = at(imp_rva)
        while True:
            name_rva = struct.unpack_from("<I", data, d + 12)[0]
            if name_rva == 0:
                break
            imports.add(cstr(name_rva).lower())
            d += 20
    return exports, imports


def fmi_function_names(version: int) -> set[str]:
    text = (fmi_include_dir() / f"fmi{version}Functions.h").read_text()
    return set(re.findall(rf"FMI{version}_Export\s+fmi{version}\w+TYPE\s+(fmi{version}\w+);", text))


@pytest.mark.parametrize("which,plat,version", [("plant_fmu2", "win64", 2), ("plant_fmu3", "x86_64-windows", 3)])
def test_windows_dll_exports_every_fmi_function(request, which, plat, version):
    with zipfile.ZipFile(request.getfixturevalue(which)) as zf:
        name = f"binaries/{plat}/FiveBarPlant.dll"
        assert name in zf.namelist()
        exports, imports = pe_exports_and_imports(zf.read(name))
    expected = fmi_function_names(version)
    assert len(expected) > 40
    assert expected <= exports, sorted(expected - exports)
    # only FMI functions are exported, and nothing beyond the system DLLs is needed
    assert all(e.startswith(f"fmi{version}") for e in exports), sorted(exports)
    assert imports <= {"kernel32.dll", "msvcrt.dll"}, imports


# ---------------------------------------------------------------------------------------------- under Wine
# The same loader (fmu_src/tools/fmu_replay.c) compiled for both platforms steps each FMU's Linux binary and its
# Windows binary (under Wine) through the same 1000 recorded inputs of the shipped closed loop: the plant through
# the controller's torques, the controller through the plant's measurements.

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from fivebar.build_scripts.build import FMU_SRC

WINE = shutil.which("wine64") or shutil.which("wine")
N_STEPS, STEP = 1000, 1e-3
TOL = 1e-9  # m, N m: round-off of two compilers and C runtimes (libm, msvcrt) over 1000 steps


@pytest.fixture(scope="module")
def replay_loaders(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    inc = fmi_include_dir()
    src = FMU_SRC / "tools" / "fmu_replay.c"
    linux, win = d / "fmu_replay", d / "fmu_replay.exe"
    for cc, out, libs in (("cc", linux, ["-ldl"]), (MINGW_CC, win, [])):
        r = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-I", str(inc), str(src), "-o", str(out), *libs],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    return linux, win


@pytest.fixture(scope="module")
def recorded_loop(fmu_build):
    """1000 steps of the shipped closed loop (the FMUs' default parameters) through the C engine."""
    from fivebar.ssp.cengine import CEngine
    with CEngine(parameters={}) as c:
        return c.run(N_STEPS * STEP, STEP)


def _unpack(fmu: Path, d: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(d)
    return d


def _uri(path: Path, windows: bool) -> str:
    return ("file:///Z:" if windows else "file://") + path.as_posix()


def _win(path: Path) -> str:
    return "Z:" + str(path).replace("/", "\\")


def _replay(loader: Path, unzip: Path, model: str, md, ins: list[str], outs: list[str], inputs: np.ndarray,
            windows: bool, env: dict) -> np.ndarray:
    vr = {v.name: v.valueReference for v in md.modelVariables}
    table = unzip / "inputs.txt"
    np.savetxt(table, inputs, fmt="%.17g")
    binary = unzip / "binaries" / ("win64" if windows else "linux64") / (model + (".dll" if windows else ".so"))
    args = [(_win(binary) if windows else str(binary)), md.guid, _uri(unzip / "resources", windows), repr(STEP),
            str(N_STEPS), ",".join(str(vr[n]) for n in ins), ",".join(str(vr[n]) for n in outs),
            _win(table) if windows else str(table)]
    cmd = ([WINE, str(loader)] if windows else [str(loader)]) + args
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, (cmd, r.stderr[-3000:])
    rows = np.loadtxt(r.stdout.splitlines(), ndmin=2)
    assert rows.shape == (N_STEPS, len(outs)), (rows.shape, r.stderr[-2000:])
    return rows


@pytest.fixture(scope="module")
def wine_env(tmp_path_factory):
    """A private WINEPREFIX (its temp files inside it), its wineserver stopped, then the prefix and the server's
    socket folder (/tmp/.wine-UID/server-DEV-INODE of the prefix) removed."""
    if WINE is None:
        pytest.skip("no wine on PATH: the Windows binaries are not run (apt-get install wine wine64; .ci/run does)")
    prefix = tmp_path_factory.mktemp("wineprefix")
    (prefix / "tmp").mkdir()
    env = {**os.environ, "WINEPREFIX": str(prefix), "WINEDEBUG": "-all", "WINEDLLOVERRIDES": "mscoree,mshtml=",
           "TMPDIR": str(prefix / "tmp")}
    st = prefix.stat()
    server_dir = Path(f"/tmp/.wine-{os.getuid()}") / f"server-{st.st_dev:x}-{st.st_ino:x}"
    yield env
    server = shutil.which("wineserver") or "/usr/lib/wine/wineserver64"
    subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60)
    subprocess.run([server, "-w"], env=env, capture_output=True, timeout=60)
    shutil.rmtree(prefix, ignore_errors=True)
    shutil.rmtree(server_dir, ignore_errors=True)
    try:
        server_dir.parent.rmdir()  # only when no other Wine user left a server there
    except OSError:
        pass


@pytest.mark.parametrize("model", ["FiveBarPlant", "FiveBarController"])
def test_the_windows_binary_under_wine_steps_as_the_linux_binary(model, request, replay_loaders, recorded_loop,
                                                                 wine_env, tmp_path):
    from fmpy import read_model_description
    from fivebar.ssp import system
    fmu = request.getfixturevalue("plant_fmu2" if model == "FiveBarPlant" else "controller_fmu2")
    md = read_model_description(str(fmu))
    reals = {v.name for v in md.modelVariables if v.type == "Real"}
    rec = recorded_loop
    me, other = (system.PLANT, system.CONTROLLER) if model == "FiveBarPlant" else (system.CONTROLLER, system.PLANT)
    conns = [(src, dst) for sc, src, dc, dst in system.CONNECTIONS if sc == other and dc == me and dst in reals]
    ins = [dst for _, dst in conns]
    # row k: what the engine gave this FMU at step k (plant: tau_k; controller: the plant's outputs at t_k)
    inputs = np.column_stack([rec[f"{other}.{src}"] for src, _ in conns])
    outs = ["x", "y", "q11", "q21"] if me == system.PLANT else ["tau1", "tau2", "x_est", "y_est"]
    unzip = _unpack(fmu, tmp_path / "fmu")
    linux_loader, win_loader = replay_loaders
    lin = _replay(linux_loader, unzip, model, md, ins, outs, inputs, False, os.environ.copy())
    win = _replay(win_loader, unzip, model, md, ins, outs, inputs, True, wine_env)
    # the loader reproduces the engine's own run (the same Linux binary, the same inputs)
    if me == system.PLANT:
        engine = np.column_stack([rec[f"{me}.{n}"][1:] for n in outs])  # after step k: row k + 1
        assert np.max(np.abs(lin[:-1] - engine)) <= 1e-12
    else:
        engine = np.column_stack([rec[f"{me}.{n}"] for n in outs])  # computed in step k
        assert np.max(np.abs(lin - engine)) <= 1e-12
    diff = float(np.max(np.abs(win - lin)))
    print(f"{model}: Windows binary under Wine vs Linux over {N_STEPS} steps: max |diff| {diff:.3g}")
    assert diff <= TOL, diff
    assert float(np.max(np.abs(lin[:, :2]))) > 0  # the run moved (not two zero tables)
