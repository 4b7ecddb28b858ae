"""The DGM estimate near the Type 2 locus: branch rules compared on the closed loop (issue 22).

    python -m controller.dgm_study [--quick] [--campaign N] [--rules reference,predicted,plan,quadfit]

The paper's law with the pose estimated by the DGM of the encoders (est.method 0, no dynamic model), at
2^17 counts/rev, on the shipped t_s-criterion trajectories (dextar_like and vertical_like) and on a small
campaign of perturbed controllers (lengths +-0.1 mm, masses +-10 %, payload, initial offset; the campaign's
draws, ssp.campaign.draw), once per branch rule of the estimate in the band |kappa| < est.eps
(controller.estimators.BRANCH_RULES). The rule is a study-only choice: the controller FMU has one rule.
Printed per rule: crossed, peak true |x - x_d|, peak estimated |x_est - x_d|, the assembly modes.
The measured table is in docs/dgm_near_locus.md.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from controller import closed_loop as cl
from controller import estimators as est
from controller.python_controller import PythonController

DATA = Path(__file__).resolve().parent / "data"
TRAJECTORIES = {"dextar_like": (DATA / "default_crossing.csv", "dextar_like"),
                "vertical_like": (DATA / "vertical_like_crossing.csv", "vertical_like")}


class StudyController(PythonController):
    """The Python controller with the DGM estimator's branch rule chosen (the study's only knob)."""

    def __init__(self, params, rule: str, velocity: str, crossings, log=None):
        super().__init__(params, log=log)
        self.rule, self.velocity, self.crossings = rule, velocity, crossings

    def _start(self, t, meas, x_d, v_d):
        e = super()._start(t, meas, x_d, v_d)
        if isinstance(self.estimator, est.DGMEstimator):
            self.estimator.branch_rule = self.rule
            self.estimator.velocity = self.velocity
            self.estimator.crossings = self.crossings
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
    """The controller-side draws of campaign run `index` (lengths, masses), and the plant's payload and start."""
    from ssp.campaign import draw
    from ssp.scenario import Scenario as SspScenario
    draws, plant, ctrl, _ = draw(seed, index, ("inertia", "lengths", "payload", "offset"),
                                 SspScenario(law="paper", estimator="dgm"))
    ctrl = {k: v for k, v in ctrl.items() if k != "est.model_std"}
    return {"mismatch": ctrl, "payload": float(draws.get("payload", 0.0)),
            "init_offset": (float(draws.get("offset_x", 0.0)), float(draws.get("offset_y", 0.0)))}


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    ref, pset = TRAJECTORIES[case["trajectory"]]
    sc = cl.Scenario(law=0, method=0, pose_source=0, ref_file=str(ref), parameter_set=pset,
                     h_max=case.get("h_max", 1e-4), settle_time=case.get("settle_time", 0.5),
                     mismatch=case.get("mismatch", {}), payload=case.get("payload", 0.0),
                     init_offset=tuple(case.get("init_offset", (0.0, 0.0))))
    crossings = crossings_of(ref)
    log: list[str] = []
    res = cl.run(sc, controller_factory=lambda params, log=None: _factory(params, case["rule"], case["velocity"], crossings, log))
    m = res.metrics
    return {"rule": case["rule"], "velocity": case["velocity"], "trajectory": case["trajectory"], "run": case.get("run", ""),
            "crossed": bool(m["crossed"]), "modes_ok": bool(m["modes_as_planned"]), "reason": m["reason"],
            "peak_error_mm": m["peak_error_mm"], "peak_est_error_mm": estimated_peak_mm(res.series),
            "actual_modes": m["actual_modes"], "final_status": m["final_status"]}


def _factory(params, rule, velocity, crossings, log):
    c = StudyController(params, rule, velocity, crossings, log=log)
    c.initialize()
    return c


def cases(rules: list[str], velocities: list[str], quick: bool, n_campaign: int, seed: int) -> list[dict[str, Any]]:
    h = {"h_max": 5e-4, "settle_time": 0.3} if quick else {}
    out = [{"rule": r, "velocity": v, "trajectory": t, **h} for v in velocities for r in rules for t in TRAJECTORIES]
    for i in range(n_campaign):
        draws = campaign_mismatch(seed, i)
        out += [{"rule": r, "velocity": v, "trajectory": "dextar_like", "run": i, **draws, **h}
                for v in velocities for r in rules]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rules", default=",".join(est.BRANCH_RULES))
    ap.add_argument("--velocity", default="fit,filter", help="the DGM velocity: fit (parabola), filter (50 Hz)")
    ap.add_argument("--quick", action="store_true", help="plant step 0.5 ms, 0.3 s settle")
    ap.add_argument("--campaign", type=int, default=0, help="perturbed runs on dextar_like per rule")
    ap.add_argument("--seed", type=int, default=2201)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    todo = cases(a.rules.split(","), a.velocity.split(","), a.quick, a.campaign, a.seed)
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_case, todo))
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'rule':10} {'velocity':8} {'trajectory':14} {'run':>4} {'crossed':8} {'peak |x-x_d| mm':>16} "
          f"{'peak |x_est-x_d| mm':>20}  modes")
    for r in rows:
        print(f"{r['rule']:10} {r['velocity']:8} {r['trajectory']:14} {str(r['run']):>4} {'yes' if r['crossed'] else 'NO':8} "
              f"{r['peak_error_mm']:16.3f} {r['peak_est_error_mm']:20.3f}  {r['actual_modes']} {r['reason']}")
    if a.campaign:
        print("campaign (dextar_like, lengths +-0.1 mm, masses +-10 %, payload, offset):")
        for rule, vel in [(r, v) for v in a.velocity.split(",") for r in a.rules.split(",")]:
            rr = [r for r in rows if r["rule"] == rule and r["velocity"] == vel and r["run"] != ""]
            print(f"  {rule:10} {vel:8} crossed {sum(r['crossed'] for r in rr)}/{len(rr)}, "
                  f"modes as planned {sum(r['modes_ok'] for r in rr)}/{len(rr)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
