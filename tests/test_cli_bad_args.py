"""Every `fivebar` command answers bad input with status 2 and one line naming the argument and the value, no
traceback (issue 16); a parameter the FMU refuses is reported in the FMU's own words."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from fivebar.ssp import cli
from fivebar.ssp.scenario import DEFAULT_TRAJECTORY

REPO = Path(__file__).resolve().parent.parent
TRAJ = str(DEFAULT_TRAJECTORY)

# (command line, fragment naming the argument, the offending value as it must appear in the message)
# {file}: an existing text file, {dir}: an existing directory, {missing}: a path that does not exist,
# {toml}: a file that is not TOML, {fmi3}: an FMI 3.0 FMU.
BAD = [
    (["build", "-j", "0"], "--jobs", "'0'"),
    (["build", "--jobs", "many"], "--jobs", "'many'"),
    (["build", "--build-dir", "{file}"], "--build-dir", "{file}"),
    (["plot", "workspace", "--params", "no_such_set"], "--params", "no_such_set"),
    (["plot", "workspace", "--working-modes", "2,1"], "--working-modes", "'2,1'"),
    (["plot", "workspace", "--out", "{dir}/ws.txt"], "--out", "ws.txt"),
    (["plot", "volume"], "what", "'volume'"),
    (["summary", "--params", "{toml}"], "--params", "not valid TOML"),
    (["summary", "--params", "dextar_lik"], "--params", "dextar_lik"),
    (["summary", "--working-modes", "1,0"], "--working-modes", "'1,0'"),
    (["hil", "--config", "nope_sim"], "--config", "nope_sim"),
    (["hil", "--config", "cia402_sim", "--duration", "-1"], "--duration", "'-1'"),
    (["hil", "--config", "cia402_sim", "--seed", "-5"], "--seed", "'-5'"),
    (["hil", "--config", "cia402_sim", "--inject", "wobble@1"], "--inject", "'wobble'"),
    (["hil", "--config", "cia402_sim", "--inject", "drop@nan"], "--inject", "drop@nan"),
    (["hil", "--config", "cia402_sim", "--sim", "cia402", "--inject", "stall@0.5"], "--inject", "add --realtime"),
    (["hil", "--config", "cia402_sim", "--inject", "sim_stall@0.5:-0.01"], "--inject", "ARG > 0 s"),
    # values the gateway's configuration validation accepts but a backend or the FMU refuses
    (["hil", "--config", "{hil_backend}", "--sim", "cia402", "--duration", "0.01", "--out", "{dir}/h"],
     "controller.backend", "'tcp'"),
    (["hil", "--config", "{hil_var}", "--sim", "cia402", "--duration", "0.01", "--out", "{dir}/h"],
     "controller.params", "'ee.mm'; did you mean ee.m"),
    (["hil", "--config", "{hil_value}", "--sim", "cia402", "--duration", "0.01", "--out", "{dir}/h"],
     "controller.params", "ee.m = -1 must be >= 0"),
    (["hil", "--config", "{hil_init}", "--sim", "cia402", "--duration", "0.01", "--out", "{dir}/h"],
     "controller.params", "ctrl.eps_sing = 1.5 must be < 1"),
    (["hil", "--config", "{hil_plant}", "--sim", "cia402", "--duration", "0.01", "--out", "{dir}/h"],
     "plant.params", "init.x = 0.5"),
    (["plan", "--dt", "0.01", "--out", "{dir}/p.csv"], "--dt", "'0.01'"),
    (["plan", "--move-time", "0", "--out", "{dir}/p.csv"], "--move-time", "'0'"),
    (["plan", "--start", "0.1", "--out", "{dir}/p.csv"], "--start", "'0.1'"),
    (["plan", "--goal", "nan,0.1", "--out", "{dir}/p.csv"], "--goal", "'nan,0.1'"),
    (["check", "{missing}.csv"], "file", "{missing}.csv"),
    (["check", "{file}"], "file", "{file}"),
    (["check", TRAJ, "--working-modes", "3,3"], "--working-modes", "'3,3'"),
    (["check", TRAJ, "--params", "no_such_set"], "--params", "no_such_set"),
    (["ssp", "--out", "{dir}/robot.txt"], "--out", "robot.txt"),
    (["ssp", "--params", "no_such_set", "--out", "{dir}/robot.ssp"], "--params", "no_such_set"),
    (["ssp", "--trajectory", "{missing}.csv", "--out", "{dir}/robot.ssp"], "--trajectory", "{missing}.csv"),
    # a robot the trajectory was not planned for: both sets and the first differing value (issue 21)
    (["ssp", "--params", "vertical_like", "--trajectory", TRAJ, "--out", "{dir}/robot.ssp"], "vertical_like",
     "gravity.y = -9.81 here, 0 in default_crossing.json"),
    (["bench", "--params", "vertical_like", "--trajectory", TRAJ, "--section", "fmu_log"], "vertical_like",
     "gravity.y = -9.81 here"),
    (["simulate", "--params", "vertical_like", "--trajectory", TRAJ, "--out", "{dir}/s"], "dextar_like",
     "gravity.y = -9.81 here"),
    (["demo", "--set", "plant.ee.mm=1"], "--set", "plant.ee.mm=1"),
    (["demo", "--set", "plant.ee.m=abc"], "--set", "'abc'"),
    (["demo", "--set", "noequals"], "--set", "'noequals'"),
    (["demo", "--out", "{file}"], "--out", "{file}"),
    (["simulate", "--step", "0"], "--step", "'0'"),
    (["simulate", "--t-end", "-1"], "--t-end", "'-1'"),
    (["simulate", "--t-end", "inf"], "--t-end", "'inf'"),
    (["simulate", "--set", "plant.nonexistent=3"], "--set", "nonexistent"),
    (["simulate", "--set", "ctrl.Kp=3"], "--set", "ctrl.Kp"),
    (["simulate", "--set", "plant.seed=1.5"], "--set", "'1.5'"),
    (["simulate", "--set", "plant.x=0.1"], "--set", "plant.x"),
    (["simulate", "--trajectory", "{missing}.csv"], "--trajectory", "{missing}.csv"),
    (["simulate", "--plant", "{file}", "--controller", "{file}"], "--plant", "{file}"),
    (["simulate", "--ssp", "{dir}/fake.ssp"], "--ssp", "fake.ssp"),
    (["simulate", "--plant", "{fmi3}", "--controller", "{fmi3}", "--t-end", "0.01"], "FMI 3.0", "{fmi3}"),
    (["simulate", "--step", "0.5", "--t-end", "0.1"], "--step", "0.5"),
    (["simulate", "--step", "60"], "--step", "60"),
    (["campaign", "--runs", "0"], "--runs", "'0'"),
    (["campaign", "--workers", "0"], "--workers", "'0'"),
    (["campaign", "--seed", "-1"], "--seed", "'-1'"),
    (["campaign", "--laws", "paperx"], "--laws", "'paperx'"),
    (["simulate", "--law", "jiont"], "--law", "'jiont'"),
    (["simulate", "--law", "9"], "--law", "'9'"),
    (["campaign", "--perturb", "payload,wobble"], "--perturb", "'wobble'"),
    (["campaign", "--scheduler", "localhost"], "--scheduler", "'localhost'"),
    (["campaign", "--trajectory", "{missing}.csv"], "--trajectory", "{missing}.csv"),
    (["study", "speeds", "--jobs", "0"], "--jobs", "'0'"),
    (["study", "estimators", "--jobs", "two"], "--jobs", "'two'"),
    (["study", "everything"], "which", "'everything'"),
    (["study", "estimators", "--backend", "c"], "--backend", "'c'"),
    (["calibrate", "--run", "{missing}.npz"], "--run", "{missing}.npz"),
    (["calibrate", "--params", "no_such_set"], "--params", "no_such_set"),
    (["calibrate", "--set", "plnt.leg1.lp=0.09"], "--set", "plnt.leg1.lp"),
    (["calibrate", "--out", "{dir}/cal.txt"], "--out", "cal.txt"),
    (["bench", "--section", "gpu"], "--section", "'gpu'"),
    (["bench", "--json", "{dir}"], "--json", "{dir}"),
    (["bench", "--json", "{dir}/bench.txt"], "--json", "bench.txt"),
]

CLASS_NAME = re.compile(r"\b\w*(Error|Exception|Refused|Variable)\b:")


@pytest.fixture
def places(tmp_path, fmu_build):
    f = tmp_path / "notes.txt"
    f.write_text("not a trajectory\n")
    toml = tmp_path / "broken.toml"
    toml.write_text("[model\nbase.d = \n")
    (tmp_path / "fake.ssp").write_text("not a zip\n")
    out = {"fmi3": str(fmu_build.fmus["fmi3/FiveBarPlant"]), "file": str(f), "dir": str(tmp_path),
           "missing": str(tmp_path / "missing"), "toml": str(toml)}
    # gateway configurations, each valid for the configuration's own checks but with one refused value
    hil = (REPO / "controller" / "gateway" / "data" / "cia402_sim.toml").read_text()
    params = re.compile(r"^\[controller\.params\].*$", re.M)
    for key, text in (("hil_backend", re.sub(r'^backend = "fmu".*$', 'backend = "tcp"', hil, count=1, flags=re.M)),
                      ("hil_var", params.sub('[controller.params]\n"ee.mm" = 1', hil)),
                      ("hil_value", params.sub('[controller.params]\n"ee.m" = -1', hil)),
                      ("hil_init", params.sub('[controller.params]\n"ctrl.eps_sing" = 1.5', hil)),
                      ("hil_plant", hil.replace("[record]", 'params = {"init.x" = 0.5}\n\n[record]'))):
        assert text != hil
        (tmp_path / f"{key}.toml").write_text(text)
        out[key] = str(tmp_path / f"{key}.toml")
    return out


def _fill(items, places):
    return [s.format(**places) for s in items]


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and not CLASS_NAME.search(err), err
    return lines[0]


def test_every_command_has_at_least_three_bad_argument_cases():
    per = {name: sum(1 for argv, _, _ in BAD if argv[0] == name) for name in cli.COMMANDS}
    assert all(n >= 3 for n in per.values()), per


@pytest.mark.parametrize("argv,argument,value", BAD, ids=[" ".join(a) for a, _, _ in BAD])
def test_bad_argument_exits_2_with_one_line_naming_argument_and_value(argv, argument, value, places, capsys):
    argv = _fill(argv, places)
    assert cli.main(argv) == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"fivebar {argv[0]}: "), line
    assert argument in line and value.format(**places) in line, line


def test_a_misspelled_variable_gets_the_closest_names(capsys):
    assert cli.main(["simulate", "--set", "plant.ee.mm=1"]) == 2
    assert "did you mean ee.m" in _one_line_error(capsys)
    assert cli.main(["simulate", "--set", "controller.ctrl.kp=1"]) == 2
    assert "did you mean ctrl.Kp" in _one_line_error(capsys)
    assert cli.main(["campaign", "--estimators", "ekff"]) == 2
    assert "did you mean ekf" in _one_line_error(capsys)
    assert cli.main(["campaign", "--estimators", "ours"]) == 2  # a former name: its successor (pose_sources)
    assert "now called 'ekf'" in _one_line_error(capsys)


def test_set_values_get_their_variables_types():
    from fivebar.ssp.cli_args import parse_sets

    o = parse_sets(["plant.ee.m=0.08", "plant.seed=7", "controller.ref.file=x.csv", "base.d=0.1"])
    assert o["plant"] == {"ee.m": 0.08, "seed": 7, "base.d": 0.1}
    assert o["controller"] == {"ref.file": "x.csv", "base.d": 0.1}
    assert type(o["plant"]["ee.m"]) is float and type(o["plant"]["seed"]) is int


def test_debug_shows_the_traceback():
    from fivebar.ssp.cli_args import UsageError

    with pytest.raises(UsageError, match="--step 0.5"):
        cli.main(["--debug", "simulate", "--step", "0.5", "--t-end", "0.1"])


def test_refused_fmu_parameter_is_reported_in_the_fmus_words(fmu_build, tmp_path, capsys):
    rc = cli.main(["simulate", "--set", "plant.ee.m=-1", "--t-end", "0.01", "--json", "--out", str(tmp_path / "r")])
    assert rc == 2
    line = _one_line_error(capsys)
    assert "plant.ee.m=-1" in line and "ee.m = -1 must be >= 0" in line, line
    assert not (tmp_path / "r.csv").exists()


def test_master_files_each_message_under_its_own_instance(fmu_build):
    """fmpy's global logger proxy filed the plant's error under the controller (the last instantiated)."""
    from fivebar.ssp import system
    from fivebar.ssp.master import Component, ParameterRefused, UnknownVariable

    plant = Component(system.PLANT, system.fmu_path(system.PLANT))
    ctrl = Component(system.CONTROLLER, system.fmu_path(system.CONTROLLER))
    try:
        with pytest.raises(ParameterRefused, match="leg1.lp = -0.09 must be > 0"):
            plant.set({"leg1.lp": -0.09})
        assert ctrl.log.errors() == []
        with pytest.raises(ParameterRefused, match="ctrl.tau_max = -1"):
            ctrl.set({"ctrl.tau_max": -1.0})
        assert not any("tau_max" in m for m in plant.log.errors())
        with pytest.raises(UnknownVariable, match="did you mean leg1.lp"):
            plant.set({"leg1.lpp": 0.1})
    finally:
        plant.close()
        ctrl.close()


def test_log_keeps_warnings_and_errors_bounded_and_the_rest_only_in_debug():
    from fivebar.controller.fmu_log import FmuLog

    log = FmuLog("x", maxlen=3)
    assert log.reason() == "(the FMU logged nothing)"
    log.record(0, "logAll", "called in state Instantiated")
    log.record(1, "logStatusWarning", "w")
    for i in range(4):
        log.record(3, "logStatusError", f"e{i}")
    assert log.errors() == ["e1", "e2", "e3"] and log.reason() == "e3"
    dbg = FmuLog("y", debug=True)
    dbg.record(0, "logAll", "called")
    assert list(dbg.messages) == [("OK", "logAll", "called")] and dbg.errors() == []


def test_only_problem_categories_reach_python_unless_debug(fmu_build):
    """The master enables the warning/error categories only: no callback per call in a normal run."""
    from fivebar.ssp import system
    from fivebar.ssp.master import CoSimulation
    from fivebar.ssp.scenario import Scenario

    sc = Scenario()
    counts = {}
    for debug in (False, True):
        with CoSimulation(parameters=sc.parameters(), debug=debug) as sim:
            calls = []
            rec = sim.plant.log.record
            sim.plant.log.record = lambda *a: (calls.append(a), rec(*a))
            sim.run(0.01, 1e-3)
            counts[debug] = len(calls)
    assert counts[False] == 0 and counts[True] > 10, counts


def test_gateway_fmu_controller_reports_the_fmus_reason(fmu_build):
    from fivebar.controller.gateway.backends import BackendError, FmuController
    from fivebar.ssp import system

    with pytest.raises(BackendError, match="ee.m = -2 must be >= 0"):
        FmuController(system.fmu_path(system.CONTROLLER), {"ee.m": -2.0})


@pytest.mark.parametrize("argv,fragment", [
    (["campaign", "--runs", "0"], "argument --runs: got '0', expected a count >= 1"),
    (["simulate", "--set", "plant.ee.m=-1", "--t-end", "0.01", "--json", "--out", "{dir}/r"],
     "ee.m = -1 must be >= 0"),
])
def test_console_prints_one_line_and_exits_2(argv, fragment, places, fmu_build):
    p = subprocess.run([sys.executable, "-m", "fivebar.ssp.cli", *_fill(argv, places)], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_campaign_worker_row_carries_the_fmus_reason_and_the_worker_goes_on(fmu_build, monkeypatch):
    from fivebar.ssp import campaign

    real_draw = campaign.draw

    def draw(seed, index, perturb, base):
        draws, plant, ctrl, master = real_draw(seed, index, perturb, base)
        if index == 0:
            plant["ee.m"] = -3.0
        return draws, plant, ctrl, master

    monkeypatch.setattr(campaign, "draw", draw)
    monkeypatch.setattr(campaign, "_WORKER_SIM", None)
    try:
        bad, good = (campaign.run_one(s) for s in campaign.make_specs(2, 1, ["paper"], ["ekf"], (), TRAJ))
    finally:
        if campaign._WORKER_SIM is not None:
            campaign._WORKER_SIM.close()
    assert "ee.m = -3 must be >= 0" in bad["error"] and not bad["crossed"]
    assert good["error"] == "" and good["crossed"]


def test_bench_fmu_log_section_compares_the_filtered_and_the_full_log(fmu_build):
    from fivebar.ssp.bench import fmu_log

    out = fmu_log.section_fmu_log(True, fmu_build)
    assert out["filtered_ms_per_s"]["n"] == out["all_ms_per_s"]["n"] == 3
    assert out["ratio"]["median"] > 0 and "warnings/errors only" in out["rows"][0]["figure"]


@pytest.mark.parametrize("argv,value", [(["frobnicate"], "'frobnicate'"), ([], "command"),
                                        (["campaign", "--bogus"], "--bogus"),
                                        (["simulate", "--set", "plnt.ee.m=1"], "did you mean plant.ee.m")])
def test_unknown_command_option_or_component_is_one_line(argv, value, capsys):
    assert cli.main(argv) == 2
    assert value in _one_line_error(capsys)


# --- FMU log through every runner: --debug, and the messages of initialization (issue 16's leftovers) ---------
# a debug-category (logEvents, status OK) message the controller logs at exitInitializationMode
CTRL_DEBUG = "[controller] OK logEvents: fmi2ExitInitializationMode: ref.file: "


@pytest.mark.parametrize("engine", ["c", "fmpy"])
def test_debug_logs_every_category_and_echoes_the_fmus_messages(engine, fmu_build, tmp_path, capsys):
    import json

    from fivebar.controller.fmu_log import FmuLog

    argv = ["simulate", "--engine", engine, "--t-end", "0.01", "--json", "--out", str(tmp_path / "r")]
    for debug in (False, True):
        cli.main((["--debug"] if debug else []) + argv)
        out = capsys.readouterr()
        assert "crossed" in json.loads(out.out)  # the run itself went through
        if not debug:
            assert CTRL_DEBUG not in out.err + out.out and "logAll" not in out.err, out.err[:2000]
            continue
        lines = out.err.splitlines()
        assert any(ln.startswith(CTRL_DEBUG) and "rows, dt = 0.0005 s" in ln for ln in lines), out.err[:2000]
        # every category: the per-call logAll messages of both FMUs, and the plant's own initialization event
        assert any(ln.startswith("[plant] OK logAll: ") for ln in lines)
        assert "[plant] OK logEvents: fmi2ExitInitializationMode: initialized at t = 0" in lines
    assert FmuLog().debug is False  # the setting ends with the command


def test_hil_debug_echoes_the_controller_fmus_messages(fmu_build, tmp_path, capsys):
    argv = ["hil", "--config", "cia402_sim", "--sim", "cia402", "--duration", "0.01", "--out", str(tmp_path / "h")]
    from fivebar.plant import exit_codes
    assert cli.main(argv) == exit_codes.NOT_CROSSED  # 10 ms: the run ends before the crossing
    assert CTRL_DEBUG not in capsys.readouterr().err
    assert cli.main(["--debug"] + argv) == exit_codes.NOT_CROSSED
    err = capsys.readouterr().err
    assert CTRL_DEBUG in err and "[controller] OK logAll: " in err, err[:2000]


@pytest.mark.parametrize("engine", ["c", "fmpy"])
@pytest.mark.parametrize("setting,reason", [
    # accepted by the setter, refused only by the cross-parameter check at exitInitializationMode
    ("controller.ctrl.eps_sing=1.5", "controller: exitInitializationMode failed: fmi2ExitInitializationMode: "
                                     "ctrl.eps_sing = 1.5 must be < 1 (a band in |kappa|)"),
    ("plant.init.x=0.5", "plant: exitInitializationMode failed: fmi2ExitInitializationMode: init.x = 0.5, "
                         "init.y = 0.125 is out of reach of leg 1"),
])
def test_a_value_refused_at_exit_initialization_shows_the_fmus_reason(engine, setting, reason, fmu_build, tmp_path,
                                                                      capsys):
    rc = cli.main(["simulate", "--engine", engine, "--set", setting, "--t-end", "0.01", "--json",
                   "--out", str(tmp_path / "r")])
    assert rc == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"fivebar simulate: {reason}"), line
    assert not (tmp_path / "r.csv").exists()


def test_each_exit_status_has_one_meaning_and_the_readme_lists_them():
    import re
    from pathlib import Path
    from fivebar.plant import exit_codes
    codes = {v for k, v in vars(exit_codes).items() if k.isupper() and isinstance(v, int)}
    assert codes == set(exit_codes.MEANINGS) and len(codes) == len(exit_codes.MEANINGS)
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    table = {int(m) for m in re.findall(r"^\| (\d+) \| ", readme, re.M)}
    assert table == codes


def test_fivebar_help_imports_no_command_module_and_no_heavy_dependency():
    """`fivebar --help` lists the commands from ssp.cli.COMMANDS alone (issue 27: the command line starts at
    once); a fresh interpreter, so what the suite imported does not count."""
    import subprocess
    import sys
    code = ("import sys; from ssp.cli import main, COMMANDS; rc = main(['--help']); "
            "mods = [m for m, _ in COMMANDS.values()] + ['numpy', 'scipy', 'matplotlib', 'casadi', 'fmpy', 'can', "
            "'dask', 'pinocchio']; print(rc, [m for m in mods if m in sys.modules])")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "0 []", p.stdout[-2000:]
    assert "simulate" in p.stdout and "campaign" in p.stdout  # the commands are listed


def test_every_error_class_takes_its_exit_status_from_exit_codes():
    """No exit status written as a number outside plant/exit_codes.py (one meaning each, one place)."""
    import re
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    literal = re.compile(r"exit_status\s*=\s*\d")
    hits = [f"{p.relative_to(root)}:{i}" for pkg in ("plant", "controller", "ssp", "build_scripts")
            for p in (root / pkg).rglob("*.py") for i, line in enumerate(p.read_text().splitlines(), 1)
            if literal.search(line)]
    assert hits == []
