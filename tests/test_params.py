"""plant.params: the parameter data file is loaded and validated in one place; bad values are named."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from fivebar.plant import params
from fivebar.plant.params import ParameterError

REFERENCE = params.DATA_DIR / "dextar_like.toml"


def _write_variant(tmp_path: Path, key: str, value: str | None) -> Path:
    """A copy of dextar_like with one [model] line changed (value None: the line removed)."""
    out = []
    pattern = re.compile(rf'^"{re.escape(key)}"\s*=')
    found = False
    for line in REFERENCE.read_text().splitlines():
        if pattern.match(line):
            found = True
            if value is None:
                continue
            line = f'"{key}" = {value}'
        out.append(line)
    assert found, key
    path = tmp_path / "variant.toml"
    path.write_text("\n".join(out) + "\n")
    return path


def test_reference_set_loads_with_design_values():
    pset = params.load()
    p = pset.model
    assert (p.d, p.leg1.lp, p.leg1.ld, p.leg2.lp, p.leg2.ld) == (0.118, 0.09, 0.09, 0.09, 0.09)
    assert (p.leg1.m_p, p.leg1.m_d, p.m_e, p.leg1.Ia) == (0.12, 0.06, 0.05, 2e-4)
    assert math.isclose(p.leg1.I_p, p.leg1.m_p * p.leg1.lp ** 2 / 12)
    assert pset.sensors["encoder.counts_per_rev"] == 2 ** 17
    assert pset.solver["solver.h_max"] == 1e-4


def test_flat_names_round_trip_through_from_dict():
    p = params.dextar_like()
    assert params.FiveBarParams.from_dict(p.to_dict(), p.name) == p
    assert set(p.to_dict()) == set(params.MODEL_KEYS)


@pytest.mark.parametrize("key, value, words", [
    ("leg1.lp", "-0.09", ["leg1.lp", "-0.09", "> 0"]),
    ("leg2.ld", "0.0", ["leg2.ld", "0", "> 0"]),
    ("leg1.prox.m", "0.0", ["leg1.prox.m", "0", "> 0"]),
    ("leg2.dist.m", "-1.0", ["leg2.dist.m", "-1"]),
    ("leg1.dist.Izz", "-4e-5", ["leg1.dist.Izz", "-4e-05", ">= 0"]),
    ("leg1.prox.c", "0.2", ["leg1.prox.c", "0.2", "leg1.lp"]),
    ("ee.m", "-0.05", ["ee.m", "-0.05"]),
    ("gravity.y", "nan", ["gravity.y", "nan", "not finite"]),
    ("leg1.fv", '"ten"', ["leg1.fv", "'ten'", "not a number"]),
    ("leg2.fc", "true", ["leg2.fc", "True", "not a number"]),
    ("base.d", "0.5", ["base.d", "0.5", "too wide", "0.36"]),
    ("base.d", "-0.118", ["base.d", "-0.118", "> 0"]),
])
def test_bad_parameter_file_names_the_offending_value(tmp_path, key, value, words):
    path = _write_variant(tmp_path, key, value)
    with pytest.raises(ParameterError) as exc:
        params.load(path)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_missing_key_is_named(tmp_path):
    path = _write_variant(tmp_path, "leg2.Ia", None)
    with pytest.raises(ParameterError, match=r"missing leg2\.Ia"):
        params.load(path)


def test_unknown_key_is_named(tmp_path):
    path = tmp_path / "extra.toml"
    path.write_text(REFERENCE.read_text().replace('"ee.m"', '"ee.mass" = 1.0\n"ee.m"'))
    with pytest.raises(ParameterError, match=r"unknown parameter ee\.mass"):
        params.load(path)


def test_unknown_set_name_lists_known_sets():
    with pytest.raises(ParameterError, match=r"'no_such_set' not found .*dextar_like"):
        params.load("no_such_set")


def test_not_toml_is_reported_with_the_path(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[model\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        params.load(path)


def test_one_leg_inside_the_others_hole_is_rejected():
    # leg 1 reaches [0.15, 0.25] around A11, leg 2 at most 0.02 around A21, 0.01 away: no common point
    p = params.dextar_like()
    with pytest.raises(ParameterError, match="base.d"):
        p.replace(**{"base.d": 0.01, "leg1.lp": 0.2, "leg1.ld": 0.05, "leg1.prox.c": 0.1,
                     "leg2.lp": 0.01, "leg2.ld": 0.01, "leg2.prox.c": 0.005, "leg2.dist.c": 0.005})


def test_replace_validates_and_names_unknown_keys():
    p = params.dextar_like()
    assert p.replace(**{"ee.m": 0.08}).m_e == 0.08
    with pytest.raises(ParameterError, match="leg1.ld = -1"):
        p.replace(**{"leg1.ld": -1.0})
    with pytest.raises(ParameterError, match="unknown parameter leg3.lp"):
        p.replace(**{"leg3.lp": 0.1})


def test_bad_solver_and_encoder_settings_are_named(tmp_path):
    text = REFERENCE.read_text()
    path = tmp_path / "solver.toml"
    path.write_text(text.replace('"solver.h_max"   = 1e-4', '"solver.h_max"   = 0.0'))
    with pytest.raises(ParameterError, match=r"solver\.h_max = 0 must be > 0"):
        params.load(path)
    path.write_text(text.replace('"encoder.counts_per_rev" = 131072', '"encoder.counts_per_rev" = -5'))
    with pytest.raises(ParameterError, match=r"encoder\.counts_per_rev = -5"):
        params.load(path)
