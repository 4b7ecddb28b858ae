"""The C engine's FMU cache (ssp.cengine_cache): each FMU unpacked once (the project's one unpacking,
controller.fmu_instance.Unpacked), each .ssp read once; the same runs as without it; nothing in the temp folder or
on the RAM disk; a damaged entry made again; at most KEEP entries of each kind."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from fivebar.controller import fmu_instance, locations
from fivebar.ssp import cengine_cache, system
from fivebar.ssp.cengine import CEngine


@pytest.fixture
def cache(tmp_path, monkeypatch):
    base = tmp_path / "cache"
    monkeypatch.setenv(cengine_cache.ENV, str(base))
    return base


def _count_unpacks(monkeypatch) -> list:
    made = []
    real = fmu_instance.Unpacked.__init__

    def counting(self, fmu, kind="fmu", minimal=False):
        made.append(fmu)
        real(self, fmu, kind, minimal)

    monkeypatch.setattr(fmu_instance.Unpacked, "__init__", counting)
    return made


def test_a_second_engine_unpacks_nothing_and_runs_as_one_without_the_cache(fmu_build, cache, monkeypatch):
    made = _count_unpacks(monkeypatch)
    with CEngine.from_ssp(system.SSP_PATH, master="jacobi") as e:
        first = e.run(0.5)
    assert len(made) == 2  # plant and controller, once
    entries = sorted(p.name for p in cache.iterdir())
    assert len([n for n in entries if n.startswith("fmu-")]) == 2 and len([n for n in entries if n.startswith("ssp-")]) == 1
    with CEngine.from_ssp(system.SSP_PATH, master="jacobi") as e:
        again = e.run(0.5)
    with CEngine(master="jacobi", parameters=e.parameters) as e2:  # the FMUs of build/fmu: the same bytes
        direct = e2.run(0.5)
    assert len(made) == 2, made  # from the cache: no unzip, no SSD read
    assert sorted(p.name for p in cache.iterdir()) == entries  # closing left the entries
    monkeypatch.setenv(cengine_cache.ENV, "off")
    with CEngine.from_ssp(system.SSP_PATH, master="jacobi") as e:
        off = e.run(0.5)
        folders = [e.plant.unpacked.dir, e.controller.unpacked.dir]
        assert all(f.is_dir() and cache not in f.parents for f in folders)
    assert not any(f.exists() for f in folders)  # without the cache, each engine's folders go with it
    for run in (again, direct, off):
        for k in first.signals:
            assert np.array_equal(first.signals[k], run.signals[k]), k


def test_the_default_cache_is_under_build_of_a_checkout_and_none_when_installed(monkeypatch):
    monkeypatch.delenv(cengine_cache.ENV, raising=False)
    if locations.source_checkout():
        assert cengine_cache.root() == locations.CHECKOUT_BUILD / "cache"
    monkeypatch.setattr(locations, "source_checkout", lambda: False)
    assert cengine_cache.root() is None  # an installed fivebar writes nothing beside its packages
    monkeypatch.setenv(cengine_cache.ENV, "off")
    assert cengine_cache.root() is None


def test_a_cache_folder_others_can_write_is_not_used(tmp_path, monkeypatch, caplog):
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o777)
    os.chmod(shared, 0o777)
    monkeypatch.setenv(cengine_cache.ENV, str(shared))
    with caplog.at_level("WARNING"):
        assert cengine_cache.root() is None
    assert "not this user's alone" in caplog.text


def test_a_damaged_entry_is_made_again(fmu_build, cache, monkeypatch):
    fmu = system.fmu_path(system.PLANT)
    entry = cengine_cache.unpacked(fmu).dir
    (entry / "entry.json").write_text(json.dumps({"format": -1}))  # of another format, or cut short
    made = _count_unpacks(monkeypatch)
    again = cengine_cache.unpacked(fmu)
    assert len(made) == 1 and again.dir == entry and again.binary.is_file()
    assert json.loads((entry / "entry.json").read_text())["format"] == cengine_cache.FORMAT
    assert not list(cache.glob(".new-*")) and not list(cache.glob(".old-*"))


def test_prune_keeps_the_most_recent_and_never_one_in_use(tmp_path):
    now = time.time()
    for i in range(5):
        p = tmp_path / f"fmu-x-{i}"
        p.mkdir()
        os.utime(p, (now - 10_000 + i, now - 10_000 + i))  # 0 the least recently used
    recent = tmp_path / "fmu-x-old-but-in-use"
    recent.mkdir()
    os.utime(recent, (now - 100, now - 100))
    removed = cengine_cache.prune(tmp_path, keep=2, grace_s=3600)
    assert sorted(p.name for p in removed) == ["fmu-x-0", "fmu-x-1", "fmu-x-2", "fmu-x-3"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fmu-x-4", "fmu-x-old-but-in-use"]
