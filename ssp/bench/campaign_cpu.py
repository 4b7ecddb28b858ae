"""CPU per campaign run in one process, for a shared machine where wall times mean little (docs/performance.md,
"Issue 27: the fused camera's correction ..."):

    python -m fivebar.ssp.bench.campaign_cpu ab ROUNDS N DIR_A DIR_B
        ``ssp.campaign.run_chunk`` of N runs (seed 1 + round), ekf and fused with every perturbation and fused with a
        150 ms camera, on the FMUs of two builds (each DIR holds FiveBarController.fmu, FiveBarPlant.fmu, fmi3/),
        alternated chunk by chunk: median CPU (time.process_time) per run, crossings, verdicts equal per chunk.
    python -m fivebar.ssp.bench.campaign_cpu estimate OLD_MODULE LATENCY_MS...
        the fused estimator of this checkout against another version of controller/estimator_fused.py (a file,
        e.g. ``git show 7bb0b91:controller/estimator_fused.py > old.py``), open loop on the same logged inputs: a
        C-engine fused run (seed 7, runs 1 and 2 of lengths, encoder, encoder_offset; the camera's latency set),
        replayed into both Python references; their estimates' difference and each one's error against the plant.
"""

from __future__ import annotations

import importlib.util
import statistics
import sys
import time
from pathlib import Path

import numpy as np

CASES = {"ekf, every perturbation": ("ekf", "all", None),
         "fused, every perturbation": ("fused", "all", None),
         "fused, camera 150 ms": ("fused", "ideal", {"plant": {"cam.latency": 0.15}})}


def ab(rounds: int, n: int, dirs: list[Path]) -> None:
    from fivebar.ssp import campaign, system
    from fivebar.ssp.scenario import Scenario
    traj = Scenario().trajectory
    cpu: dict = {}
    verdicts: dict = {}
    for rnd in range(rounds):
        for name, (est, which, sets) in CASES.items():
            perturb = campaign.PERTURBATIONS if which == "all" else campaign.IDEAL_CAMERA
            for d in (0, 1) if rnd % 2 == 0 else (1, 0):
                system.FMU_DIR = dirs[d]
                campaign.release_engines()
                specs = campaign.make_specs(n, 1 + rnd, ["paper"], [est], perturb, traj, overrides=sets)
                campaign.run_chunk(specs[:1])  # this build's engine and the scenario, outside the timing
                t0 = time.process_time()
                rows = campaign.run_chunk(specs)
                cpu.setdefault((name, d), []).append((time.process_time() - t0) / n * 1e3)
                verdicts[(name, d, rnd)] = [(r["crossed"], r["reason"]) for r in rows]
    for name in CASES:
        a, b = (statistics.median(cpu[(name, d)]) for d in (0, 1))
        crossed = [sum(c for r in range(rounds) for c, _ in verdicts[(name, d, r)]) for d in (0, 1)]
        same = sum(verdicts[(name, 0, r)] == verdicts[(name, 1, r)] for r in range(rounds))
        print(f"{name:27s} A {a:6.1f}  B {b:6.1f} ms CPU per run (medians of {rounds} chunks of {n}), A/B {a / b:.2f}x;"
              f" crossed A {crossed[0]}, B {crossed[1]} of {rounds * n}; chunks with every verdict and reason equal "
              f"{same}/{rounds}")


def estimate(old_module: Path, latencies_ms: list[float]) -> None:
    from fivebar.controller import estimators as est
    from fivebar.controller.python_controller import replay
    from fivebar.ssp import campaign, system
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.run import run_scenario
    from fivebar.ssp.scenario import Scenario
    spec = importlib.util.spec_from_file_location("fivebar_old_fused", old_module)
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    new_cls = est.FusedEstimator
    for lat in latencies_ms:
        for run_i in (1, 2):
            base = Scenario(estimator="fused")
            _, p, c, _ = campaign.draw(7, run_i, ("lengths", "encoder", "encoder_offset"), base)
            sc = base.with_(plant_overrides={**p, "cam.latency": lat * 1e-3}, controller_overrides=c)
            with CEngine(parameters=sc.parameters()) as eng:
                run = run_scenario(sc, eng)
            s, t = run.result.signals, run.result.time
            inputs = {k: s[f"plant.{v}"] for k, v in system.PLANT_TO_CONTROLLER.items()}
            params = sc.parameters()[system.CONTROLLER]
            out, cpu = {}, {}
            try:
                for name, cls in (("old", old.FusedEstimator), ("new", new_cls)):
                    est.FusedEstimator = cls
                    t0 = time.process_time()
                    out[name] = replay(params, t, inputs, sc.step)
                    cpu[name] = time.process_time() - t0
            finally:
                est.FusedEstimator = new_cls
            err = {k: np.hypot(out[k]["x_est"] - s["plant.x"], out[k]["y_est"] - s["plant.y"])[t > 0.1] for k in out}
            d = np.hypot(out["old"]["x_est"] - out["new"]["x_est"], out["old"]["y_est"] - out["new"]["y_est"])
            rms = lambda a: float(np.sqrt(np.mean(a ** 2))) * 1e6  # noqa: E731
            print(f"latency {lat:g} ms, run {run_i}: |new - old| max {d.max() * 1e6:.1f} um "
                  f"(at t = {t[np.argmax(d)]:.3f} s), after 0.2 s max {d[t > 0.2].max() * 1e6:.2f} um, "
                  f"rms {rms(d[t > 0.2]):.2f} um; error against the plant after 0.1 s: rms old {rms(err['old']):.1f} "
                  f"new {rms(err['new']):.1f} um, max old "
                  f"{err['old'].max() * 1e6:.1f} new {err['new'].max() * 1e6:.1f} um; tau1 |new - old| max "
                  f"{np.abs(out['old']['tau1'] - out['new']['tau1']).max():.1e} N m; "
                  f"Python CPU old {cpu['old']:.1f} s, new {cpu['new']:.1f} s", flush=True)


def main(argv: list[str]) -> None:
    if len(argv) >= 5 and argv[0] == "ab":
        ab(int(argv[1]), int(argv[2]), [Path(argv[3]), Path(argv[4])])
    elif len(argv) >= 3 and argv[0] == "estimate":
        estimate(Path(argv[1]), [float(x) for x in argv[2:]])
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
