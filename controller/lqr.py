"""The time-varying LQR of ctrl.law = 4 (docs/lqr_through_type2.md): its gain schedule, computed offline along a
planned trajectory, written beside it, read back and checked against it.

Parametrisation: the end-effector coordinates x on the loop-closure manifold (a chart of its tangent space,
regular wherever the Type 1 measure is not zero, so through kappa = 0). Eliminating lambda from eq. (1) with
eq. (8) gives the reduced dynamics

    M_r(x) x'' + c_r(x, x') = J_inv^T tau,   M_r = J_inv^T W_b + W_d,   c_r = J_inv^T w_b0 + w_d0

(plant.dynamics.wbd_affine's W_b x'' + w_b0 = w_b, W_d x'' + w_d0 = w_d). M_r is the mass matrix of the chart
and stays positive definite at Type 2; only the input matrix J_inv^T loses rank there (J_inv t_s = 0: no torque
acts along t_s, the uncontrolled direction). With the state s = (x, x') the linearisation along the reference
(x_d, x_d', tau_ff(t)), tau_ff of eq. (9), is

    ds' = A(t) ds + B(t) dtau,   A = [[0, I], [df/dx, df/dx']],   B = [[0], [M_r^-1 J_inv^T]]

with f = M_r^-1 (J_inv^T tau - c_r), differentiated exactly by CasADi on plant.dynamics run on symbols (the one
model, as the planner's NLP). The Riccati recursion runs backwards on the trajectory's grid (zero-order hold
over dt, cost Q dt, R dt: the continuous problem's discretisation), from the infinite-horizon solution at the
final rest pose; the law is tau = tau_ff - K(t) (s - s_d), K = (R dt + B_d^T P B_d)^-1 B_d^T P A_d.

Schedule file ``<trajectory stem>.lqr.csv`` (beside the trajectory CSV, in the FMU's resources/ beside the
default one): line 1 ``# fivebar-lqr 1 key=value ...`` (robot, trajectory, fnv1a64 of the trajectory CSV's
bytes, rows, dt, q_pos, q_vel, r_tau), line 2 the header ``t,k11,k12,k13,k14,k21,k22,k23,k24``, then one row per
trajectory row: t_k = k dt and K(t_k) row-major, acting on (x - x_d, y - y_d, vx - vx_d, vy - vy_d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fivebar.controller import trajectory as trj
from fivebar.plant import dynamics as dyn
from fivebar.plant import exit_codes
from fivebar.plant.params import FiveBarParams

FORMAT = "fivebar-lqr"
VERSION = 1
SUFFIX = ".lqr.csv"
COLUMNS = ("t", "k11", "k12", "k13", "k14", "k21", "k22", "k23", "k24")
HEADER = ",".join(COLUMNS)
META_KEYS = ("robot", "trajectory", "fnv1a64", "rows", "dt", "q_pos", "q_vel", "r_tau")

# Cost weights (Bryson's rule: the inverse squares of what is acceptable): 0.1 mm of position error, 10 mm/s of
# velocity error and 0.1 N m of torque cost the same.
Q_POS = 1.0 / 1e-4 ** 2
Q_VEL = 1.0 / 1e-2 ** 2
R_TAU = 1.0 / 0.1 ** 2
EPS_SING = 0.05  # the band of eq. (9)'s feed-forward at the linearisation point (the controller's default)


class GainScheduleError(ValueError):
    """A gain schedule that cannot be played with its trajectory; the message names the file and the fault."""

    exit_status = exit_codes.BAD_INPUT


@dataclass
class GainSchedule:
    """K(t_k) (N, 2, 4) on the trajectory's grid and the file's line-1 metadata."""

    t: np.ndarray
    K: np.ndarray
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def rows(self) -> np.ndarray:
        """(N, 8): K row-major, as in the file (what the player interpolates)."""
        return self.K.reshape(len(self.t), 8)


def schedule_path(trajectory_csv: str | Path) -> Path:
    """Where the gain schedule of a trajectory lives: beside it, ``<stem>.lqr.csv``."""
    p = Path(trajectory_csv)
    stem = p.name[:-4] if p.name.endswith(".csv") else p.name
    return p.with_name(stem + SUFFIX)


def fnv1a64(data: bytes) -> int:
    """FNV-1a 64 of bytes (fmu_src/controller/reference.c ctrl_file_digest: the trajectory's fingerprint)."""
    h = 14695981039346656037
    for b in data:
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


# ------------------------------------------------------------------------------------------ the model

def _reduced_function(p: FiveBarParams, working_modes: tuple[int, int]):
    """CasADi (x, v, tau) -> (f = x'' of the reduced dynamics, df/d(x, x'), df/dtau): plant.dynamics on symbols."""
    from fivebar.controller.symbolic import Sym, casadi  # the one model on symbols, as the planner's NLP
    ca = casadi()
    X, V, T = (ca.SX.sym(n, 2) for n in ("x", "v", "tau"))

    def w(S):
        return np.array([Sym(S[0]), Sym(S[1])], dtype=object)

    s = dyn.State.from_pose(p, w(X), w(V), working_modes)
    aff = dyn.wbd_affine(p, s)
    from fivebar.plant import kinematics as kin
    Ji = kin.J_inv(p, s.qa, s.x)
    M = Ji.T @ aff.Wb + aff.Wd
    c = Ji.T @ aff.wb0 + aff.wd0
    g = Ji.T @ w(T) - c
    m = [[Sym.v(M[i, j]) for j in range(2)] for i in range(2)]
    gg = [Sym.v(g[0]), Sym.v(g[1])]
    det = m[0][0] * m[1][1] - m[0][1] * m[1][0]
    f = ca.vertcat((m[1][1] * gg[0] - m[0][1] * gg[1]) / det, (-m[1][0] * gg[0] + m[0][0] * gg[1]) / det)
    z = ca.vertcat(X, V)
    return ca.Function("fivebar_reduced", [X, V, T], [f, ca.jacobian(f, z), ca.jacobian(f, T)],
                       ["x", "v", "tau"], ["f", "df_dz", "df_dtau"])


def linearise(p: FiveBarParams, working_modes: tuple[int, int], x: np.ndarray, v: np.ndarray,
              tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f, A, B) at each sample (N, 2), (N, 4, 4), (N, 4, 2) of the reduced dynamics in s = (x, x')."""
    N = len(x)
    F = _reduced_function(p, tuple(working_modes)).map(N)
    f, dz, dt_ = (np.asarray(o) for o in F(*(np.ascontiguousarray(np.asarray(m, float).T) for m in (x, v, tau))))
    A = np.zeros((N, 4, 4))
    A[:, 0, 2] = A[:, 1, 3] = 1.0
    A[:, 2:, :] = dz.T.reshape(N, 4, 2).transpose(0, 2, 1)
    B = np.zeros((N, 4, 2))
    B[:, 2:, :] = dt_.T.reshape(N, 2, 2).transpose(0, 2, 1)
    return f.T, A, B


def expm_stack(E: np.ndarray) -> np.ndarray:
    """exp(E_k) of a stack of square matrices (N, n, n) at once: each scaled by 2^-s_k to a 1-norm <= 1/4,
    Taylor's polynomial of degree 16 (truncation < 1e-25 relative) in Horner's form, s_k squarings.
    scipy.linalg.expm's numbers to round-off (tests: a few ulp at the zero-order hold's norms) in numpy's batched
    products: scipy loops over the stack in Python (4600 matrices, ~0.5 s of `fivebar plan`)."""
    E = np.asarray(E, dtype=float)
    if not np.all(np.isfinite(E)):
        raise ValueError("expm_stack: the matrices have non-finite entries")
    norm = np.abs(E).sum(axis=-2).max(axis=-1)
    s = np.where(norm > 0.25, np.ceil(np.log2(np.maximum(norm, 0.25) / 0.25)), 0.0).astype(int)
    X = E / np.ldexp(1.0, s)[:, None, None]
    eye = np.eye(E.shape[-1])
    R = eye + X / 16.0
    for k in range(15, 0, -1):
        R = eye + (X @ R) / k
    for j in range(int(s.max(initial=0))):
        sq = s > j
        R[sq] = R[sq] @ R[sq]
    return R


def dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, tol: float = 1e-15,
         max_iter: int = 100) -> np.ndarray:
    """P of the discrete algebraic Riccati equation P = A^T P A - A^T P B (R + B^T P B)^-1 B^T P A + Q, by the
    structure-preserving doubling algorithm (quadratic convergence: ~10 doublings here): A_k+1 = A_k W A_k,
    G_k+1 = G_k + A_k W G_k A_k^T, H_k+1 = H_k + A_k^T H_k W A_k, W = (I + G_k H_k)^-1, from G_0 = B R^-1 B^T,
    H_0 = Q; H_k -> P. scipy.linalg.solve_discrete_are's P within ~1e-13 of max |P| (at the final rest pose its
    residual 2.4e-15 of max |P|, this one's 3.7e-16), without importing scipy.linalg (0.2 s of `fivebar plan`).
    ValueError if it does not converge (not stabilisable)."""
    n = A.shape[0]
    eye = np.eye(n)
    Ak, Gk, Hk = np.array(A, float), B @ np.linalg.solve(R, B.T), np.array(Q, float)
    for _ in range(max_iter):
        W = np.linalg.inv(eye + Gk @ Hk)
        A1 = Ak @ W @ Ak
        G1 = Gk + Ak @ W @ Gk @ Ak.T
        H1 = Hk + Ak.T @ Hk @ W @ Ak
        G1, H1 = 0.5 * (G1 + G1.T), 0.5 * (H1 + H1.T)
        if not np.all(np.isfinite(H1)):
            break
        done = np.max(np.abs(H1 - Hk)) <= tol * np.max(np.abs(H1))
        Ak, Gk, Hk = A1, G1, H1
        if done:
            return Hk
    raise ValueError("dare: the doubling did not converge (the pair (A, B) not stabilisable?)")


def riccati(A: np.ndarray, B: np.ndarray, dt: float, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K (N, 2, 4) of the finite-horizon LQR along (A_k, B_k), backwards from the infinite-horizon P at the end."""
    N = len(A)
    Qd, Rd = Q * dt, R * dt
    E = np.zeros((N, 6, 6))
    E[:, :4, :4], E[:, :4, 4:] = A * dt, B * dt
    Ed = expm_stack(E)  # zero-order hold of every step at once
    Ad, Bd = Ed[:, :4, :4], Ed[:, :4, 4:]
    P = dare(Ad[-1], Bd[-1], Qd, Rd)
    K = np.empty((N, 2, 4))
    for k in range(N - 1, -1, -1):
        BtP = Bd[k].T @ P
        Kk = np.linalg.solve(Rd + BtP @ Bd[k], BtP @ Ad[k])
        K[k] = Kk
        P = Qd + Ad[k].T @ P @ (Ad[k] - Bd[k] @ Kk)
        P = 0.5 * (P + P.T)
    return K


def compute(table: trj.TrajectoryTable, model: FiveBarParams, working_modes: tuple[int, int],
            q_pos: float = Q_POS, q_vel: float = Q_VEL, r_tau: float = R_TAU) -> GainSchedule:
    """The gain schedule of a trajectory (its table, with the robot it was planned for)."""
    from fivebar.controller.planner import feedforward
    tau_ff = feedforward(model, table.x, table.v, table.a, working_modes, EPS_SING)[0]
    _, A, B = linearise(model, working_modes, table.x, table.v, tau_ff)
    Q = np.diag([q_pos, q_pos, q_vel, q_vel])
    R = np.diag([r_tau, r_tau])
    K = riccati(A, B, table.dt, Q, R)
    csv = Path(table.path)
    meta = {"robot": model.name, "trajectory": csv.name, "fnv1a64": f"{fnv1a64(csv.read_bytes()):016x}",
            "rows": len(table.t), "dt": table.dt, "q_pos": q_pos, "q_vel": q_vel, "r_tau": r_tau}
    return GainSchedule(table.t.copy(), K, meta)


def write(schedule: GainSchedule, path: str | Path) -> Path:
    """Write the schedule file of the format above."""
    path = Path(path)
    m = schedule.meta
    line1 = f"# {FORMAT} {VERSION} " + " ".join(
        f"{k}={m[k]:.15g}" if isinstance(m[k], float) else f"{k}={m[k]}" for k in META_KEYS)
    data = np.column_stack((schedule.t, schedule.rows))
    np.savetxt(path, data, fmt=trj.FLOAT_FMT, delimiter=",", header=line1 + "\n" + HEADER, comments="")
    schedule.path = path
    return path


def write_for(trajectory_csv: str | Path, robot=None) -> Path:
    """Compute and write the schedule of a trajectory CSV beside it (the robot: its sidecar's, unless given)."""
    table = trj.load(trajectory_csv)
    side = trj.sidecar_path(trajectory_csv)
    pset = trj.planned_robot(table.meta, side) if robot is None else robot
    model = getattr(pset, "model", pset)
    return write(compute(table, model, tuple(table.meta["working_modes"])), schedule_path(trajectory_csv))


# ------------------------------------------------------------------------------------------ reading, checking

def load(path: str | Path) -> GainSchedule:
    """Read and validate a schedule file on its own (checks against its trajectory: ``check``)."""
    path = Path(path)
    if not path.is_file():
        raise GainScheduleError(f"{path}: no such file (the gain schedule of ctrl.law = 4; write it with "
                                "fivebar plan)")
    lines = path.read_text().splitlines()
    if len(lines) < 4:
        raise GainScheduleError(f"{path}: {max(len(lines) - 2, 0)} data row(s); at least 2 are needed")
    words = lines[0].split()
    if len(words) < 3 or words[0] != "#" or words[1] != FORMAT or words[2] != str(VERSION):
        raise GainScheduleError(f"{path}:1: '{lines[0][:80]}' is not '# {FORMAT} {VERSION} ...'")
    meta: dict = {}
    for wd in words[3:]:
        k, _, v = wd.partition("=")
        meta[k] = v
    for k in META_KEYS:
        if k not in meta:
            raise GainScheduleError(f"{path}:1: no '{k}='")
    try:
        meta["rows"] = int(meta["rows"])
        for k in ("dt", "q_pos", "q_vel", "r_tau"):
            meta[k] = float(meta[k])
        int(meta["fnv1a64"], 16)
    except ValueError:
        raise GainScheduleError(f"{path}:1: a value of '{lines[0][:120]}' is not a number") from None
    if [h.strip() for h in lines[1].split(",")] != list(COLUMNS):
        raise GainScheduleError(f"{path}:2: header is '{lines[1][:80]}', expected '{HEADER}'")
    rows = []
    for i, line in enumerate(lines[2:], start=3):
        cells = line.split(",")
        if len(cells) != len(COLUMNS):
            raise GainScheduleError(f"{path}:{i}: {len(cells)} values, expected {len(COLUMNS)} ({HEADER})")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise GainScheduleError(f"{path}:{i}: not a number in '{line[:80]}'") from None
        bad = [COLUMNS[j] for j, v in enumerate(vals) if not math.isfinite(v)]
        if bad:
            raise GainScheduleError(f"{path}:{i}: {bad[0]} = {vals[COLUMNS.index(bad[0])]} is not finite")
        rows.append(vals)
    data = np.array(rows)
    off = np.abs(data[:, 0] - np.arange(len(data)) * meta["dt"])
    j = int(np.argmax(off))
    if off[j] > 1e-9 + 1e-12 * abs(data[j, 0]):
        raise GainScheduleError(f"{path}:{j + 3}: t = {data[j, 0]:.12g} is off its grid k dt = {j * meta['dt']:.12g} "
                                f"(dt = {meta['dt']:g} s, line 1)")
    if len(data) != meta["rows"]:
        raise GainScheduleError(f"{path}: {len(data)} data rows, line 1 says rows={meta['rows']}")
    return GainSchedule(data[:, 0], data[:, 1:].reshape(-1, 2, 4), meta, path)


def check(schedule: GainSchedule, trajectory_csv: str | Path, n_rows: int, dt: float,
          robot_name: str | None = None) -> None:
    """GainScheduleError unless the schedule is the one of this trajectory: its length, its duration (dt), the
    trajectory's bytes (fnv1a64) and, when known, its robot (the sidecar's name). Same order and words as the
    C FMU's (fmu_src/controller/lqr.c)."""
    path, m, csv = schedule.path, schedule.meta, Path(trajectory_csv)
    n = len(schedule.t)
    if n != n_rows:
        raise GainScheduleError(f"{path}: {n} rows, but the trajectory {csv.name} has {n_rows}: not its schedule "
                                "(rewrite it with fivebar plan)")
    if abs(m["dt"] - dt) > 1e-12:
        raise GainScheduleError(f"{path}: dt = {m['dt']:g} s ({(n - 1) * m['dt']:g} s long), but the trajectory "
                                f"{csv.name} has dt = {dt:g} s ({(n_rows - 1) * dt:g} s long)")
    if robot_name is not None and m["robot"] != robot_name:
        raise GainScheduleError(f"{path}: computed for robot {m['robot']}, but the trajectory {csv.name} was "
                                f"planned for {robot_name}")
    digest = f"{fnv1a64(csv.read_bytes()):016x}"
    if m["fnv1a64"] != digest:
        raise GainScheduleError(f"{path}: computed for trajectory {m['trajectory']} of robot {m['robot']} "
                                f"(fnv1a64 {m['fnv1a64']}), but {csv} has fnv1a64 {digest}: not its schedule "
                                "(rewrite it with fivebar plan)")


def load_for(trajectory_csv: str | Path, n_rows: int, dt: float, robot_name: str | None = None) -> GainSchedule:
    """The schedule beside a trajectory, read and checked against it."""
    s = load(schedule_path(trajectory_csv))
    check(s, trajectory_csv, n_rows, dt, robot_name)
    return s


def status_beside(trajectory_csv: str | Path, table: trj.TrajectoryTable) -> dict | None:
    """`fivebar check`'s verdict on the schedule beside a trajectory: None when there is none, else its path,
    whether it is the trajectory's (load_for) and the reason when it is not."""
    path = schedule_path(trajectory_csv)
    if not path.is_file():
        return None
    robot = (table.meta.get("robot") or {}).get("name") or table.meta.get("params")
    try:
        s = load_for(trajectory_csv, len(table.t), table.dt, robot)
    except GainScheduleError as exc:
        return {"path": str(path), "ok": False, "problem": str(exc)}
    return {"path": str(path), "ok": True, "problem": None, "rows": len(s.t), "robot": s.meta["robot"]}


__all__ = ["GainSchedule", "GainScheduleError", "schedule_path", "compute", "write", "write_for", "load", "check",
           "load_for", "status_beside", "linearise", "expm_stack", "dare", "riccati", "fnv1a64", "SUFFIX", "Q_POS",
           "Q_VEL", "R_TAU"]
