"""Gateway configuration: the shipped examples load for both protocols; bad values fail with a message that
names the key and the value."""

import math

import pytest

from fivebar.controller.gateway import config
from fivebar.controller.gateway.config import ConfigError


def raw(proto="cia402"):
    return {"protocol": {"name": proto},
            "axis": [{"name": "q11", "node_id": 1}, {"name": "q21", "node_id": 2}]}


@pytest.mark.parametrize("name,proto", [("cia402_sim", "cia402"), ("odrive_sim", "odrive")])
def test_shipped_examples_load(name, proto):
    cfg = config.load(name)
    assert cfg.protocol == proto and cfg.period == 0.001 and len(cfg.axes) == 2
    assert cfg.axes[0].counts_per_rev == 2 ** 17 and cfg.axes[0].tau_max == 4.0
    # the budgets derive from the drives' watchdog: 50 ms on this kind of host, half of it in each budget
    assert cfg.safety.drive_watchdog == 0.05 and cfg.safety.feedback_timeout_cycles is None
    assert cfg.safety.feedback_timeout(cfg.period) == 25 and cfg.safety.late_budget(cfg.period) == (0.025, 25)
    assert config.load(config.EXAMPLES_DIR / f"{name}.toml") == cfg
    assert cfg.eds.is_file() and cfg.eds.suffix == ".eds"


def test_defaults_and_units_from_a_minimal_file():
    cfg = config.from_dict(raw())
    assert cfg.interface == "virtual" and cfg.clock == "lockstep"
    assert cfg.axes[1].q_min == -math.pi and cfg.axes[1].sign == 1


@pytest.mark.parametrize("change,words", [
    (lambda r: r["protocol"].update(name="ethercat"), "protocol.name = 'ethercat'"),
    (lambda r: r["axis"].pop(), "exactly two [[axis]]"),
    (lambda r: r["axis"][1].update(node_id=1), "both axes have node_id 1"),
    (lambda r: r["axis"][0].update(node_id=200), "node_id = 200 must be in 1..127"),
    (lambda r: r["axis"][0].update(sign=0), "sign = 0 must be +1 or -1"),
    (lambda r: r["axis"][0].update(gear_ratio=-2.0), "gear_ratio = -2.0 must be > 0"),
    (lambda r: r["axis"][0].update(rated_torque="big"), "rated_torque = 'big' is not a number"),
    (lambda r: r["axis"][0].update(q_min=1.0, q_max=0.0), "q_min = 1.0 must be < q_max = 0.0"),
    (lambda r: r["axis"][0].update(rated_torque=0.1), "beyond the int16 per-mille range"),
    (lambda r: r["axis"][0].update(colour="red"), "unknown key colour"),
    (lambda r: r.update(loop={"period": 0}), "loop.period = 0 must be > 0"),
    (lambda r: r.update(loop={"clock": "fast"}), "loop.clock = 'fast'"),
    (lambda r: r.update(safety={"heartbeat_timeout": 0.05}), "heartbeat_timeout = 0.05 must exceed"),
    (lambda r: r.update(safety={"feedback_timeout_cycles": 2.5}), "feedback_timeout_cycles = 2.5 must be an integer"),
])
def test_bad_values_name_the_key_and_the_value(change, words):
    r = raw()
    change(r)
    with pytest.raises(ConfigError) as e:
        config.from_dict(r)
    assert words in str(e.value)


def test_odrive_node_ids_are_six_bits_and_may_be_zero():
    r = raw("odrive")
    r["axis"][0]["node_id"] = 0
    assert config.from_dict(r).axes[0].node_id == 0
    r["axis"][0]["node_id"] = 64
    with pytest.raises(ConfigError, match="node_id = 64 must be in 0..63"):
        config.from_dict(r)


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        config.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(bad)


def test_fault_injection_spec_parses_kind_time_argument_and_axis():
    from fivebar.controller.gateway.injection import Injection

    assert Injection.parse("drop:0.1") == Injection("drop", 0.0, 0, 0.1)
    assert Injection.parse("drop_burst@1.5:5/2") == Injection("drop_burst", 1.5, 1, 5.0)
    assert Injection.parse("reboot@0.2") == Injection("reboot", 0.2, 0, None)
    with pytest.raises(ValueError, match="unknown fault 'melt'"):
        Injection.parse("melt@1")
    with pytest.raises(ValueError, match="axis must be 1 or 2"):
        Injection.parse("frozen/3")


