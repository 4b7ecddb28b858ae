"""The C engine's unpacked FMUs, kept between commands (issue 27: a scenario's set-up was half its run).

Each FMU archive is unpacked once, as ``controller.fmu_instance.Unpacked(minimal=True)`` unpacks it (its model
description, this platform's binary, resources/), into a folder named by the archive's SHA-256; each .ssp is read
once (``ssp.ssp_builder.read_ssp``: the SSD validated, its parameter sets read) into a small JSON file under the
.ssp's SHA-256 that names its components' archives by their hashes. An engine on the same bytes then hashes the
file and opens the folders as they are: no unzip, no SSD or SSV read, one model-description read per FMU.

Where: ``$FIVEBAR_CACHE_DIR``, else build/cache/ of a source checkout (``controller.locations.cache_dir``: it goes
with `make clean`), never the temp folder or the RAM disk (a command leaves nothing there). An installed fivebar
(site-packages is not written) and ``FIVEBAR_CACHE_DIR=off`` have none: each engine unpacks into folders of its
own, removed when it closes. The cache is not used either (the same fallback, said once in the log) when its
folder cannot be made or written, or is not this user's alone (its binaries are loaded into the process).

Safe to share between processes: an entry is made in a folder of its own and renamed into place whole (another
process sees it complete or not at all; of two that race, the first stays and the second's is removed); an entry
is never changed once in place; one that is incomplete or of another format is made again; each use touches it,
and after a new entry at most ``KEEP`` of each kind stay, the least recently used going first, never one used in
the last ``GRACE_S`` seconds (an engine touches its entries at each run: one in use is never removed).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

ENV = "FIVEBAR_CACHE_DIR"
OFF = ("off", "")
FORMAT = 1  # an entry's layout; entries of another format are made again
KEEP = 8  # entries of each kind (FMUs, .ssp files) kept after a new one is made
GRACE_S = 3600.0  # an entry used this recently is never removed (an engine touches its entries at each run)
_MARK = "entry.json"  # the last file written into an FMU entry before it is renamed into place
_log = logging.getLogger(__name__)
_warned: set[str] = set()


def root() -> Path | None:
    """The cache folder (made, this user's alone), or None when the cache is off or cannot be used."""
    value = os.environ.get(ENV)
    if value is not None and value.strip().lower() in OFF:
        return None
    if value:
        path = Path(value).expanduser()
    else:
        from fivebar.controller.locations import cache_dir
        path = cache_dir()
        if path is None:  # an installed fivebar: nothing written beside its packages
            return None
    try:
        path.mkdir(parents=True, exist_ok=True, mode=0o700)
        st = path.stat()
        if st.st_uid != os.getuid() or st.st_mode & 0o022:
            raise PermissionError(f"{path} is not this user's alone (owner {st.st_uid}, mode {st.st_mode & 0o777:o})")
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(f"{path} is not writable")
    except OSError as exc:
        if str(path) not in _warned:
            _warned.add(str(path))
            _log.warning("the C engine's FMU cache is not used (%s): each engine unpacks its FMUs itself", exc)
        return None
    return path


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _platform() -> str:
    from fmpy import platform
    return platform


def touch(path: Path) -> None:
    """Mark an entry used now (what prune orders by)."""
    try:
        os.utime(path)
    except OSError:  # removed meanwhile: the caller finds it missing next time
        pass


_MD = "md.json"  # what an engine reads of the model description, written with the entry


@dataclass(frozen=True)
class Variable:
    """A model variable as the C engine reads it (fmpy's ModelVariable attributes of that name; unit resolved
    from its declared type)."""

    name: str
    type: str
    causality: str
    valueReference: int
    unit: str | None = None
    declaredType: None = None


def _md_record(md) -> dict:
    """The model description's fields an engine reads (from fmpy's reader, once per entry)."""
    cs = md.coSimulation
    variables = []
    for v in md.modelVariables:
        declared = getattr(v, "declaredType", None)
        unit = getattr(v, "unit", None) or (getattr(declared, "unit", None) if declared else None)
        variables.append([v.name, v.type, v.causality, int(v.valueReference), unit])
    return {"guid": md.guid, "fmiVersion": md.fmiVersion, "modelName": md.modelName,
            "modelIdentifier": cs.modelIdentifier if cs is not None else None, "variables": variables}


def _md_of(record: dict) -> SimpleNamespace:
    cs = record["modelIdentifier"]
    return SimpleNamespace(guid=record["guid"], fmiVersion=record["fmiVersion"], modelName=record["modelName"],
                           coSimulation=SimpleNamespace(modelIdentifier=cs) if cs is not None else None,
                           modelVariables=[Variable(*v) for v in record["variables"]])


class CachedFmu:
    """An FMU unpacked in the cache: the attributes of ``controller.fmu_instance.Unpacked`` (``close`` leaves
    the folder, which belongs to the cache); ``md`` holds what the C engine reads of the model description."""

    def __init__(self, entry: Path, fmu_path: Path) -> None:
        from fmpy import platform_tuple, sharedLibraryExtension

        from fivebar.controller.fmu_instance import Unpacked
        self._require_cs = Unpacked.require_cs
        self.fmu_path, self.dir = Path(fmu_path), entry
        self.md = _md_of(json.loads((entry / _MD).read_text()))
        self.variables = {v.name: v for v in self.md.modelVariables}
        cs = self.md.coSimulation
        self.platform = platform_tuple if self.md.fmiVersion.startswith("3") else _platform()
        self.binary = (entry / "binaries" / self.platform / (cs.modelIdentifier + sharedLibraryExtension)
                       if cs is not None else None)
        self.resources = (entry / "resources").as_uri()

    def require_cs(self, versions, who: str) -> None:
        self._require_cs(self, versions, who)

    def close(self) -> None:
        """Nothing to remove: the folder is the cache's."""


def _complete(entry: Path) -> bool:
    try:
        return json.loads((entry / _MARK).read_text()).get("format") == FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _place(tmp: Path, entry: Path) -> None:
    """Rename the finished folder `tmp` into place as `entry` (an incomplete one there is moved aside first); if
    another process was first, its entry stays and `tmp` goes."""
    if entry.exists() and not _complete(entry):
        _discard(entry)
    try:
        os.rename(tmp, entry)
    except OSError:  # another process placed it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)


def _discard(path: Path) -> None:
    """Remove an entry: renamed aside first (atomic: no process finds it half removed), then deleted."""
    aside = path.with_name(f".old-{path.name}-{os.getpid()}-{time.monotonic_ns()}")
    try:
        os.rename(path, aside)
    except OSError:
        return
    if aside.is_dir():
        shutil.rmtree(aside, ignore_errors=True)
    else:
        aside.unlink(missing_ok=True)


def prune(base: Path, keep: int = KEEP, grace_s: float = GRACE_S) -> list[Path]:
    """Leave at most `keep` entries of each kind, the least recently used removed first, none used in the last
    `grace_s` seconds; folders left by a process that died while making an entry (older than grace_s) go too.
    Returns what was removed."""
    now = time.time()
    removed = []
    for pattern in ("fmu-*", "ssp-*.json"):
        entries = []
        for p in base.glob(pattern):
            try:
                entries.append((p.stat().st_mtime, p))
            except OSError:
                pass
        entries.sort(reverse=True)
        for mtime, p in entries[keep:]:
            if now - mtime > grace_s:
                _discard(p)
                removed.append(p)
    for p in list(base.glob(".new-*")) + list(base.glob(".old-*")):
        try:
            if now - p.stat().st_mtime > grace_s:
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                removed.append(p)
        except OSError:
            pass
    return removed


def unpacked(fmu_path: str | Path, base: Path | None = None, digest: str | None = None) -> CachedFmu | None:
    """The FMU archive unpacked in the cache (unpacked now if it is not there yet), or None when the cache is
    off. digest: the archive's SHA-256 when the caller has it."""
    base = base or root()
    if base is None:
        return None
    fmu_path = Path(fmu_path)
    digest = digest or sha256(fmu_path)
    entry = base / f"fmu-{_platform()}-{digest}"
    if not _complete(entry):
        _make_fmu_entry(fmu_path, digest, entry)
        prune(base)
    touch(entry)
    return CachedFmu(entry, fmu_path)


def _make_fmu_entry(fmu_path: Path, digest: str, entry: Path) -> None:
    from fivebar.controller.fmu_instance import Unpacked
    tmp = Path(tempfile.mkdtemp(prefix=".new-", dir=entry.parent))
    try:
        u = Unpacked(fmu_path, "cengine", minimal=True)  # the one way the project unpacks an FMU to run it
        try:
            shutil.copytree(u.dir, tmp, dirs_exist_ok=True)
            (tmp / _MD).write_text(json.dumps(_md_record(u.md)))
        finally:
            u.close()
        (tmp / _MARK).write_text(json.dumps({"format": FORMAT, "sha256": digest, "archive": fmu_path.name}))
        _place(tmp, entry)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class CachedSsp:
    """What ``ssp.ssp_builder.read_ssp`` reads from an .ssp, with each component's FMU unpacked in the cache."""

    fmus: dict[str, CachedFmu]
    connections: list[tuple[str, str, str, str]]
    parameters: dict[str, dict[str, object]]
    start_time: float
    stop_time: float | None
    step: float | None


def read_ssp(ssp_path: str | Path, base: Path | None = None) -> CachedSsp | None:
    """The .ssp's components (unpacked in the cache), connections, bound parameters and default experiment, read
    from the cache when these bytes were read before; None when the cache is off."""
    base = base or root()
    if base is None:
        return None
    ssp_path = Path(ssp_path)
    if not ssp_path.is_file():
        raise FileNotFoundError(f"{ssp_path} not found (run `fivebar build`)")
    entry = base / f"ssp-{sha256(ssp_path)}.json"
    data = None
    try:
        data = json.loads(entry.read_text())
        if data.get("format") != FORMAT:
            data = None
    except (OSError, ValueError, AttributeError):
        data = None
    fmus: dict[str, CachedFmu] = {}
    if data is not None:
        try:
            for comp, (source, digest) in data["components"].items():
                e = base / f"fmu-{_platform()}-{digest}"
                if not _complete(e):  # pruned or damaged: read the .ssp again
                    raise FileNotFoundError(e)
                touch(e)
                fmus[comp] = CachedFmu(e, ssp_path / source)
        except (OSError, KeyError, TypeError, ValueError):
            data, fmus = None, {}
    if data is None:
        data, fmus = _make_ssp_entry(ssp_path, entry, base)
    touch(entry)
    return CachedSsp(fmus, [tuple(c) for c in data["connections"]], data["parameters"], data["start_time"],
                     data["stop_time"], data["step"])


def _make_ssp_entry(ssp_path: Path, entry: Path, base: Path) -> tuple[dict, dict[str, CachedFmu]]:
    from fivebar.ssp.ssp_builder import read_ssp as read_archive
    spec = read_archive(ssp_path)  # validated and parsed as for every other reader
    try:
        fmus, components = {}, {}
        for comp, path in spec.fmus.items():
            digest = sha256(path)
            source = path.relative_to(spec.tmpdir).as_posix()
            fmus[comp] = unpacked(path, base, digest)
            fmus[comp].fmu_path = ssp_path / source
            components[comp] = (source, digest)
        data = {"format": FORMAT, "components": components, "connections": [list(c) for c in spec.connections],
                "parameters": spec.parameters, "start_time": spec.start_time, "stop_time": spec.stop_time,
                "step": spec.step}
    finally:
        shutil.rmtree(spec.tmpdir, ignore_errors=True)
    fd, tmp = tempfile.mkstemp(prefix=".new-", suffix=".json", dir=base)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f)
        os.replace(tmp, entry)  # whole or not at all; a racing process wrote the same bytes
    finally:
        Path(tmp).unlink(missing_ok=True)
    prune(base)
    return data, fmus


__all__ = ["CachedFmu", "CachedSsp", "ENV", "FORMAT", "GRACE_S", "KEEP", "prune", "read_ssp", "root", "sha256",
           "touch", "unpacked"]
