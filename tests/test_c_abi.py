"""The ctypes mirrors of the two C libraries the Python layer drives (the C co-simulation engine, the gateway's
real-time cycle) equal the libraries' own layout tables field by field, and a mirror that drifts is named."""

from __future__ import annotations

import ctypes

import pytest

from fivebar.controller import c_abi


def _engine_layout():
    from fivebar.ssp import cengine
    lib = cengine._library()  # loads only when every mirror matches
    return c_abi.read_layout(lib.fbc_layout), cengine.MIRRORS


def _cycle_layout():
    from fivebar.controller.gateway import ccycle_lib
    lib = ccycle_lib.library()
    return c_abi.read_layout(lib.gw_layout), ccycle_lib.MIRRORS


@pytest.mark.parametrize("which", [_engine_layout, _cycle_layout], ids=["cosim_driver", "gw_cycle"])
def test_the_mirrors_equal_the_librarys_layout_table(fmu_build, which):
    layout, mirrors = which()
    assert set(mirrors) <= set(layout)
    assert c_abi.layout_mismatches(layout, mirrors) == []
    for name, cls in mirrors.items():  # every field of C is mirrored, nothing more
        assert set(layout[name]) - {None} == {f[0] for f in cls._fields_}, name


def test_a_drifted_mirror_is_named_field_by_field(fmu_build):
    layout, mirrors = _engine_layout()
    good = mirrors["FbcParam"]
    fields = list(good._fields_)
    swapped = type("Swapped", (ctypes.Structure,), {"_fields_": [fields[1], fields[0]] + fields[2:]})
    missing = type("Missing", (ctypes.Structure,), {"_fields_": fields[:-1]})
    wider = type("Wider", (ctypes.Structure,), {"_fields_": fields[:4] + [("integer", ctypes.c_long)] + fields[5:]})
    assert c_abi.layout_mismatches(layout, {"FbcParam": swapped}) == [
        "FbcParam.comp: C offset 0 size 4, ctypes offset 4 size 4", "FbcParam.type: C offset 4 size 4, ctypes offset 0 size 4"]
    assert "FbcParam.string is in C, not in the ctypes mirror" in c_abi.layout_mismatches(layout, {"FbcParam": missing})
    bad = c_abi.layout_mismatches(layout, {"FbcParam": wider})
    assert any(b.startswith("FbcParam.integer: C offset") for b in bad), bad
    assert c_abi.layout_mismatches(layout, {"NoSuch": good}) == ["NoSuch: not in the library's layout"]
