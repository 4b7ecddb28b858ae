"""controller.pose_sources: one vocabulary of pose sources, used by every layer; the FMU's integer codes
(est.method, est.pose_source, design section 6) are documented against it."""

from __future__ import annotations

import io
import re
from pathlib import Path

import pytest

from fivebar.controller import pose_sources as ps

ROOT = Path(__file__).resolve().parent.parent


def test_names_and_codes_invert_each_other():
    assert ps.NAMES == ("dgm", "ekf", "external", "external-fd", "fused")
    for name in ps.NAMES:
        assert ps.name_of(*ps.codes(name)) == name
    assert ps.codes("dgm") == (0, 0) and ps.codes("ekf") == (1, 0) and ps.codes("external") == (1, 1)
    assert ps.codes("fused") == (1, 2) and ps.CAMERA_ON == {"fused"}
    with pytest.raises(ValueError, match="no pose source"):
        ps.name_of(7, 0)


@pytest.mark.parametrize("old,new", [("ours", "ekf"), ("exact", "external"), ("paper-dgm", "dgm")])
def test_a_renamed_name_is_a_clear_error_that_names_its_successor(old, new):
    with pytest.raises(ValueError, match=f"now called '{new}'"):
        ps.get(old)


def test_every_layer_uses_the_vocabulary():
    from fivebar.controller import estimators as est
    from fivebar.ssp import study
    from fivebar.plant.params import load
    from fivebar.ssp import scenario
    assert scenario.ESTIMATORS == study.ESTIMATORS == {n: ps.codes(n) for n in ps.NAMES}
    assert scenario.Scenario().estimator in ps.NAMES
    with pytest.raises(ValueError, match="now called 'ekf'"):
        scenario.Scenario(estimator="ours")
    settings = {"est.eps": 0.05, "est.fc": 50.0, "est.hysteresis": 0.01, "encoder.counts_per_rev": 2 ** 17,
                "encoder.noise_std": 0.0, "est.accel_std": 0.2, "est.pose_std": 1e-6}
    p = load().model
    for name in ps.NAMES:  # the estimators log under the same names
        assert est.make_estimator(*ps.codes(name), p, (-1, 1), settings).name == name


def test_the_fmu_documents_the_codes_with_the_names():
    from fivebar.build_scripts.variables import FMUS
    v = {x.name: x for x in FMUS["FiveBarController"].variables()}
    for par in ("est.method", "est.pose_source"):
        d = v[par].description
        for name in ps.NAMES:
            code = ps.codes(name)
            assert f"{name} = ({code[0]}, {code[1]})" in d, (par, name, d)


def test_the_c_controller_logs_the_same_names():
    src = (ROOT / "fmu_src" / "controller" / "controller_start.c").read_text()
    table = re.search(r'NAMES\[2\]\[3\] = \{\{"([^"]+)", "([^"]+)", "\?"\}, \{"([^"]+)", "([^"]+)", "([^"]+)"\}\}', src)
    assert table, "the estimator name table (ctrl_pose_source_name) moved: update this test"
    assert table.groups() == (ps.name_of(0, 0), ps.name_of(0, 1), ps.name_of(1, 0), ps.name_of(1, 1),
                              ps.name_of(1, 2))
    assert "ctrl_pose_source_name(s->i32[I32_est_method], s->i32[I32_est_pose_source])" in src


def test_progress_bars_write_nothing_when_the_output_is_not_a_terminal():
    from tqdm import tqdm
    buf = io.StringIO()  # not a terminal, as a log file or a CI pipe
    for _ in tqdm(range(50), file=buf, disable=None):
        pass
    assert buf.getvalue() == ""
    for path in ("ssp/campaign.py", "ssp/master.py"):  # every bar of the project is built that way
        text = (ROOT / path).read_text()
        calls = re.findall(r"tqdm\((.*)\)", text)
        assert calls and all("disable=None" in c for c in calls), (path, calls)
