"""controller.lqr: the time-varying LQR's model, its gain schedule file, and the schedule as both layers play it
(the Python reference and the C FMU replay-equal; a schedule that is not its trajectory's refused by both)."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fivebar.controller import lqr
from fivebar.controller import trajectory as trj
from fivebar.controller.python_controller import ControllerError, PythonController
from fivebar.controller.planner import feedforward
from fivebar.plant import dynamics as dyn
from fivebar.plant import kinematics as kin
from fivebar.plant.params import load

DATA = trj.DATA_DIR
SHIPPED = [("default_crossing.csv", "dextar_like"), ("default_crossing_wd.csv", "dextar_like"),
           ("vertical_like_crossing.csv", "vertical_like")]


def _reduced_accel(p, wm, x, v, tau):
    """x'' of the reduced dynamics, numerically: M_r x'' + c_r = J_inv^T tau (eq. 8 with eq. 10, 12)."""
    s = dyn.State.from_pose(p, x, v, wm)
    a = dyn.wbd_affine(p, s)
    Ji = kin.J_inv(p, s.qa, s.x)
    return np.linalg.solve(Ji.T @ a.Wb + a.Wd, Ji.T @ tau - (Ji.T @ a.wb0 + a.wd0))


def test_the_linearisation_is_the_reduced_dynamics_and_its_derivative_at_the_crossing():
    """At the planned crossing (kappa = 0 to the grid's resolution) f is x'' of plant.dynamics under the torque and
    A, B are its finite differences: the chart in x stays regular where the joint-space model is not."""
    tab = trj.load(DATA / "default_crossing.csv")
    p = load("dextar_like").model
    wm = tuple(tab.meta["working_modes"])
    k = int(round(tab.meta["crossings"][0]["t"] / tab.dt))
    i = np.array([k - 400, k])
    tau = feedforward(p, tab.x[i], tab.v[i], tab.a[i], wm, lqr.EPS_SING)[0]
    f, A, B = lqr.linearise(p, wm, tab.x[i], tab.v[i], tau)
    s = dyn.State.from_pose(p, tab.x[k], tab.v[k], wm)
    assert abs(kin.kappa(p, s.qa, s.x)) < 1e-4
    # the chart's mass matrix at the locus: symmetric positive definite, no worse conditioned than the robot's
    # links make it (far from 1/kappa)
    a = dyn.wbd_affine(p, s)
    Ji = kin.J_inv(p, s.qa, s.x)
    Mr = Ji.T @ a.Wb + a.Wd
    ev = np.linalg.eigvalsh(0.5 * (Mr + Mr.T))
    assert np.allclose(Mr, Mr.T, rtol=1e-9, atol=1e-12 * np.abs(Mr).max()) and ev.min() > 0
    assert ev.max() / ev.min() < 1e3
    for j, n in enumerate(i):
        assert np.allclose(f[j], _reduced_accel(p, wm, tab.x[n], tab.v[n], tau[j]), rtol=1e-9, atol=1e-9)
        h = 1e-7
        for c in range(4):
            dz = np.zeros(4)
            dz[c] = h
            fp = _reduced_accel(p, wm, tab.x[n] + dz[:2], tab.v[n] + dz[2:], tau[j])
            fm = _reduced_accel(p, wm, tab.x[n] - dz[:2], tab.v[n] - dz[2:], tau[j])
            # central differences: error O(h^2 f''') plus rounding ~1e-16 |f| / h
            assert np.allclose(A[j, 2:, c], (fp - fm) / (2 * h), rtol=1e-5, atol=1e-4), (j, c)
        for c in range(2):
            dt_ = np.zeros(2)
            dt_[c] = 1e-6
            col = (_reduced_accel(p, wm, tab.x[n], tab.v[n], tau[j] + dt_) - f[j]) / 1e-6  # affine in tau
            assert np.allclose(B[j, 2:, c], col, rtol=1e-6, atol=1e-6)
    # at the locus the input loses rank along t_s (J_inv t_s = 0), away from it it does not
    sv_cross = np.linalg.svd(B[1, 2:, :], compute_uv=False)
    sv_away = np.linalg.svd(B[0, 2:, :], compute_uv=False)
    assert sv_cross[1] / sv_cross[0] < 1e-3 < sv_away[1] / sv_away[0]


def test_the_riccati_gain_of_a_double_integrator_is_the_textbook_one():
    """m x'' = u, Q = diag(q, 0), R = r: K = (sqrt(q/r), sqrt(2 m sqrt(q/r))) (continuous LQR), to the
    discretisation error O(dt) of the recursion on a 0.5 ms grid."""
    m, q, r, dt, N = 0.5, 1e4, 1.0, 5e-4, 4000
    A = np.zeros((N, 4, 4))
    A[:, 0, 2] = A[:, 1, 3] = 1.0
    B = np.zeros((N, 4, 2))
    B[:, 2, 0] = B[:, 3, 1] = 1.0 / m
    K = lqr.riccati(A, B, dt, np.diag([q, q, 0.0, 0.0]), np.diag([r, r]))
    kp, kd = math.sqrt(q / r), math.sqrt(2 * m * math.sqrt(q / r))
    assert np.allclose(K[0, 0, [0, 2]], (kp, kd), rtol=5e-2)
    assert np.allclose(K[0, 1, [1, 3]], (kp, kd), rtol=5e-2)



def test_the_doubling_dare_is_scipys():
    """lqr.dare (the final rest pose's infinite-horizon P, without scipy.linalg) against
    scipy.linalg.solve_discrete_are on the default trajectory's last zero-order hold and on random stabilisable
    pairs: within 1e-12 of the largest entry (measured <= 1.1e-13 at the rest pose), the equation's residual too."""
    from scipy.linalg import solve_discrete_are
    tab = trj.load(DATA / "default_crossing.csv")
    p = load("dextar_like").model
    _, A, B = lqr.linearise(p, (-1, 1), tab.x[-1:], tab.v[-1:], np.zeros((1, 2)))
    dt = tab.dt
    E = np.zeros((1, 6, 6))
    E[0, :4, :4], E[0, :4, 4:] = A[0] * dt, B[0] * dt
    Ed = lqr.expm_stack(E)[0]
    cases = [(Ed[:4, :4], Ed[:4, 4:], np.diag([lqr.Q_POS] * 2 + [lqr.Q_VEL] * 2) * dt, np.diag([lqr.R_TAU] * 2) * dt)]
    rng = np.random.default_rng(3)
    for _ in range(5):
        Ar = np.eye(4) + 0.1 * rng.normal(size=(4, 4))
        Br = rng.normal(size=(4, 2))
        cases.append((Ar, Br, np.diag(rng.uniform(0.1, 10.0, 4)), np.diag(rng.uniform(0.1, 10.0, 2))))

    def residual(Am, Bm, Q, R, P):
        return np.abs(Am.T @ P @ Am - P - Am.T @ P @ Bm @ np.linalg.solve(R + Bm.T @ P @ Bm, Bm.T @ P @ Am) + Q).max()
    for Am, Bm, Q, R in cases:
        want, got = solve_discrete_are(Am, Bm, Q, R), lqr.dare(Am, Bm, Q, R)
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
        assert residual(Am, Bm, Q, R, got) <= 1e-12 * np.abs(want).max()  # measured <= 5e-14 (scipy's <= 2e-14)


def test_the_stacked_exponential_is_scipys():
    """lqr.expm_stack (the zero-order hold of every step in one batched product) against scipy.linalg.expm, one
    matrix at a time, on matrices of the zero-order hold's shape with 1-norms from 1e-4 to 5 (the default
    trajectory's reach ~1.7): within 50 ulp of the largest entry (the two differ by round-off: measured <= 8 ulp)."""
    from scipy.linalg import expm
    rng = np.random.default_rng(7)
    E = np.zeros((40, 6, 6))
    E[:, :4, :] = rng.normal(size=(40, 4, 6))
    E *= np.logspace(-4, math.log10(5.0), 40)[:, None, None] / np.abs(E).sum(axis=1).max(axis=-1)[:, None, None]
    got = lqr.expm_stack(E)
    for k in range(len(E)):
        want = expm(E[k])
        assert np.abs(got[k] - want).max() <= 50 * np.finfo(float).eps * np.abs(want).max(), k
    with pytest.raises(ValueError, match="non-finite"):
        lqr.expm_stack(np.full((1, 2, 2), np.nan))

@pytest.mark.parametrize("name,robot", SHIPPED)
def test_each_shipped_schedule_is_its_trajectorys(name, robot):
    """`fivebar check` passes each shipped schedule: rows, dt, robot and the trajectory's bytes match."""
    tab = trj.load(DATA / name)
    st = lqr.status_beside(DATA / name, tab)
    assert st is not None and st["ok"], st
    assert st["robot"] == robot


def test_the_shipped_schedule_is_what_plan_writes(tmp_path):
    """`fivebar plan --gains-for` (what regenerated the shipped schedules; plan and --write-defaults call the same
    lqr.write_for) on a copy of the shipped trajectory writes the shipped schedule."""
    from fivebar.ssp import cli
    csv = tmp_path / "default_crossing.csv"
    shutil.copy(DATA / "default_crossing.csv", csv)
    shutil.copy(DATA / "default_crossing.json", tmp_path / "default_crossing.json")
    assert cli.main(["plan", "--gains-for", str(csv)]) == 0
    new = lqr.load(lqr.schedule_path(csv))
    old = lqr.load(DATA / "default_crossing.lqr.csv")
    assert new.meta == old.meta
    # the file's 15 significant digits
    assert np.allclose(new.K, old.K, rtol=1e-13, atol=1e-13 * np.abs(old.K).max())


# ----------------------------------------------------------------------------------------- bad schedules

def _bad_schedules(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Trajectory copies in tmp_path whose schedule is wrong in one way each, and the reason both layers give."""
    base = DATA / "default_crossing.csv"
    text = (DATA / "default_crossing.lqr.csv").read_text().splitlines()
    cases: dict[str, tuple[Path, str]] = {}

    def case(name: str, lines: list[str], why: str, csv_src: Path = base) -> None:
        d = tmp_path / name
        d.mkdir()
        shutil.copy(csv_src, d / "traj.csv")
        shutil.copy(csv_src.with_suffix(".json"), d / "traj.json")
        (d / "traj.lqr.csv").write_text("\n".join(lines) + "\n")
        cases[name] = (d / "traj.csv", why)

    short = [text[0].replace("rows=8601", "rows=8600")] + text[1:-1]
    case("length", short, "8600 rows, but the trajectory traj.csv has 8601")
    dt = [text[0].replace("dt=0.0005", "dt=0.00025")] + text[1:2] + [
        ",".join([f"{k * 0.00025:.15g}"] + ln.split(",")[1:]) for k, ln in enumerate(text[2:])]
    case("duration", dt, "dt = 0.00025 s (2.15 s long), but the trajectory traj.csv has dt = 0.0005 s (4.3 s long)")
    nan = list(text)
    nan[500] = ",".join(nan[500].split(",")[:3] + ["nan"] + nan[500].split(",")[4:])
    case("nonfinite", nan, ":501: k13 = nan is not finite")
    # the trajectory of another robot, of the same length and grid: the fingerprint tells
    other = tmp_path / "other.csv"
    rows = (DATA / "default_crossing.csv").read_text().splitlines()
    rows[100] = ",".join(rows[100].split(",")[:1] + [f"{float(rows[100].split(',')[1]) + 1e-9:.15g}"]
                         + rows[100].split(",")[2:])
    other.write_text("\n".join(rows) + "\n")
    shutil.copy(DATA / "default_crossing.json", other.with_suffix(".json"))
    case("trajectory", text, "computed for trajectory default_crossing.csv of robot dextar_like", other)
    robot = [text[0].replace("robot=dextar_like", "robot=vertical_like")] + text[1:]
    cases_robot_why = "computed for robot vertical_like, but the trajectory traj.csv was planned for dextar_like"
    case("robot", robot, cases_robot_why)
    return cases


def test_a_schedule_that_is_not_its_trajectorys_is_refused_by_both_layers_with_the_reason(tmp_path,
                                                                                         controller_fmu):
    for name, (csv, why) in _bad_schedules(tmp_path).items():
        c = PythonController({"ctrl.law": 4, "ref.file": str(csv)})
        with pytest.raises(ControllerError, match="ctrl.law = 4 \\(lqr\\)") as exc:
            c.initialize()
        assert why in str(exc.value), (name, str(exc.value))
        if name == "robot":
            # the C FMU has no JSON: it knows the robot through the trajectory's fingerprint only
            continue
        for version in (2, 3):
            inst = controller_fmu(version, logging_on=True)
            with pytest.raises(Exception):
                inst.initialize({"ctrl.law": 4, "ref.file": str(csv)})
            text = " ".join(m for _, _, m in inst.messages)
            assert "ctrl.law = 4 (lqr)" in text and why in text, (name, version, inst.messages)


def test_a_missing_schedule_and_a_reference_without_table_are_refused(tmp_path, controller_fmu):
    shutil.copy(DATA / "default_crossing.csv", tmp_path / "t.csv")
    shutil.copy(DATA / "default_crossing.json", tmp_path / "t.json")
    for params, why in (({"ref.file": str(tmp_path / "t.csv")}, "t.lqr.csv: no such file"),
                        ({"ref.source": 1}, "needs ref.source = 0")):
        with pytest.raises(ControllerError, match=why):
            PythonController({"ctrl.law": 4, **params}).initialize()
        inst = controller_fmu(2, logging_on=True)
        with pytest.raises(Exception):
            inst.initialize({"ctrl.law": 4, **params})
        assert any(why in m for _, _, m in inst.messages), inst.messages


def test_the_cli_refuses_a_bad_schedule_with_status_2_in_the_fmus_words(tmp_path):
    csv, why = _bad_schedules(tmp_path)["nonfinite"]
    exe = Path(__file__).resolve().parents[1] / ".venv" / "bin" / "fivebar"
    for engine in ("c", "fmpy"):
        r = subprocess.run([str(exe), "simulate", "--law", "lqr", "--trajectory", str(csv), "--engine", engine,
                            "--out", str(tmp_path / f"run_{engine}")], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, (engine, r.stdout, r.stderr)
        assert why in r.stderr and "ctrl.law = 4 (lqr)" in r.stderr, (engine, r.stderr)


def test_fivebar_check_fails_a_trajectory_whose_schedule_is_not_its_own(tmp_path):
    csv, why = _bad_schedules(tmp_path)["length"]
    exe = Path(__file__).resolve().parents[1] / ".venv" / "bin" / "fivebar"
    r = subprocess.run([str(exe), "check", str(csv)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 4 and "REFUSED" in r.stdout and why in r.stdout, (r.returncode, r.stdout[-500:])


def test_an_lqr_state_restores_in_a_fresh_instance_which_reads_the_schedule_again(controller_fmu):
    """setFMUstate of a serialized ctrl.law = 4 state into an instance that was only instantiated: it reads the
    state's table and its schedule (not in doStep) and steps on bit-identically, through the first crossing."""
    from fivebar.controller import closed_loop as cl
    from fivebar.controller.python_controller import INPUTS
    rows: list = []

    class Rec(PythonController):
        def do_step(self, t, H):
            rows.append(dict(self.inputs))
            return super().do_step(t, H)

    def factory(params, log=None):
        c = Rec(params, log=log)
        c.initialize()
        return c

    cl.run(cl.Scenario(law=4, h_max=5e-4, t_end=1.0), controller_factory=factory)
    out = ("tau1", "tau2", "x_est", "y_est", "criterion", "projecting", "status")

    def steps(inst, k0, k1):
        res = []
        for k in range(k0, k1):
            inst.set_values({n: float(rows[k][n]) for n in INPUTS})
            inst.step(1e-3)
            res.append(inst.get(out))
        return np.array(res)

    inst = controller_fmu(2, name="first")
    inst.initialize({"ctrl.law": 4})
    steps(inst, 0, 600)
    state = inst.fmu.getFMUstate()
    blob = bytes(inst.fmu.serializeFMUstate(state))
    inst.fmu.freeFMUstate(state)
    t0 = inst.t
    a = steps(inst, 600, 1000)
    fresh = controller_fmu(2, name="second")
    st2 = fresh.fmu.deSerializeFMUstate(blob)
    fresh.fmu.setFMUstate(st2)
    fresh.fmu.freeFMUstate(st2)
    fresh.t = t0
    b = steps(fresh, 600, 1000)
    assert np.array_equal(a, b)
    assert a[:, 5].max() == 1.0 and a[:, 6].max() == 0.0  # through the band, no fault


def test_during_the_motion_the_lqr_loop_is_fast_its_frozen_poles_beyond_100_per_second():
    """docs/lqr_through_type2.md: the schedule's frozen-time closed loop A - B K has its poles at -100 to -540 1/s
    in the motion (samples 0.5 s and 2.5 s on dextar_like), against the paper CTC's double pole at -30 1/s."""
    tab = trj.load(DATA / "default_crossing.csv")
    p = load("dextar_like").model
    wm = tuple(tab.meta["working_modes"])
    s = lqr.load(DATA / "default_crossing.lqr.csv")
    i = np.array([int(round(0.5 / tab.dt)), int(round(2.5 / tab.dt))])
    tau = feedforward(p, tab.x[i], tab.v[i], tab.a[i], wm, lqr.EPS_SING)[0]
    _, A, B = lqr.linearise(p, wm, tab.x[i], tab.v[i], tau)
    for j, k in enumerate(i):
        re = np.linalg.eigvals(A[j] - B[j] @ s.K[k]).real
        assert -550 < re.min() and re.max() < -100, (tab.t[k], re)
