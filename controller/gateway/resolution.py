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

Bound. The torque error is a disturbance of at most ``e_tau`` per joint. Through the plant it is an end-effector
acceleration ``delta_a = G(q) delta_tau`` with ``G = d(x'')/d(tau)`` (finite through Type 2: the full-coordinate
DAE stays regular), so ``|delta_a| <= g_max sqrt(2) e_tau`` with ``g_max = max ||G||_2`` along the path. The
Cartesian CTC closes ``e'' + Kd e' + Kp e = delta_a``; with the critically damped gains (Kd^2 = 4 Kp, the
project's 60 / 900) its impulse response ``t exp(-Kd t / 2)`` is non-negative, so its L1 norm is its DC gain
``1 / Kp`` and ``|delta_x| <= g_max sqrt(2) e_tau / Kp`` at every instant (for any e_tau history). This is a
linearized bound: it holds while both runs stay close, which they do when it is small.
"""

from __future__ import annotations

import math

import numpy as np

from controller.gateway.config import GatewayConfig


def torque_error(cfg: GatewayConfig, tau_peak: float) -> float:
    """Largest joint-torque error the command payload can add [N m], for torques up to ``tau_peak``."""
    if cfg.protocol == "cia402":
        return max(ax.gear_ratio * ax.rated_torque / 1000.0 / 2.0 for ax in cfg.axes)
    return max(ax.gear_ratio * 2.0 ** -24 * tau_peak / ax.gear_ratio for ax in cfg.axes)


def max_gain(ref_file: str | None = None, parameter_set: str = "dextar_like", dt: float = 0.01) -> float:
    """g_max = max ||d(x'')/d(tau)||_2 along the reference path [m/s^2 per N m] (plant without friction)."""
    from controller.python_controller import DEFAULT_REF_FILE
    from controller.reference_player import ReferencePlayer
    from plant.params import load
    from plant.simulation import _Model, initial_state

    p = load(parameter_set).model
    m = _Model(p, False)
    player = ReferencePlayer(ref_file or DEFAULT_REF_FILE)
    wm = tuple(player.meta.get("working_modes", (-1, 1)))
    g = 0.0
    for t in np.arange(0.0, player.duration + 1e-9, dt):
        x, _, _ = player.sample(t)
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


def deviation_bound(cfg: GatewayConfig, tau_peak: float, Kp: float = 900.0, ref_file: str | None = None) -> float:
    """|x_gateway - x_cosim| bound [m]: g_max sqrt(2) e_tau / Kp (see the module docstring)."""
    return max_gain(ref_file) * math.sqrt(2.0) * torque_error(cfg, tau_peak) / Kp
