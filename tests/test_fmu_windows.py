"""The Windows binaries (MinGW-w64 cross build) export every FMI function unprefixed and need no DLL beyond
the system's. Skipped, with the reason, where no cross compiler is present (.ci/run installs it)."""

from __future__ import annotations

import re
import struct
import zipfile

import pytest

from build_scripts.build import MINGW_CC, fmi_include_dir, mingw_available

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
