"""The DGM estimate near the Type 2 locus: branch rules compared on the closed loop (issue 22).

    python -m fivebar.ssp.dgm_study [--campaign N] [--rules reference,predicted,plan,quadfit] [--eps 0.2,0.05]

The paper's law with the pose estimated by the DGM of the encoders (est.method 0, no dynamic model), at
2^17 counts/rev, on the shipped t_s-criterion trajectories (dextar_like and vertical_like) and on a small
campaign of perturbed controllers (the campaign's draws, ssp.campaign.draw: lengths +-0.1 mm, masses +-10 %,
payload, initial offset; encoder noise and offsets and the one-step delay are the co-simulation campaign's,
not this Python loop's: `fivebar campaign`), once per branch rule of the estimate in the band |kappa| < est.eps:

    reference  the branch nearest the reference pose x_d(t_k) (controller.estimators.DGMEstimator: the design)
    predicted  the branch nearest the predicted pose x_{k-1} + H v_{k-1} (the project's rule before issue 22)
    plan       the planned assembly mode at t (the trajectory sidecar's crossings t*, mode before / after)
    quadfit    the branch flips once per pass through the band, when the parabola fitted to h^2 (the DGM
               circles' half-chord squared) of the last FIT_WINDOW readings turns up (the locus passed)

The alternatives live here only (StudyDGM): the controller (both layers) has the one rule the study picked.
Printed per rule: crossed, peak true |x - x_d|, peak estimated |x_est - x_d|, the assembly modes; the measured
table is in docs/dgm_near_locus.md.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from fivebar.controller import closed_loop as cl
from fivebar.controller import estimators as est
from fivebar.controller import trajectory as trajectory_file
from fivebar.controller.python_controller import PythonController
from fivebar.plant import kinematics as kin

DATA = trajectory_file.DATA_DIR  # the shipped trajectories (controller/data)
TRAJECTORIES = {"dextar_like": (DATA / "default_crossing.csv", "dextar_like"),
                "vertical_like": (DATA / "vertical_like_crossing.csv", "vertical_like")}
RULES = ("reference", "predicted", "plan", "quadfit")
FIT_WINDOW = 15  # readings of the quadfit rule's parabola (15 ms)


class StudyDGM(est.DGMEstimator):
    """The DGM estimator with the study's alternative rules in the band and, "filter", the old velocity."""

    rule, velocity = "reference", "fit"
    crossings: tuple[tuple[float, int, int], ...] = ()
    fit_t: list
    fit_h2: list
    fit_slope, fit_flipped = 0.0, False

    def _branch(self, t, meas, xp, xm):
        if self.rule == "quadfit":
            self._fit_push(t, meas.q)
            if abs(self.kappa) >= self.eps:
                self.fit_flipped = False
        return super()._branch(t, meas, xp, xm)

    def _branch_in_band(self, t, meas, xp, xm):
        if self.rule == "predicted":
            return est._nearest(xp, xm, self.x_pred, self.mode), "nearest the predicted pose"
        if self.rule == "plan" and self.crossings:
            tc, before, after = min(self.crossings, key=lambda c: abs(c[0] - t))
            return (before if t < tc else after), f"planned mode change at t* = {tc:.4f} s"
        if self.rule == "quadfit":
            old, self.fit_slope = self.fit_slope, self._fit_slope()
            if old < 0.0 <= self.fit_slope and not self.fit_flipped:
                self.fit_flipped = True
                return -self.mode, "quadratic fit of h^2: the locus passed"
            return self.mode, "quadratic fit of h^2: the locus not passed"
        return super()._branch_in_band(t, meas, xp, xm)

    def _velocity(self, t, x, flipped):
        if self.velocity == "filter":  # the old estimate: the 50 Hz low-pass of the finite difference
            if self.H > 0.0:
                alpha = 1.0 - np.exp(-2.0 * np.pi * self.fc * self.H)
                self.v = self.v + alpha * ((x - self.x) / self.H - self.v)
            return
        super()._velocity(t, x, flipped)

    def _fit_push(self, t, q):
        e1, e2 = kin.elbows(self.p, q)
        l1, l2 = self.p.leg1.ld, self.p.leg2.ld
        e = float(np.hypot(*(e2 - e1)))
        a = (l1 * l1 - l2 * l2 + e * e) / (2.0 * e)
        self.fit_t.append(t)
        self.fit_h2.append(l1 * l1 - a * a)  # unclamped: negative where the circles miss
        del self.fit_t[:-FIT_WINDOW], self.fit_h2[:-FIT_WINDOW]

    def _fit_slope(self):
        """d(h^2)/dt now, from the least-squares parabola through the last FIT_WINDOW readings (0 when fewer)."""
        if len(self.fit_t) < FIT_WINDOW:
            return 0.0
        return est.quadratic_slope(self.fit_t, self.fit_h2)


