"""How far a run through the CAN payloads may drift from the plain co-simulation of the same scenario.

What the payloads change, per protocol (design decision, see ``config``):

* position feedback: CiA 402 0x6064 INTEGER32 counts of the motor encoder, ODrive float32 turns. With
  ``counts_per_rev`` equal to the plant's ``encoder.counts_per_rev``, gear 1 and offset 0, both carry the plant's
  already-quantized angle exactly (a multiple of 2^-17 turn is an integer count, and a float32 with 24 bits of
  mantissa holds it exactly below 2^7 turns): the error is a few double ulps, zero for this purpose. Velocity:
  0x606C at 0.001 count/s (4.8e-8 rad/s) or float32 (relative 2^-24): negligible beside the torque.
* torque command: CiA 402 0x6071 INTEGER16 per-mille of the rated torque: the joint torque is rounded to
  ``d_tau = gear * rated_torque / 1000`` (1 mN m for rated 1 N m), an error of at most d_tau / 2 per joint.
  ODrive float32 N m: at most ``|tau| 2^-24`` per joint.

Bound: two terms, each linearized about the planned path (the runs stay close, which they do when it is small).

1. Torque. The torque error is a disturbance of at most ``e_tau`` per joint. Through the plant it is an
   end-effector acceleration ``delta_a = G(q) delta_tau`` with ``G = d(x'')/d(tau)`` (finite through Type 2: the
   full-coordinate DAE stays regular), so ``|delta_a| <= g_max sqrt(2) e_tau`` with ``g_max = max ||G||_2`` along
   the path. Where the controller sees the deviation, the Cartesian CTC closes ``e'' + Kd e' + Kp e = delta_a``;
   with the critically damped gains (Kd^2 = 4 Kp, the project's 60 / 900) its impulse response
   ``t exp(-Kd t / 2)`` is non-negative, so its L1 norm is its DC gain ``1 / Kp``: ``g_max sqrt(2) e_tau / Kp``.

2. Encoder cell. The controller does not see the true joints but the plant's encoder counts (``Dq = 2 pi /
   encoder.counts_per_rev`` per joint; the payloads carry them exactly, see above). Two runs whose joints differ
   by less than one count read the same counts wherever neither sits on a count edge, so their controllers act
   alike and nothing pulls the runs together: a deviation inside one cell is not corrected (measured: the ODrive
   run's deviation stays frozen at rest, 1e-9 m here and 2.6e-7 m on an earlier trajectory, where term 1 alone
   was 3.2e-10 m; the torque rounding moves the joints within the cell, Coulomb friction and the stalled loop
   keep them there). Where a count edge falls between the two runs, their readings differ by one count, which
   the estimate passes on and the loop follows with the DC gain 1 of ``Kp / (s^2 + Kd s + Kp)`` (non-negative
   impulse response, as above; the estimate assumed to follow the measurement without overshoot). Either way
   the deviation in joint space is at most one cell per joint, ``sqrt(2) Dq``, in Cartesian space
   ``j_max sqrt(2) Dq`` with ``j_max = max ||dx/dq_a||_2 = max ||A_r^-1 B||_2`` along the path.

What it covers: every instant of the run where the planned pose is out of the controller's singular band
(|kappa| >= ctrl.eps_sing). Inside the band (the few tens of ms around each crossing) ``A_r^-1 B`` is unbounded
along t_s: one count there is no bound on the pose, and the EKF carries the estimate along t_s with its model
(design section 9); the bound claims nothing there, and whether both runs cross alike is the verdict's to judge
(controller.metrics). Not covered: a run that leaves the linear regime (a fault, a lost crossing); an ideal
encoder (counts_per_rev 0) with the ODrive's float32 position (relative 2^-24 of the turns, not counted).
"""

from __future__ import annotations

import math

import numpy as np

from fivebar.controller.gateway.config import GatewayConfig


def torque_error(cfg: GatewayConfig, tau_peak: float) -> float:
    """Largest joint-torque error the command payload can add [N m], for torques up to ``tau_peak``."""
    if cfg.protocol == "cia402":
        return max(ax.gear_ratio * ax.rated_torque / 1000.0 / 2.0 for ax in cfg.axes)
    return max(ax.gear_ratio * 2.0 ** -24 * tau_peak / ax.gear_ratio for ax in cfg.axes)


def _path_poses(ref_file: str | None, dt: float):
    """The reference player's poses every dt along the path, and its working modes."""
    from fivebar.controller.python_controller import DEFAULT_REF_FILE
    from fivebar.controller.reference_player import ReferencePlayer

    player = ReferencePlayer(ref_file or DEFAULT_REF_FILE)
    wm = tuple(player.meta.get("working_modes", (-1, 1)))
    return [player.sample(t)[0] for t in np.arange(0.0, player.duration + 1e-9, dt)], wm


