"""The one FMU wrapper (controller.fmu_instance): names checked before the FMU sees them, values converted to
the variable's type, the FMU's own refusal in the exception, the unpacked folder gone with the instance."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest

from fivebar.controller.fmu_instance import (FmuError, FmuInstance, InitializationRefused, Unpacked, UnknownVariable,
                                     UnsupportedFmu, ValueRefused)


@pytest.mark.parametrize("version", [2, 3])
def test_a_variable_set_by_name_reads_back_through_the_setter_of_its_type(plant_fmu2, plant_fmu3, version):
    fmu = plant_fmu2 if version == 2 else plant_fmu3
    with FmuInstance(fmu, "plant", versions=("2.0", "3.0")) as p:
        p.set({"ee.m": 0.07, "seed": 3})  # a Real and an Integer
        p.initialize(0.0, 1.0)
        assert p.get("ee.m") == pytest.approx(0.07) and p.get("seed") == 3
        got = p.get_many(["ee.m", "seed", "x"])
        assert got["ee.m"] == pytest.approx(0.07) and got["seed"] == 3 and abs(got["x"]) < 1.0


def test_an_unknown_name_is_refused_before_the_fmu_and_the_closest_names_are_suggested(plant_fmu2):
    with FmuInstance(plant_fmu2, "plant") as p:
        with pytest.raises(UnknownVariable, match="plant .*has no variable 'ee.mass'; did you mean ee.m"):
            p.set({"ee.mass": 0.05})
        with pytest.raises(KeyError):  # an UnknownVariable is a KeyError too: callers that catch those keep working
            p.get("no.such.thing")


def test_a_value_of_the_wrong_type_is_refused_without_calling_the_fmu(plant_fmu2):
    with FmuInstance(plant_fmu2, "plant") as p:
        with pytest.raises(ValueRefused, match=r"plant.ee.m=heavy: the FMU refused it: not a Real value") as e:
            p.set({"ee.m": "heavy"})
        assert e.value.by_fmu is False and e.value.name == "ee.m"
        with pytest.raises(ValueRefused, match="not a Integer value"):
            p.set({"seed": "three"})


def test_the_fmus_own_error_text_reaches_the_exception(plant_fmu2):
    with FmuInstance(plant_fmu2, "plant") as p:
        try:
            p.set({"ee.m": -1.0})
        except ValueRefused as exc:  # refused at the setter: the FMU's sentence is the reason
            assert exc.by_fmu and "ee.m = -1 must be >= 0" in exc.reason and exc.reason in str(exc)
        else:  # accepted by the setter, refused at initialization: the same sentence there
            with pytest.raises(InitializationRefused, match="ee.m = -1 must be >= 0"):
                p.initialize(0.0, 1.0)


def test_the_unpacked_folder_is_gone_after_close_and_after_the_with_block(plant_fmu2):
    p = FmuInstance(plant_fmu2, "plant")
    folder = Path(p.unzipdir)
    assert (folder / "modelDescription.xml").is_file() and p.unpacked.binary.is_file()
    p.close()
    assert not folder.exists()
    p.close()  # a second close does nothing
    with FmuInstance(plant_fmu2, "plant") as p:
        folder = Path(p.unzipdir)
    assert not folder.exists() and p.fmu is None


def test_an_instance_never_closed_removes_its_folder_when_collected(plant_fmu2):
    p = FmuInstance(plant_fmu2, "plant")
    folder = Path(p.unzipdir)
    p.free()
    del p
    gc.collect()
    assert not folder.exists()


def test_a_shared_unpacked_folder_outlives_its_instances_until_closed(plant_fmu2):
    u = Unpacked(plant_fmu2, "test")
    for _ in range(2):
        with FmuInstance(plant_fmu2, "plant", unpacked=u) as p:
            p.initialize(0.0, 1.0)
        assert u.dir.is_dir()
    u.close()
    assert not u.dir.exists()


def test_an_fmu_of_another_fmi_version_is_unsupported_and_leaves_nothing(plant_fmu3, tmp_path):
    with pytest.raises(UnsupportedFmu, match="FMI 3.0; the master runs FMI 2.0 co-simulation FMUs"):
        FmuInstance(plant_fmu3, "plant", runner="the master")
    with pytest.raises(FileNotFoundError, match="run `fivebar build`"):
        FmuInstance(tmp_path / "missing.fmu", "plant")


def test_reset_returns_to_instantiated_and_a_refused_call_names_the_call(plant_fmu2):
    with FmuInstance(plant_fmu2, "plant") as p:
        p.initialize(0.0, 1.0)
        p.fmu.doStep(0.0, 1e-3)
        p.reset()
        p.set({"ee.m": 0.06})
        p.initialize(0.0, 1.0)
        assert p.get("ee.m") == pytest.approx(0.06)
        with pytest.raises(FmuError, match="plant: enterInitializationMode now failed: "):
            p.call("enterInitializationMode now", p.fmu.enterInitializationMode)  # not allowed in step mode