class StudyController(PythonController):
    """The Python controller with the DGM estimator's branch rule chosen (the study's knobs)."""

    def __init__(self, params, rule: str, velocity: str, crossings, log=None):
        super().__init__(params, log=log)
        self.rule, self.velocity, self.crossings = rule, velocity, crossings

    def _start(self, t, meas, x_d, v_d):
        e = super()._start(t, meas, x_d, v_d)
        if type(self.estimator) is est.DGMEstimator:
            self.estimator.__class__ = StudyDGM
            self.estimator.rule, self.estimator.velocity = self.rule, self.velocity
            self.estimator.crossings = self.crossings
            self.estimator.fit_t, self.estimator.fit_h2 = [], []
        return e


def crossings_of(ref_file: Path) -> tuple[tuple[float, int, int], ...]:
    meta = json.loads(ref_file.with_suffix(".json").read_text())
    return tuple((float(c["t"]), int(c["assembly_mode_before"]), int(c["assembly_mode_after"]))
                 for c in meta.get("crossings", ()))


def estimated_peak_mm(S: dict[str, np.ndarray]) -> float:
    ok = S["status"] == 0
    e = np.hypot(S["x_est"] - S["x_d"], S["y_est"] - S["y_d"])
    return float(e[ok].max() * 1e3) if ok.any() else float("nan")


def campaign_mismatch(seed: int, index: int) -> dict[str, Any]:
    """The draws of campaign run `index` with every perturbation (ssp.campaign.draw): the controller's lengths and
    masses, the plant's payload, start, encoder offsets and noise seed, and the one-step delay."""
    from fivebar.ssp.campaign import ENCODER_NOISE, PERTURBATIONS, draw
    from fivebar.ssp.scenario import Scenario as SspScenario
    draws, plant, ctrl, master = draw(seed, index, PERTURBATIONS, SspScenario(law="paper", estimator="dgm"))
    ctrl = {k: v for k, v in ctrl.items() if k != "est.model_std"}
    return {"mismatch": ctrl, "payload": float(draws.get("payload", 0.0)),
            "init_offset": (float(draws.get("offset_x", 0.0)), float(draws.get("offset_y", 0.0))),
            "encoder_offset": (float(plant.get("encoder.offset1", 0.0)), float(plant.get("encoder.offset2", 0.0))),
            "noise_std": ENCODER_NOISE if "noise_seed" in draws else 0.0, "noise_seed": int(draws.get("noise_seed", 0)),
            "delay": 1 if master == "jacobi" else 0}


class _SensorPlant:
    """plant.simulation.Plant with the campaign's encoder faults: offsets added to the readings, then Gaussian
    noise (the co-simulation plant's encoder.offset1/2, encoder.noise_std; this noise is not bit-equal to it)."""

    def __init__(self, plant, offsets, noise_std, seed):
        self.plant, self.offsets, self.noise_std = plant, offsets, noise_std
        self.rng = np.random.default_rng(seed)

    def outputs(self):
        y = dict(self.plant.outputs())
        for key, off in zip(("q11", "q21"), self.offsets):
            y[key] = y[key] + off + (self.rng.normal(0.0, self.noise_std) if self.noise_std else 0.0)
        return y

    def step(self, tau, H):
        self.plant.step(tau, H)


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    ref, pset = TRAJECTORIES[case["trajectory"]]
    sc = cl.Scenario(law=0, method=0, pose_source=0, ref_file=str(ref), parameter_set=pset,
                     h_max=case.get("h_max", 1e-4), settle_time=case.get("settle_time", 0.5),
                     mismatch=case.get("mismatch", {}), payload=case.get("payload", 0.0),
                     init_offset=tuple(case.get("init_offset", (0.0, 0.0))),
                     controller_params={"est.eps": case["eps"]}, delay=case.get("delay", 0))
    crossings = crossings_of(ref)

    def plant_factory(*args):
        return _SensorPlant(cl.python_plant_factory(*args), case.get("encoder_offset", (0.0, 0.0)),
                            case.get("noise_std", 0.0), case.get("noise_seed", 0))

    res = cl.run(sc, controller_factory=lambda params, log=None: _factory(params, case["rule"], case["velocity"],
                                                                         crossings, log), plant_factory=plant_factory)
    m = res.metrics
    return {"rule": case["rule"], "velocity": case["velocity"], "eps": case["eps"], "trajectory": case["trajectory"], "run": case.get("run", ""),
            "crossed": bool(m["crossed"]), "modes_ok": bool(m["modes_as_planned"]), "reason": m["reason"],
            "peak_error_mm": m["peak_error_mm"], "peak_est_error_mm": estimated_peak_mm(res.series),
            "actual_modes": m["actual_modes"], "final_status": m["final_status"]}


