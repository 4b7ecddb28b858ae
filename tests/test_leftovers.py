"""The commands leave nothing behind: simulate (both engines, and from the .ssp), campaign (both engines, on
dask and serial) and hil, run as a user types them, with the temp folder and the RAM disk pointed at folders of
the test's own, so that what another process makes at the same time cannot be mistaken for ours."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fivebar.plant import exit_codes

REPO = Path(__file__).resolve().parents[1]

COMMANDS = {
    "simulate-c": ["simulate", "--engine", "c", "--json"],
    "simulate-fmpy": ["simulate", "--engine", "fmpy", "--json"],
    "simulate-ssp": ["simulate", "--ssp", "{ssp}", "--json"],
    "campaign-c-dask": ["campaign", "--runs", "2", "--engine", "c", "--workers", "1", "--out", "{out}", "--json"],
    "campaign-fmpy-serial": ["campaign", "--runs", "1", "--engine", "fmpy", "--serial", "--out", "{out}", "--json"],
    "hil-sim": ["hil", "--config", "cia402_sim", "--sim", "cia402", "--duration", "0.05", "--out", "{out}",
                "--json"],
}


@pytest.fixture(scope="module")
def ssp_path(fmu_build) -> Path:
    from fivebar.ssp.fmus import ensure_built
    return ensure_built()["ssp"]


def _everything(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_command_leaves_nothing_in_the_temp_folder_or_ram_disk(name, tmp_path, ssp_path):
    tmp, ram, out = tmp_path / "tmp", tmp_path / "shm", tmp_path / "out"
    for d in (tmp, ram):
        d.mkdir()
    argv = [a.format(ssp=ssp_path, out=out) for a in COMMANDS[name]]
    env = {**os.environ, "TMPDIR": str(tmp), "FIVEBAR_RAM_DIR": str(ram)}
    p = subprocess.run([sys.executable, "-m", "fivebar.ssp.cli", *argv], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    expected = exit_codes.NOT_CROSSED if name == "hil-sim" else exit_codes.OK  # 0.05 s: before the crossing
    assert p.returncode == expected, f"fivebar {' '.join(argv)} exited {p.returncode}:\n{p.stderr[-3000:]}"
    left = {"temp folder": _everything(tmp), "RAM disk": _everything(ram)}
    assert left == {"temp folder": [], "RAM disk": []}, f"fivebar {' '.join(argv)} left {left}"


def test_an_engine_never_closed_leaves_nothing_once_collected(ssp_path, monkeypatch, tmp_path):
    """A script that forgets close(): the unzipped FMUs go with the engine object (the C engine's with its cache
    off; with it on, ssp.cengine_cache's, it makes no folder of its own)."""
    import gc

    from fivebar.controller import tempdirs
    from fivebar.ssp import cengine_cache
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.master import CoSimulation

    monkeypatch.setenv(cengine_cache.ENV, "off")
    for kind in (CEngine, CoSimulation):
        sim = kind.from_ssp(ssp_path)
        made = {Path(sim._tmp)} | {Path(d) for d in _unzip_dirs(sim)}
        assert made and all(d.is_dir() for d in made)
        del sim
        gc.collect()
        assert not [d for d in made if d.exists()], f"{kind.__name__} left {made} once collected"
    assert tempdirs.PREFIX == "fivebar-"
    tmp, ram = tmp_path / "tmp", tmp_path / "shm"
    for d in (tmp, ram):
        d.mkdir()
    monkeypatch.setenv(cengine_cache.ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("FIVEBAR_RAM_DIR", str(ram))
    monkeypatch.setattr("tempfile.tempdir", str(tmp))
    sim = CEngine.from_ssp(ssp_path)  # the cache's first entries: made through the temp folder, then moved
    assert not hasattr(sim, "_tmp") and all(tmp_path / "cache" in Path(d).parents for d in _unzip_dirs(sim))
    del sim
    gc.collect()
    assert _everything(tmp) == [] and _everything(ram) == []


def _unzip_dirs(sim) -> list[str]:
    if hasattr(sim, "plant") and hasattr(sim.plant, "unzip"):
        return [str(sim.plant.unzip), str(sim.controller.unzip)]
    return [c._unzip for c in sim._comps.values()]


def test_a_command_stopped_by_sigterm_exits_as_interrupted_and_leaves_nothing(tmp_path, ssp_path):
    """SIGTERM (a CI timeout, kill) while a campaign holds unpacked FMUs: the command ends as Ctrl-C would
    (exit 130, its folders removed), not killed with them left behind."""
    import signal
    import time
    tmp, ram, out = tmp_path / "tmp", tmp_path / "shm", tmp_path / "out"
    for d in (tmp, ram):
        d.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp), "FIVEBAR_RAM_DIR": str(ram)}
    p = subprocess.Popen([sys.executable, "-m", "fivebar.ssp.cli", "campaign", "--runs", "400", "--engine", "fmpy",
                          "--serial", "--out", str(out)], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not _everything(ram) + _everything(tmp) and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert p.poll() is None and _everything(ram) + _everything(tmp), "the campaign made no folder to leave"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == exit_codes.INTERRUPTED, err[-3000:]
    left = {"temp folder": _everything(tmp), "RAM disk": _everything(ram)}
    assert left == {"temp folder": [], "RAM disk": []}, left
