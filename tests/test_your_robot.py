"""Your robot, end to end (issue 21): seeded random robots of the planner sweep (ssp.bench.planner), each
written as a user's TOML, through the command line: plan -> simulate (C engine and FMPy) -> campaign (a few
runs) -> ssp -> OMSimulator and simulate --ssp, each crossing as planned on that robot; a trajectory run on
another robot is refused in one line; bad input answered in one line naming the file, the key and the value,
with nothing written.

One plan per robot (a module-scoped cache) serves every check of that robot. The torque check tells the robot
that ran: every recorded torque is the paper's law (eq. 9) of the trajectory's robot evaluated on the run's own
signals, to round-off (another robot's model misses by 1e-2 N m), and the run's peak is the planner's
feed-forward peak within the tracking margin that law adds (law_margin).
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from fivebar.controller import planner as pl
from fivebar.controller import trajectory as tf
from fivebar.ssp.bench.planner import Robot, sweep
from fivebar.plant import exit_codes
from fivebar.plant import params as parameters
from fivebar.ssp import cli

DEFAULT_ROBOTS = 5  # sweep robots in the default run
SLOW_ROBOTS = 20  # in the slow run


def run_cli(*argv: str) -> tuple[int, str, str]:
    """`fivebar ARGV` in this process: (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def point(x) -> str:
    return f"{float(x[0])!r},{float(x[1])!r}"


@dataclass
class Planned:
    robot: Robot
    toml: Path
    csv: Path
    meta: dict
    pset: parameters.ParameterSet


@pytest.fixture(scope="module")
def fmus():
    from fivebar.ssp.fmus import ensure_built
    ensure_built()


@pytest.fixture(scope="module")
def planned(tmp_path_factory, fmus):
    """i -> the sweep robot i as a TOML and its trajectory, planned by `fivebar plan` once for the module."""
    cache: dict[int, Planned] = {}
    robots = sweep(SLOW_ROBOTS)

    def get(i: int) -> Planned:
        if i not in cache:
            r = robots[i]
            d = tmp_path_factory.mktemp(f"robot{i}")
            toml = d / f"robot{i}.toml"
            toml.write_text(parameters.to_toml(parameters.resolve(r.p)))
            csv = d / "traj.csv"
            rc, out, err = run_cli("plan", "--params", toml, f"--start={point(r.start)}",
                                   f"--goal={point(r.goal)}", "--out", csv, "--no-plot", "--json")
            assert rc == 0, err
            meta = json.loads(csv.with_suffix(".json").read_text())
            assert meta["robot"]["path"] == str(toml.resolve()) and meta["robot"]["source"] == "file"
            cache[i] = Planned(r, toml, csv, meta, parameters.load(toml))
        return cache[i]
    return get


LAW_TOL = 1e-9  # N m: the eq. (9) law recomputed from the run's own signals, in doubles (measured 6e-15)
# OMSimulator's CSV prints 12 significant digits: the law recomputed from them carries that rounding, amplified
# by the near-singular A_r^T solve of eq. (9)
LAW_TOL_CSV = 1e-8  # (measured 1.3e-11)


def law_margin(pl_: Planned, t: np.ndarray, s: dict, robot: parameters.ParameterSet, tol: float = LAW_TOL) -> float:
    """The torque the run's tracking adds to the planner's feed-forward: each recorded torque is the paper's law
    (eq. 9 with the band of ctrl.eps_sing) of `robot` at the controller's estimate, asked for the reference's
    acceleration plus Kp e + Kd e' (Ki = 0 in these sets), each torque clipped to ctrl.tau_max (checked to
    `tol`: a controller running another robot's model fails); the
    margin is how far that law is from the feed-forward along the reference, max over the trajectory."""
    tab = tf.load(pl_.csv)
    wm = tuple(tab.meta["working_modes"])
    c = robot.control
    assert c.get("ctrl.Ki", 0.0) == 0.0  # no integral term to replay
    eps = c.get("ctrl.eps_sing", 0.05)
    # each row's controller outputs are of the row's time (OMSimulator's CSV is realigned by _oms_result)
    x_des = np.column_stack([np.asarray(s["controller.x_des"]), np.asarray(s["controller.y_des"])])
    assert np.max(np.abs(x_des - np.column_stack([np.interp(t, tab.t, tab.x[:, j]) for j in (0, 1)]))) <= 1e-9, \
        "the recorded x_des is not the reference at the row's time"
    sel = t <= tab.t[-1] + 1e-12
    t = t[sel]
    g = lambda k: np.asarray(s[k], dtype=float)[sel]
    ref = lambda arr: np.column_stack([np.interp(t, tab.t, arr[:, j]) for j in (0, 1)])
    xd, vd, ad = ref(tab.x), ref(tab.v), ref(tab.a)
    xe = np.column_stack([g("controller.x_est"), g("controller.y_est")])
    ve = np.column_stack([g("controller.vx_est"), g("controller.vy_est")])
    tau = np.column_stack([g("controller.tau1"), g("controller.tau2")])
    law = pl.feedforward_eq9(robot.model, xe, ve, ad + c["ctrl.Kp"] * (xd - xe) + c["ctrl.Kd"] * (vd - ve), wm, eps)
    law = np.clip(law, -c["ctrl.tau_max"], c["ctrl.tau_max"])  # each torque at its limit (ctrl_saturate)
    resid = float(np.max(np.abs(tau - law)))
    assert resid <= tol, (pl_.robot.index, robot.model.name, resid)
    ff = pl.feedforward_eq9(robot.model, xd, vd, ad, wm, eps)
    return float(np.max(np.abs(law - ff)))


def torque_check(pl_: Planned, t: np.ndarray, s: dict, peak_tau: float, tol: float = LAW_TOL) -> None:
    """The run's peak |tau| is the planner's feed-forward peak (the sidecar's) within the tracking margin."""
    margin = law_margin(pl_, t, s, pl_.pset, tol)
    ff = pl_.meta["feedforward"]["peak_tau_eq9"]
    assert ff - margin - tol <= peak_tau <= ff + margin + tol, (pl_.robot.index, peak_tau, ff, margin)


def npz_signals(path: Path) -> tuple[np.ndarray, dict]:
    d = np.load(path)
    return d["time"], {k: d[k] for k in d.files}


def end_to_end(pl_: Planned, tmp: Path, check_oms) -> None:
    """simulate (both engines), campaign, ssp, OMSimulator, simulate --ssp: each crosses on this robot."""
    n_cross = len(pl_.meta["crossings"])
    for engine in ("c", "fmpy"):
        # no --params: the robot is the trajectory's own (its sidecar names the TOML)
        rc, out, err = run_cli("simulate", "--trajectory", pl_.csv, "--engine", engine, "--out", tmp / engine,
                               "--json")
        assert rc == 0, (engine, err, out)
        m = json.loads(out)
        assert m["crossed"] and len(m["flip_times"]) == n_cross, (engine, m["reason"])
        torque_check(pl_, *npz_signals(tmp / f"{engine}.npz"), m["peak_tau"])
    # the same with the robot named: the TOML the trajectory was planned for
    rc, out, err = run_cli("campaign", "--params", pl_.toml, "--trajectory", pl_.csv, "--runs", "2", "--serial",
                           "--perturb", "encoder", "--out", tmp / "campaign", "--json")
    assert rc == 0, err
    s = json.loads(out)["summary"][0]
    assert s["errors"] == 0 and s["crossed"] == s["judged"] == 2, s
    ssp = tmp / "robot.ssp"
    rc, out, err = run_cli("ssp", "--params", pl_.toml, "--trajectory", pl_.csv, "--out", ssp)
    assert rc == 0 and ssp.is_file(), err
    rc, out, err = run_cli("simulate", "--ssp", ssp, "--out", tmp / "from_ssp", "--json")
    assert rc == 0, err
    m = json.loads(out)
    assert m["crossed"], m["reason"]
    torque_check(pl_, *npz_signals(tmp / "from_ssp.npz"), m["peak_tau"])
    check_oms(pl_, ssp, tmp)


@pytest.fixture
def check_oms(foreign_tool_fn):
    """OMSimulator runs the .ssp unchanged (from a folder without the trajectory) and the run crosses as planned
    on the robot."""
    from fivebar.ssp.run import judge
    from fivebar.ssp.scenario import Scenario
    exe = foreign_tool_fn("OMSimulator")

    def check(pl_: Planned, ssp: Path, tmp: Path) -> None:
        # run and read as the tools' tests do: exit 0, no error or warning line, no algebraic loop
        from test_foreign_tools import _oms_prefix, _oms_result, _omsimulator, _read_csv
        res = tmp / "oms.csv"
        _omsimulator(exe, ssp, res, float(pl_.meta["duration"]) + 0.5)
        got = _read_csv(res, _oms_prefix())
        run = _oms_result(got, float(np.median(np.diff(got["time"]))))
        sc = Scenario(trajectory=pl_.csv, master="jacobi")  # the trajectory's own robot
        m = judge(run, sc)
        assert m.crossed, m.reason
        assert m.mode_sequence == sc.planned_modes
        torque_check(pl_, run.time, run.signals, m.peak_tau, LAW_TOL_CSV)
    return check


@pytest.mark.parametrize("i", range(DEFAULT_ROBOTS))
def test_a_random_robot_planned_from_its_toml_crosses_in_every_command(i, planned, tmp_path, check_oms):
    end_to_end(planned(i), tmp_path, check_oms)


@pytest.mark.slow
@pytest.mark.parametrize("i", range(DEFAULT_ROBOTS, SLOW_ROBOTS))
def test_every_sweep_robot_planned_from_its_toml_crosses_in_every_command(i, planned, tmp_path, check_oms):
    end_to_end(planned(i), tmp_path, check_oms)


# ---------------------------------------------------------------------------------------------- the silent case

def test_a_trajectory_of_one_robot_run_on_another_is_refused_naming_both(planned, tmp_path):
    p = planned(0)
    out = tmp_path / "wrong"
    rc, so, err = run_cli("simulate", "--trajectory", p.csv, "--params", "dextar_like", "--out", out)
    assert rc == exit_codes.BAD_INPUT and so == ""
    line, = err.strip().splitlines()
    k, here, there = parameters.first_difference(parameters.load("dextar_like").model.to_dict(),
                                                 p.pset.model.to_dict())
    assert "robot dextar_like is not the robot sweep0" in line and str(p.toml.resolve()) in line, line
    assert f"{k} = {here:.12g} here, {there:.12g} in traj.json" in line, line
    assert not out.with_suffix(".csv").exists() and not out.with_suffix(".npz").exists()
    # the other way: the shipped trajectory on this robot, and the .ssp of it
    rc, so, err = run_cli("ssp", "--params", p.toml, "--out", tmp_path / "x.ssp")
    assert rc == exit_codes.BAD_INPUT and "that default_crossing.csv was planned for" in err and not (tmp_path / "x.ssp").exists()


def test_a_mismatch_study_runs_when_asked_and_its_torques_are_the_other_robots(planned, tmp_path):
    p = planned(0)
    rc, out, err = run_cli("simulate", "--trajectory", p.csv, "--params", "dextar_like", "--allow-other-robot",
                           "--out", tmp_path / "other", "--json")
    assert rc in (exit_codes.OK, exit_codes.NOT_CROSSED) and json.loads(out)["engine"] == "c", err  # it ran
    t, s = npz_signals(tmp_path / "other.npz")
    law_margin(p, t, s, parameters.load("dextar_like"))  # the controller ran dextar_like's model ...
    with pytest.raises(AssertionError):
        law_margin(p, t, s, p.pset)  # ... not the trajectory's robot: the check that tells them apart


def test_an_edited_toml_after_planning_is_refused_as_edited(planned, tmp_path):
    p = planned(1)
    edited = tmp_path / "robot.toml"
    traj = tmp_path / "traj.csv"
    edited.write_text(p.toml.read_text())
    for suffix in (".csv", ".json"):
        text = p.csv.with_suffix(suffix).read_text()
        traj.with_suffix(suffix).write_text(text.replace(str(p.toml.resolve()), str(edited.resolve())))
    rc, _, err = run_cli("simulate", "--trajectory", traj, "--out", tmp_path / "ok", "--t-end", "0.01")
    assert rc == exit_codes.NOT_CROSSED and "not the robot" not in err  # the same values: it ran (0.01 s)
    edited.write_text(_model_lines(edited.read_text(), "ee.m", repr(p.pset.model.m_e + 0.01)))
    assert parameters.load(edited).model.m_e != p.pset.model.m_e
    rc, _, err = run_cli("simulate", "--trajectory", traj, "--out", tmp_path / "no")
    assert rc == exit_codes.BAD_INPUT and "(the file was edited after planning): ee.m = " in err, err


# ---------------------------------------------------------------------------------------------- bad input

def test_the_api_takes_a_name_a_toml_or_a_set_by_the_same_rules(planned):
    from fivebar.ssp.scenario import Scenario, for_robot
    p = planned(0)
    for robot in (None, str(p.toml), p.toml, p.pset):
        sc = for_robot(robot, p.csv)
        assert sc.robot.model.to_dict() == p.pset.model.to_dict()
    with pytest.raises(tf.RobotMismatch):
        Scenario(trajectory=p.csv, params="dextar_like").parameters()
    assert Scenario(trajectory=p.csv, params="dextar_like", allow_other_robot=True).parameters()
    assert for_robot("vertical_like").trajectory.name == "vertical_like_crossing.csv"


def _model_lines(text: str, key: str, value: str | None) -> str:
    out = []
    for line in text.splitlines():
        if line.startswith(f'"{key}" ='):
            if value is None:
                continue
            line = f'"{key}" = {value}'
        out.append(line)
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("case", ["missing key", "negative length", "unreachable start", "no locus",
                                  "set gone", "shipped set gone"])
def test_bad_input_is_one_line_naming_file_key_and_value_and_nothing_is_written(case, planned, tmp_path):
    p = planned(0)
    r = p.robot
    toml = tmp_path / "bad.toml"
    out = tmp_path / "out.csv"
    text = p.toml.read_text()
    args = ["plan", "--params", toml, f"--start={point(r.start)}", f"--goal={point(r.goal)}", "--out", out,
            "--no-plot"]
    if case == "missing key":
        toml.write_text(_model_lines(text, "leg1.fc", None))
        expect = [str(toml), "[model]", "missing leg1.fc"]
    elif case == "negative length":
        toml.write_text(_model_lines(text, "leg2.ld", "-0.09"))
        expect = [str(toml), "leg2.ld = -0.09"]
    elif case == "unreachable start":
        toml.write_text(text)
        args[3] = "--start=0.5,0.5"
        expect = [str(toml.resolve()), "start (0.5, 0.5) is unreachable"]
    elif case == "no locus":
        # both ends in the same assembly mode: no Type 2 locus crossed between them
        toml.write_text(text)
        args[4] = args[3].replace("--start=", "--goal=")
        args[3] = f"--start={point(np.asarray(r.start) + 1e-3)}"
        expect = [str(toml.resolve()), "no crossing possible between", "start"]
    elif case == "shipped set gone":  # the sidecar names a set of plant/data that is no longer shipped
        traj = tmp_path / "traj.csv"
        traj.write_text(p.csv.read_text())
        meta = dict(p.meta)
        meta["robot"] = {**meta["robot"], "name": "retired_set", "source": "shipped", "path": None}
        traj.with_suffix(".json").write_text(json.dumps(meta))
        args = ["simulate", "--trajectory", traj, "--out", tmp_path / "out"]
        expect = [str(traj.with_suffix(".json")), "robot.name = 'retired_set'", "no longer exists"]
    else:  # the sidecar names a TOML that was deleted after planning
        toml.write_text(text)
        traj = tmp_path / "traj.csv"
        for suffix in (".csv", ".json"):
            traj.with_suffix(suffix).write_text(
                p.csv.with_suffix(suffix).read_text().replace(str(p.toml.resolve()), str(toml.resolve())))
        toml.unlink()
        args = ["simulate", "--trajectory", traj, "--out", tmp_path / "out"]
        expect = [str(traj.with_suffix(".json")), "robot.path", str(toml.resolve()), "no longer exists"]
    before = sorted(tmp_path.iterdir())
    rc, so, err = run_cli(*args)
    assert rc == exit_codes.BAD_INPUT, (rc, err)
    line, = err.strip().splitlines()
    assert "Traceback" not in err
    for fragment in expect:
        assert fragment in line, (fragment, line)
    assert sorted(tmp_path.iterdir()) == before  # nothing written


# ---------------------------------------------------------------------------------------------- hil, demo, ssp

def test_hil_runs_the_robot_and_trajectory_its_config_names(planned, tmp_path):
    from fivebar.controller.gateway import config as gwconfig
    p = planned(0)
    cfg = tmp_path / "my_hil.toml"
    cfg.write_text(f'params = "{p.toml}"\ntrajectory = "{p.csv}"\n'
                   + (gwconfig.EXAMPLES_DIR / "cia402_sim.toml").read_text())
    rc, out, err = run_cli("hil", "--config", cfg, "--sim", "cia402", "--out", tmp_path / "hil", "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["crossed"], d
    assert d["planned_modes"] == [p.meta["initial_assembly_mode"], -p.meta["initial_assembly_mode"]]
    # the cycles: the trajectory's length + 0.5 s at 1 kHz (not the example's 4.8 s)
    assert d["cycles"] == round((p.meta["duration"] + 0.5) / 1e-3)
    # the config's trajectory on the shipped robot: refused naming the config, both robots and the value
    bad = tmp_path / "bad_hil.toml"
    bad.write_text(f'params = "dextar_like"\ntrajectory = "{p.csv}"\n'
                   + (gwconfig.EXAMPLES_DIR / "cia402_sim.toml").read_text())
    rc, out, err = run_cli("hil", "--config", bad, "--sim", "cia402", "--out", tmp_path / "hil2")
    line, = err.strip().splitlines()
    assert rc == exit_codes.BAD_INPUT and str(bad) in line and "robot dextar_like is not the robot sweep0" in line, line
    assert not (tmp_path / "hil2").exists()


def test_demo_runs_the_users_robot_on_its_trajectory(planned, tmp_path):
    p = planned(0)
    rc, out, err = run_cli("demo", "--trajectory", p.csv, "--out", tmp_path / "demo", "--json", "--no-plots")
    assert rc == 0, err
    rows = json.loads(out)
    assert [r["run"] for r in rows] == [f"{law} / {est} / t_s traj (sweep0)" for law, est in
                                        (("paper", "ekf"), ("classic", "ekf"), ("multimodel", "ekf"),
                                         ("paper", "dgm"))]
    assert rows[0]["crossed"], rows[0]["reason"]


def test_the_ssp_carries_its_robot_and_trajectory_and_refuses_params(planned, tmp_path):
    from fivebar.ssp.ssp_builder import read_ssp, ssp_robot
    import shutil
    p = planned(2)
    ssp = tmp_path / "r.ssp"
    assert run_cli("ssp", "--params", p.toml, "--trajectory", p.csv, "--out", ssp)[0] == 0
    robot, traj = ssp_robot(ssp)
    assert parameters.first_difference(robot.model.to_dict(), p.pset.model.to_dict()) is None
    assert traj.read_bytes() == p.csv.read_bytes()
    assert traj.with_suffix(".json").read_bytes() == p.csv.with_suffix(".json").read_bytes()
    spec = read_ssp(ssp)
    try:
        assert spec.stop_time == pytest.approx(p.meta["duration"] + 0.5)
        assert "ref.file" not in spec.parameters["controller"]  # the packed default: no path on the disk
    finally:
        shutil.rmtree(spec.tmpdir, ignore_errors=True)
    rc, out, err = run_cli("simulate", "--ssp", ssp, "--params", p.toml, "--out", tmp_path / "s")
    assert rc == exit_codes.BAD_INPUT and "the .ssp carries its robot" in err
    # the shipped .ssp still holds the shipped robot and trajectory
    from fivebar.ssp import system
    robot, traj = ssp_robot(system.SSP_PATH)
    assert robot.model.to_dict() == parameters.load("dextar_like").model.to_dict()
    assert traj.read_bytes() == (tf.DATA_DIR / "default_crossing.csv").read_bytes()


def test_bench_sections_that_simulate_run_the_users_robot(planned):
    from fivebar.ssp.bench import reference
    from fivebar.ssp.scenario import for_robot
    p = planned(0)
    ref = reference.reference_run(for_robot(p.toml, p.csv))
    assert ref["scenario"].parameters()["plant"]["base.d"] == p.pset.model.d != parameters.load("dextar_like").model.d
    assert ref["t_end"] == pytest.approx(p.meta["duration"] + 0.5)
    assert reference.reference_run()["scenario"].robot.model.name == "dextar_like"  # the default is still the demo's


@pytest.mark.parametrize("i", (0, 1))
def test_libcosim_runs_the_robots_ssp_unchanged_and_it_crosses_as_planned(i, planned, tmp_path):
    """libcosim (libcosimpy, Jacobi) on the unzipped .ssp of `fivebar ssp`: the plant's assembly modes are the
    planned ones and it settles on the goal (controller.metrics: mode sequence, SETTLE_TOL over SETTLE_WINDOW).
    Not compared sample by sample with our Jacobi run: on sweep robot 1 the two first differ by 1e-15 m at
    0.65 s, after the crossing, and the difference grows to 2.8e-6 m (our C engine and FMPy agree to the bit)."""
    import zipfile
    from fivebar.controller import metrics
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from fivebar.ssp.scenario import Scenario
    p = planned(i)
    ssp = tmp_path / "r.ssp"
    assert run_cli("ssp", "--params", p.toml, "--trajectory", p.csv, "--out", ssp)[0] == 0
    sc = Scenario(trajectory=p.csv, master="jacobi")
    d = tmp_path / "unzipped"
    zipfile.ZipFile(ssp).extractall(d)
    log_output_level(CosimLogLevel.ERROR)  # it warns, as SSP allows, about the other component's parameters
    ex = CosimExecution.from_ssp_file(ssp_path=str(d))
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}["plant"]
    vrs = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    obs = CosimObserver.create_time_series()
    ex.add_observer(observer=obs)
    names = ("x", "y", "kappa")
    for name in names:
        obs.start_time_series(idx, vrs[name], CosimVariableType.REAL)
    n = int(round(sc.t_end / sc.step))
    assert ex.simulate_until(target_time=int(round(n * sc.step * 1e9)))
    series = {}
    for name in names:
        times, _, values = obs.time_series_real_samples(idx, vrs[name], from_step=0, sample_count=n + 1)
        series[name] = np.asarray(values, dtype=float)
    t = np.asarray(times, dtype=float) * 1e-9
    assert t[-1] >= (n - 1) * sc.step - 1e-9  # every step observed (the last instant is the end, not sampled)
    modes, _ = metrics.mode_sequence(series["kappa"], t)
    assert modes == sc.planned_modes, (modes, sc.planned_modes)
    last = t >= t[-1] - metrics.SETTLE_WINDOW
    err = np.hypot(series["x"][last] - sc.goal[0], series["y"][last] - sc.goal[1])
    assert err.max() < metrics.SETTLE_TOL, err.max()
