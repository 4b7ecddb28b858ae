"""Temporary folders that belong to an object: gone when it closes, when it is collected, or when the process
ends, whichever comes first.

Every folder the project makes for its own use (unzipped FMUs, through controller.fmu_instance.Unpacked; an
extracted .ssp, a study's work files) is named ``fivebar-<kind>-*`` and made here, so that nothing is left in the
temp folder or /dev/shm by a run whose owner was never closed (a campaign worker's reused engine, a script that forgot ``close()``). ``close()`` may
still remove the folder early; the finalizer then finds nothing to do.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from multiprocessing.util import Finalize
from pathlib import Path

PREFIX = "fivebar-"



def ram_dir() -> Path:
    """A RAM disk where there is one: unzipping there costs less than the run. FIVEBAR_RAM_DIR moves it (the
    suite points it, and TMPDIR, at folders of its own)."""
    return Path(os.environ.get("FIVEBAR_RAM_DIR", "/dev/shm"))

_OWNED: list = []  # every Finalize made here, for release_all


def owned_dir(owner: object, kind: str, ram: bool = False) -> Path:
    """A new folder ``fivebar-<kind>-*`` (in ram_dir() if `ram` and it exists, else the temp folder), removed
    when `owner` is garbage collected or the interpreter exits."""
    return own(owner, new_dir(kind, ram))


def new_dir(kind: str, ram: bool = False) -> Path:
    """A new folder ``fivebar-<kind>-*`` with no owner yet (give it one with own() once the owner exists; until
    then the caller removes it if it fails)."""
    base = ram_dir() if ram and ram_dir().is_dir() else None
    return Path(tempfile.mkdtemp(prefix=f"{PREFIX}{kind}-", dir=base))


def own(owner: object, path: str | Path) -> Path:
    """`path` removed when `owner` is garbage collected or the process ends.

    multiprocessing's finalizer rather than weakref.finalize: it also runs when a worker process of a pool or a
    dask nanny ends (those leave through os._exit, which skips atexit), and only in the process that made the
    folder (a forked child inherits the registry and must not remove its parent's folders)."""
    if len(_OWNED) > 256:  # a long-lived process makes many: keep only those whose owner is alive
        _OWNED[:] = [f for f in _OWNED if f.still_active()]
    _OWNED.append(Finalize(owner, shutil.rmtree, args=(str(path), True), exitpriority=0))
    return Path(path)


def release_all() -> None:
    """Remove now every folder still owned (what the end of the process would do; the suite calls it before its
    end-of-session check, so that what remains there is a folder nobody owned)."""
    while _OWNED:
        _OWNED.pop()()  # a Finalize already run (its owner collected) does nothing


__all__ = ["owned_dir", "new_dir", "own", "release_all", "PREFIX", "ram_dir"]