def max_gain(ref_file: str | None = None, parameter_set: str = "dextar_like", dt: float = 0.01) -> float:
    """g_max = max ||d(x'')/d(tau)||_2 along the reference path [m/s^2 per N m] (plant without friction)."""
    from fivebar.plant.params import load
    from fivebar.plant.simulation import _Model, initial_state

    p = load(parameter_set).model
    m = _Model(p, False)
    poses, wm = _path_poses(ref_file, dt)
    g = 0.0
    for x in poses:
        q, _ = initial_state(p, x, wm)
        q = [float(v) for v in q]
        z = [0.0] * 4
        a0 = m.accel(q, z, 0.0, 0.0)
        # x'' = lp n(q11) q11'' + ld n(p1) p1'' at rest (the velocity terms do not depend on tau)
        J = np.array([[-p.leg1.lp * math.sin(q[0]), -p.leg1.ld * math.sin(q[1])],
                      [p.leg1.lp * math.cos(q[0]), p.leg1.ld * math.cos(q[1])]])
        cols = []
        for e in ((1.0, 0.0), (0.0, 1.0)):
            a = m.accel(q, z, *e)
            cols.append(J @ np.array([a[0] - a0[0], a[1] - a0[1]]))
        g = max(g, float(np.linalg.norm(np.array(cols).T, 2)))
    return g


def max_pose_gain(ref_file: str | None = None, parameter_set: str = "dextar_like", dt: float = 0.001) -> float:
    """j_max = max ||dx/dq_a||_2 = ||A_r^-1 B||_2 [m/rad] along the reference path, where the planned pose is
    out of the singular band (|kappa| >= ctrl.eps_sing; inside it the DGM's gain is unbounded along t_s)."""
    from fivebar.plant import kinematics as kin
    from fivebar.plant.params import load

    p = load(parameter_set).model
    eps = eps_sing(parameter_set)
    poses, wm = _path_poses(ref_file, dt)
    j = 0.0
    for x in poses:
        qa = kin.igm(p, x, wm)
        if abs(kin.kappa(p, qa, x)) < eps:
            continue
        j = max(j, float(np.linalg.norm(np.linalg.solve(kin.A_r(p, qa, x), kin.B(p, qa, x)), 2)))
    return j


def encoder_cell(parameter_set: str = "dextar_like") -> float:
    """Dq = 2 pi / encoder.counts_per_rev [rad]: one count of the plant's encoders (0 for an ideal encoder)."""
    from fivebar.plant.params import load

    n = float(load(parameter_set).sensors.get("encoder.counts_per_rev", 0))
    return 2.0 * math.pi / n if n > 0 else 0.0


def torque_bound(cfg: GatewayConfig, tau_peak: float, Kp: float = 900.0, ref_file: str | None = None) -> float:
    """Term 1 [m]: g_max sqrt(2) e_tau / Kp, what the command payload's torque resolution can move the pose."""
    return max_gain(ref_file) * math.sqrt(2.0) * torque_error(cfg, tau_peak) / Kp


def cell_bound(ref_file: str | None = None) -> float:
    """Term 2 [m]: j_max sqrt(2) Dq, one encoder count per joint through the pose's gain out of the band."""
    return max_pose_gain(ref_file) * math.sqrt(2.0) * encoder_cell()


def eps_sing(parameter_set: str = "dextar_like") -> float:
    """The controller's singular band half-width |kappa| < ctrl.eps_sing, inside which the bound claims nothing."""
    from fivebar.plant.params import load

    return float(load(parameter_set).control.get("ctrl.eps_sing", 0.05))


def terms(cfg: GatewayConfig, tau_peak: float, Kp: float = 900.0, ref_file: str | None = None) -> dict[str, float]:
    """The bound's two terms and their sum [m], for a report (``format_terms``)."""
    t1, t2 = torque_bound(cfg, tau_peak, Kp, ref_file), cell_bound(ref_file)
    return {"torque_payload_m": t1, "encoder_cell_m": t2, "bound_m": t1 + t2}


def format_terms(t: dict[str, float]) -> str:
    return (f"bound {t['bound_m'] * 1e6:.3g} um out of the singular band = torque payload "
            f"{t['torque_payload_m'] * 1e6:.3g} um + encoder cell {t['encoder_cell_m'] * 1e6:.3g} um")


def deviation_bound(cfg: GatewayConfig, tau_peak: float, Kp: float = 900.0, ref_file: str | None = None) -> float:
    """|x_gateway - x_cosim| bound [m] out of the singular band: g_max sqrt(2) e_tau / Kp + j_max sqrt(2) Dq
    (torque payload + encoder cell; see the module docstring for what it covers)."""
    return torque_bound(cfg, tau_peak, Kp, ref_file) + cell_bound(ref_file)