@pytest.mark.parametrize("table,key,closest", [
    ("loop", "perod", "loop.period"), ("bus", "bitrat", "bus.bitrate"), ("loop", "clok", "loop.clock"),
    ("safety", "max_lat", "safety.max_late"), ("protocol", "nmae", "protocol.name"),
    ("controller", "backnd", "controller.backend"), ("plant", "parms", "plant.params"),
    ("record", "frame_logs", "record.frame_log"),
])
def test_an_unknown_key_in_any_table_names_the_key_and_the_closest_valid_one(table, key, closest):
    r = raw()
    r.setdefault(table, {})[key] = 1
    with pytest.raises(ConfigError) as e:
        config.from_dict(r)
    msg = str(e.value)
    assert f"unknown key {table}.{key} (did you mean {closest}?)" in msg


def test_an_unknown_table_or_axis_key_names_the_closest_valid_one():
    r = raw()
    r["sefety"] = {}
    with pytest.raises(ConfigError, match=r"unknown key sefety \(did you mean safety\?\)"):
        config.from_dict(r)
    r = raw()
    r["axis"][1]["gear_ration"] = 2.0
    with pytest.raises(ConfigError, match=r"\[\[axis\]\] 2: unknown key gear_ration \(did you mean gear_ratio\?\)"):
        config.from_dict(r)


def test_the_realtime_loop_options_are_checked():
    r = raw()
    r["loop"] = {"rt_priority": 120}
    with pytest.raises(ConfigError, match="loop.rt_priority = 120 must be in 0..99"):
        config.from_dict(r)
    r["loop"] = {"lock_memory": "yes"}
    with pytest.raises(ConfigError, match="loop.lock_memory = 'yes' must be true or false"):
        config.from_dict(r)
    r["loop"] = {"cpu": 0, "rt_priority": 0, "lock_memory": False}
    cfg = config.from_dict(r)
    assert (cfg.cpu, cfg.rt_priority, cfg.lock_memory) == (0, 0, False)
    r["safety"] = {"max_consecutive_late": 1.5}
    with pytest.raises(ConfigError, match="max_consecutive_late = 1.5 must be an integer"):
        config.from_dict(r)


def _with_top(tmp_path, top: str):
    """The shipped cia402 example with top-level keys `top` (before its first table), written beside a robot."""
    text = (config.EXAMPLES_DIR / "cia402_sim.toml").read_text()
    path = tmp_path / "hil.toml"
    path.write_text(top + "\n" + text)
    return path


def test_the_config_names_its_robot_and_trajectory_relative_to_itself(tmp_path):
    from fivebar.plant import params
    from fivebar.ssp.scenario import DEFAULT_TRAJECTORY
    (tmp_path / "r.toml").write_text(params.to_toml(params.load("vertical_like")))
    for suffix in (".csv", ".json"):
        (tmp_path / f"t{suffix}").write_bytes(DEFAULT_TRAJECTORY.with_suffix(suffix).read_bytes())
    cfg = config.load(_with_top(tmp_path, 'params = "r.toml"\ntrajectory = "t.csv"'))
    assert cfg.robot == str(tmp_path / "r.toml") and cfg.trajectory == tmp_path / "t.csv"
    assert config.load("cia402_sim").robot is None and config.load("cia402_sim").trajectory is None


@pytest.mark.parametrize("top,words", [
    ('params = "no_such_set"', ["params = 'no_such_set'", "no_such_set"]),
    ('params = 3', ["params = 3", "must be a string"]),
    ('trajectory = "gone.csv"', ["trajectory = 'gone.csv'", "no such trajectory CSV"]),
])
def test_a_bad_robot_or_trajectory_in_the_config_names_the_file_key_and_value(tmp_path, top, words):
    path = _with_top(tmp_path, top)
    with pytest.raises(ConfigError) as exc:
        config.load(path)
    for w in [str(path)] + words:
        assert w in str(exc.value), (w, str(exc.value))


@pytest.mark.parametrize("law", ["joint", "3", 3])
def test_the_controllers_law_is_taken_by_name_or_number_from_the_one_table(law):
    """`"ctrl.law" = "joint"` in [controller.params] means ctrl.law = 3 (controller.laws.LAW_NAMES); an unknown
    name is refused naming the laws."""
    from fivebar.controller.gateway import backends
    from fivebar.controller.laws import LAW_JOINT
    c = backends.make_controller({"backend": "python", "params": {"ctrl.law": law}})
    assert c.c.parameters["ctrl.law"] == LAW_JOINT
    with pytest.raises(backends.BackendRefused, match=r"ctrl.law = 'jiont'.*3 \(joint\)"):
        backends.make_controller({"backend": "python", "params": {"ctrl.law": "jiont"}})
