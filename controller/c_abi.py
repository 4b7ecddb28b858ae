"""The C libraries' ABI checked against their ctypes mirrors, field by field: each library exports a layout table
of (structure, field, offset, size) rows (gw_layout in fmu_src/gateway/gw_cycle.c, fbc_layout in
fmu_src/tools/cosim_driver.c), read here and compared with the ctypes.Structure that mirrors it in Python, so a
field added, moved or resized on one side is an error at load, never a silent wrong number."""

from __future__ import annotations

import ctypes


def layout_mismatches(layout: dict[str, dict[str | None, tuple[int, int]]],
                      mirrors: dict[str, type[ctypes.Structure]]) -> list[str]:
    """Where ctypes mirrors differ from a C library's layout ({structure: {field or None (its size): (offset,
    size)}}): a field missing on either side, at another offset, of another size; a structure of another size."""
    out = []
    for name, cls in mirrors.items():
        c_fields = layout.get(name)
        if c_fields is None:
            out.append(f"{name}: not in the library's layout")
            continue
        py = {f[0]: (getattr(cls, f[0]).offset, getattr(cls, f[0]).size) for f in cls._fields_}
        py[None] = (0, ctypes.sizeof(cls))
        for field in sorted(set(c_fields) | set(py), key=lambda f: (f is not None, f or "")):
            what = f"{name}.{field}" if field else f"sizeof({name})"
            if field not in py:
                out.append(f"{what} is in C, not in the ctypes mirror")
            elif field not in c_fields:
                out.append(f"{what} is in the ctypes mirror, not in C")
            elif c_fields[field] != py[field]:
                (co, cs), (po, ps) = c_fields[field], py[field]
                out.append(f"{what}: C offset {co} size {cs}, ctypes offset {po} size {ps}" if field else
                           f"{what}: C {cs} bytes, ctypes {ps}")
    return out


def read_layout(fn) -> dict[str, dict[str | None, tuple[int, int]]]:
    """A library's ABI table: fn(i, &structure, &field, &offset, &size) for i = 0, 1, ... until it returns 0."""
    out: dict[str, dict[str | None, tuple[int, int]]] = {}
    st, fd = ctypes.c_char_p(), ctypes.c_char_p()
    off, size = ctypes.c_long(), ctypes.c_long()
    i = 0
    while fn(i, ctypes.byref(st), ctypes.byref(fd), ctypes.byref(off), ctypes.byref(size)):
        out.setdefault(st.value.decode(), {})[fd.value.decode() if fd.value else None] = (off.value, size.value)
        i += 1
    return out