def _factory(params, rule, velocity, crossings, log):
    c = StudyController(params, rule, velocity, crossings, log=log)
    c.initialize()
    return c


def variants(rules: list[str], velocities: list[str], eps: list[float]) -> list[dict[str, Any]]:
    return [{"rule": r, "velocity": v, "eps": e} for e in eps for v in velocities for r in rules]


def cases(rules: list[str], velocities: list[str], eps: list[float], quick: bool, n_campaign: int,
          seed: int) -> list[dict[str, Any]]:
    h = {"h_max": 5e-4, "settle_time": 0.3} if quick else {}
    out = [{**k, "trajectory": t, **h} for k in variants(rules, velocities, eps) for t in TRAJECTORIES]
    for i in range(n_campaign):
        draws = campaign_mismatch(seed, i)
        out += [{**k, "trajectory": "dextar_like", "run": i, **draws, **h} for k in variants(rules, velocities, eps)]
    return out


def _modes(r: dict[str, Any]) -> str:
    m = r["actual_modes"]
    return str(m) if len(m) <= 6 else f"{m[:3]} ... ({len(m)} modes)"


def main(argv: list[str] | None = None) -> int:
    from fivebar.ssp.cli_args import names
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rules", type=names(RULES, "rules"), default=",".join(RULES))
    ap.add_argument("--velocity", type=names(("fit", "filter"), "velocities"), default="fit",
                    help="the DGM velocity: fit (parabola over 10 poses, the design), filter (50 Hz, the old one)")
    ap.add_argument("--eps", default="0.2", help="comma list of est.eps values (the band)")
    ap.add_argument("--quick", action="store_true", help="plant step 0.5 ms, 0.3 s settle")
    ap.add_argument("--campaign", type=int, default=0, help="perturbed runs on dextar_like per rule")
    ap.add_argument("--seed", type=int, default=2201)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        eps = [float(e) for e in a.eps.split(",")]
    except ValueError:
        ap.error(f"--eps {a.eps!r}: a comma list of numbers")
    todo = cases(list(a.rules), list(a.velocity), eps, a.quick, a.campaign, a.seed)
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_case, todo))
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'rule':10} {'velocity':8} {'eps':>5} {'trajectory':14} {'run':>4} {'crossed':8} {'peak |x-x_d| mm':>16} "
          f"{'peak |x_est-x_d| mm':>20}  modes")
    for r in rows:
        print(f"{r['rule']:10} {r['velocity']:8} {r['eps']:5.2f} {r['trajectory']:14} {str(r['run']):>4} "
              f"{'yes' if r['crossed'] else 'NO':8} {r['peak_error_mm']:16.3f} {r['peak_est_error_mm']:20.3f}  "
              f"{_modes(r)} {'' if r['crossed'] else r['reason'][:80]}")
    if a.campaign:
        print(f"campaign (dextar_like, seed {a.seed}, {a.campaign} runs, every perturbation):")
        for k in variants(list(a.rules), list(a.velocity), eps):
            rr = [r for r in rows if all(r[n] == k[n] for n in k) and r["run"] != ""]
            print(f"  {k['rule']:10} {k['velocity']:8} eps {k['eps']:.2f}: crossed {sum(r['crossed'] for r in rr)}/"
                  f"{len(rr)}, modes as planned {sum(r['modes_ok'] for r in rr)}/{len(rr)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
