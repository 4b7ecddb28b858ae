"""Monte-Carlo campaigns: N randomized co-simulations on dask.distributed (a LocalCluster by default, or an
existing scheduler), or serially. Every run's draws come from its own seed, so a campaign is deterministic for
a given seed whatever the number of workers or the order runs finish in.

Each worker process keeps one engine (ssp.cengine.CEngine by default, or the FMPy master with engine="fmpy":
the same results) and reuses it between runs.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Iterable, Sequence

import numpy as np

from fivebar.controller.python_controller import CONTROL_DEFAULTS
from fivebar.ssp.campaign_files import RunsCsv, write_outputs  # a campaign's files, importable from here too
from fivebar.ssp.scenario import Scenario

# "offset" is the initial pose offset; "encoder_offset" a constant offset on each encoder (its zero off the
# kinematic zero), which `fivebar calibrate` identifies
# "camera": the external sensor as mounted by hand and timestamped by a vision pipeline (issue 23): its frame off
# the base frame, its latency, a noise the filter is not told, the errors of the age it reports (fused runs only:
# the other pose sources leave the camera off; `--calibrate` registers it)
PERTURBATIONS = ("inertia", "lengths", "payload", "encoder", "offset", "delay", "encoder_offset", "camera")
IDEAL_CAMERA = PERTURBATIONS[:-1]  # every perturbation but the camera's (the campaigns before issue 23)
INERTIA_KEYS = tuple(f"leg{i}.{k}" for i in (1, 2) for k in ("prox.m", "prox.Izz", "dist.m", "dist.Izz", "Ia")) + ("ee.m",)
LENGTH_KEYS = ("base.d", "leg1.lp", "leg1.ld", "leg2.lp", "leg2.ld")
LENGTH_TOL = 1e-4  # m, the +- range of the length perturbation
ENCODER_COUNTS = 2 ** 17
ENCODER_NOISE = 0.5 * 2 * math.pi / ENCODER_COUNTS  # rad: half a count, one sigma
ENCODER_OFFSET_TOL = 1e-3  # rad, the +- range of the encoder offsets (0.09 mm at the end of a 90 mm link)
OFFSET_KEYS = ("encoder.offset1", "encoder.offset2")
CAM_OFFSET_TOL = 1e-3  # m, radius of the camera frame's origin off the base frame's (mounted by hand)
CAM_ROTATION_TOL = 5e-3  # rad, the +- range of its axes' angle
CAM_LATENCY_RANGE = (5e-3, 0.15)  # s: motion capture (5-20 ms) to a 30 Hz vision pipeline (50-150 ms)
CAM_NOISE_FACTOR = 5.0  # the camera's noise up to this times what the filter is told (est.cam_std)
CAM_AGE_BIAS_TOL = 2e-3  # s, the +- range of the error of the reported age
CAM_AGE_JITTER_MAX = 1e-3  # s, the timestamp jitter's std up to this


# The campaign's plant step (issue 27), by the plant-accuracy study (`fivebar bench --section plant-accuracy`,
# docs/performance.md: the largest error over the default scenario against a 1e-6 s reference, target 1e-9 m):
# "dp54", the default: Dormand-Prince 5(4) with error control, tol 1e-8 and steps of at most 1e-3 s (3.3e-11 m, the
# plant's doStep ~1.5 us); "rk4": the parameter set's fixed RK4 substeps (solver.h_max 1e-4 s: 1.8e-10 m, ~4.4 us;
# the Python plant, pinocchio and the gateway's backend cross-check the FMU bit for bit on it). ``--set`` keys go
# on top of either.
PLANT_SOLVERS: dict[str, dict[str, float]] = {"dp54": {"solver.tol": 1e-8, "solver.h_max": 1e-3},
                                              "rk4": {"solver.tol": 0.0}}
PLANT_SOLVER = "dp54"


def describe_solver(plant_solver: str) -> str:
    """The campaign's plant step in words (the command's summary and the bench's rows say it)."""
    if plant_solver == "rk4":
        return "plant RK4 at the parameter set's solver.h_max"
    return "plant Dormand-Prince 5(4) " + ", ".join(f"{k.split('.')[1]} {v:g}" for k, v in
                                                   PLANT_SOLVERS[plant_solver].items())


@dataclass(frozen=True)
class RunSpec:
    index: int
    seed: int
    law: str
    estimator: str
    perturb: tuple[str, ...]
    trajectory: str
    engine: str = "c"  # ssp.cengine.ENGINES
    # fixed overrides of every run before its draws, ((component, name, value), ...), e.g. the plant's integrator
    overrides: tuple[tuple[str, str, object], ...] = ()
    calibrated: bool = False  # the controller is first calibrated from its own excitation run (fivebar calibrate)
    params: object = None  # the robot (ssp.scenario.for_robot): a set name, a TOML path, a ParameterSet; None: the trajectory's
    allow_other_robot: bool = False  # the robot need not be the trajectory's (the draws are mismatches anyway)


def draw(seed: int, index: int, perturb: Sequence[str], base: Scenario, model: dict | None = None
         ) -> tuple[dict, dict, dict, str]:
    """(draws, plant overrides, controller overrides, master) for run `index` of a campaign seeded `seed`;
    model: base.parameters() when the caller has it already (a chunk reads the robot's files once)."""
    rng = np.random.default_rng([seed, index])
    model = base.parameters() if model is None else model
    plant0, ctrl0 = model["plant"], model["controller"]
    draws: dict[str, float] = {}
    plant: dict[str, object] = {}
    ctrl: dict[str, object] = {}
    # Draw every perturbation whether it is on or not, so turning one on does not change the others' draws.
    inertia = rng.uniform(0.9, 1.1, len(INERTIA_KEYS))
    lengths = rng.uniform(-LENGTH_TOL, LENGTH_TOL, len(LENGTH_KEYS))
    payload = rng.uniform(0.0, 0.05)
    noise_seed = int(rng.integers(1, 2 ** 31 - 1))
    r, phi = 1e-3 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    # drawn after the others, so adding them changed none of the draws before
    cam_seed = int(rng.integers(1, 2 ** 31 - 1))
    enc_offsets = rng.uniform(-ENCODER_OFFSET_TOL, ENCODER_OFFSET_TOL, 2)
    cam_r, cam_phi = CAM_OFFSET_TOL * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    cam = {"cam.offset_x": cam_r * math.cos(cam_phi), "cam.offset_y": cam_r * math.sin(cam_phi),
           "cam.rotation": rng.uniform(-CAM_ROTATION_TOL, CAM_ROTATION_TOL),
           "cam.latency": rng.uniform(*CAM_LATENCY_RANGE),
           "cam.noise_std": float(ctrl0.get("est.cam_std", CONTROL_DEFAULTS["est.cam_std"]))
                            * rng.uniform(1.0, CAM_NOISE_FACTOR),
           "cam.age_bias": rng.uniform(-CAM_AGE_BIAS_TOL, CAM_AGE_BIAS_TOL),
           "cam.age_jitter": rng.uniform(0.0, CAM_AGE_JITTER_MAX)}
    model_std2 = 0.0  # the controller's est.model_std^2: the tolerances it is told (not the errors)
    if "inertia" in perturb:
        for k, f in zip(INERTIA_KEYS, inertia):
            ctrl[k] = float(ctrl0[k]) * float(f)
            draws[f"ctrl_scale.{k}"] = float(f)
    if "lengths" in perturb:
        for k, dl in zip(LENGTH_KEYS, lengths):
            ctrl[k] = float(ctrl0[k]) + float(dl)
            draws[f"ctrl_dl.{k}"] = float(dl)
        # The controller is told the calibration tolerance (not the errors): 0.1 mm on a 90 mm link, in joint
        # angle. Without it the EKF follows the biased IGM along t_s near kappa = 0 (see est.model_std).
        model_std2 += (LENGTH_TOL / 0.09) ** 2
    if "payload" in perturb:
        plant["ee.m"] = float(plant0["ee.m"]) + payload
        draws["payload"] = payload
    if "encoder" in perturb:
        plant["encoder.counts_per_rev"] = ENCODER_COUNTS
        plant["encoder.noise_std"] = ENCODER_NOISE
        plant["seed"] = noise_seed
        draws["noise_seed"] = noise_seed
        plant["cam.seed"] = cam_seed  # the external sensor's noise and dropouts (used by the fused runs)
        draws["cam_seed"] = cam_seed
    if "offset" in perturb:
        plant["init.x"] = float(plant0["init.x"]) + r * math.cos(phi)
        plant["init.y"] = float(plant0["init.y"]) + r * math.sin(phi)
        draws["offset_x"], draws["offset_y"] = r * math.cos(phi), r * math.sin(phi)
    if "encoder_offset" in perturb:
        for k, o in zip(OFFSET_KEYS, enc_offsets):
            plant[k] = float(o)
            draws[k] = float(o)
        model_std2 += ENCODER_OFFSET_TOL ** 2  # the controller is told the tolerance, not the offsets
    if "camera" in perturb:  # the plant's camera; the controller keeps what it was told (or its calibration's)
        for k, val in cam.items():
            plant[k] = float(val)
            draws[k] = float(val)
    if model_std2 > 0.0:
        ctrl["est.model_std"] = math.sqrt(model_std2)
    master = "jacobi" if "delay" in perturb else "gauss-seidel"
    draws["delay_steps"] = 1 if "delay" in perturb else 0
    return draws, plant, ctrl, master


_CAL_SIM = None  # the calibration runs' CoSimulation of a worker (campaign --calibrate)
_WORKER_SIM = None  # one engine per worker process (of the kind the runs ask for), reused between runs
# per worker process, a chunk group's scenario as read from its files (robot, trajectory, sidecar), until
# release_engines ends the campaign: the chunks after the first read nothing
_SCENARIOS: dict[tuple, "_ChunkScenario"] = {}


def release_engines() -> None:
    """Close this process's reused engines (after a run that raised, after a serial campaign, and on each dask
    worker before the cluster goes): their FMU instances and unzipped folders go with them."""
    global _WORKER_SIM, _CAL_SIM
    for held in (_WORKER_SIM, _CAL_SIM):
        try:
            if held is not None:
                held.close()
        except Exception:
            pass
    _WORKER_SIM = _CAL_SIM = None
    _SCENARIOS.clear()


def _unjudged() -> dict:
    """The measures of a run that did not reach its end."""
    nan = float("nan")
    return dict(peak_error_mm=nan, rms_error_mm=nan, crossing_error_mm=nan, final_error_mm=nan, peak_tau=nan,
                estimate_peak_error_mm=nan, plant_retries=0, plant_discarded=False)


def _judged(m, plant_retries: int) -> dict:
    """The measures of a run judged by controller.metrics."""
    return dict(crossed=m.crossed, modes_ok=m.modes_ok, reason=m.reason, peak_error_mm=m.peak_error * 1e3,
                rms_error_mm=m.rms_error * 1e3, crossing_error_mm=m.crossing_error * 1e3,
                final_error_mm=m.final_error * 1e3, peak_tau=m.peak_tau,
                estimate_peak_error_mm=m.estimate_peak_error * 1e3, plant_retries=int(plant_retries),
                plant_discarded=False, error="")


def _failed(exc: Exception) -> dict:
    """The row of a run that raised: a discarded plant step is a control failure (judged not crossed), anything
    else an error, counted apart (never "not crossed")."""
    from fivebar.ssp.master import PlantDiscarded
    if isinstance(exc, PlantDiscarded):
        return dict(_unjudged(), crossed=False, modes_ok=False, reason=str(exc).splitlines()[0][:200],
                    plant_discarded=True, error="")
    return dict(_unjudged(), crossed=None, modes_ok=None, reason="",
                error=f"{type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}")


def _base(spec: RunSpec) -> tuple[dict[str, dict], Scenario]:
    """The fixed overrides of a run ({"plant": ..., "controller": ...}) and its scenario before its draws."""
    fixed: dict[str, dict] = {"plant": {}, "controller": {}}
    for comp, name, value in spec.overrides:
        fixed[comp][name] = value
    return fixed, Scenario(trajectory=Path(spec.trajectory), law=spec.law, estimator=spec.estimator,
                           plant_overrides=fixed["plant"], controller_overrides=fixed["controller"],
                           params=spec.params, allow_other_robot=spec.allow_other_robot)


def _worker_engine(engine: str, parameters: dict, master: str):
    """This worker's engine of that kind (one per process, reused between runs and chunks)."""
    global _WORKER_SIM
    from fivebar.ssp.cengine import CEngine
    from fivebar.ssp.master import CoSimulation
    kind = CEngine if engine == "c" else CoSimulation
    if not isinstance(_WORKER_SIM, kind):
        if _WORKER_SIM is not None:
            _WORKER_SIM.close()
        _WORKER_SIM = None
        from fivebar.ssp.cengine import open_engine
        _WORKER_SIM = open_engine(engine, parameters=parameters, master=master)
    return _WORKER_SIM


def _group(spec: RunSpec) -> tuple:
    """What the runs of one chunk share: everything but their index and seed."""
    return (spec.law, spec.estimator, spec.perturb, spec.trajectory, spec.engine, spec.overrides, spec.calibrated,
            repr(spec.params), spec.allow_other_robot)


@dataclass(frozen=True)
class _ChunkScenario:
    """What every run of a chunk group shares, read once per worker (campaign._SCENARIOS)."""

    base: Scenario
    model: dict
    plan: object
    t_end: float
    tau_max: float


def _chunk_scenario(spec: RunSpec) -> _ChunkScenario:
    key = _group(spec)
    hit = _SCENARIOS.get(key)
    if hit is None:
        _, base = _base(spec)
        model = base.parameters()
        hit = _ChunkScenario(base, model, base.plan, base.t_end,
                             float(model["controller"].get("ctrl.tau_max", 4.0)))  # as Scenario.tau_max
        if len(_SCENARIOS) >= 16:  # a long-lived worker of many campaigns' groups
            _SCENARIOS.clear()
        _SCENARIOS[key] = hit
    return hit


def run_chunk(specs: Sequence[RunSpec]) -> list[dict]:
    """Run campaign members that share everything but their index and seed (``_group``) in as few calls of the C
    engine as their draws allow (ssp.cengine.CEngine.run_batch: the worker's FMU instances reset between runs,
    the parameters that vary passed as arrays), judged at once (controller.metrics.evaluate_batch); the rows are
    run_one's, run for run. Runs on the FMPy master, or calibrated first, go through run_one."""
    specs = list(specs)
    if not specs:
        return []
    if len({_group(s) for s in specs}) != 1:
        raise ValueError("run_chunk: the runs of a chunk must share law, estimator, perturbations, trajectory, "
                         "engine, overrides and robot (campaign._group)")
    if specs[0].engine != "c" or specs[0].calibrated:
        return [run_one(s) for s in specs]
    t0 = time.perf_counter()
    try:
        shared = _chunk_scenario(specs[0])
    except Exception:  # the robot or its files refused: each run's row says why, as run_one's
        return [run_one(s) for s in specs]
    base, model = shared.base, shared.model
    drawn = [draw(s.seed, s.index, s.perturb, base, model) for s in specs]
    # one engine call per stretch of runs that set the same parameters on the same master
    key = lambda d: (d[3], tuple(sorted(d[1])), tuple(sorted(d[2])))  # noqa: E731
    rows: list[dict] = []
    start = 0
    while start < len(specs):
        stop = start + 1
        while stop < len(specs) and key(drawn[stop]) == key(drawn[start]):
            stop += 1
        rows += _run_stretch(specs[start:stop], drawn[start:stop], shared)
        start = stop
    share = (time.perf_counter() - t0 - sum(r["wall_s"] for r in rows)) / len(rows)
    for r in rows:  # the Python around the engine, shared out over the chunk's runs
        r["wall_s"] += max(0.0, share)
    return rows


def _run_stretch(specs: list[RunSpec], drawn: list[tuple], shared: _ChunkScenario) -> list[dict]:
    """Runs that set the same parameters on the same master: one CEngine.run_batch, one judge_batch over the runs
    that reached their end."""
    from fivebar.ssp.run import RECORDED, judge_batch
    base, model, plan, t_end = shared.base, shared.model, shared.plan, shared.t_end
    master = drawn[0][3]
    vary = [("plant", k) for k in sorted(drawn[0][1])] + [("controller", k) for k in sorted(drawn[0][2])]
    try:
        values = np.array([[float(d[1][k]) for k in sorted(d[1])] + [float(d[2][k]) for k in sorted(d[2])]
                           for d in drawn], dtype=float).reshape(len(drawn), len(vary))
        params = {c: {**model[c]} for c in model}
        engine = _worker_engine("c", params, master)
        engine.reset(params)
        engine.master = master
        batch = engine.run_batch(t_end, vary, values, RECORDED, step=base.step)
        done = [i for i, e in enumerate(batch.errors) if e is None]
        limit = shared.tau_max  # the torque limit each run's controller was given (a draw may set it)
        tau_max = np.array([float(drawn[i][2].get("ctrl.tau_max", limit)) for i in done])
        ended = batch if len(done) == len(drawn) else SimpleNamespace(  # the runs that ended (a copy only then)
            time=batch.time, signals={k: v[done] for k, v in batch.signals.items()})
        verdicts = dict(zip(done, judge_batch(ended, plan, tau_max))) if done else {}
    except Exception:  # a stretch that cannot be batched (a refused name, a value that is no number): each run's
        release_engines()  # row says why, in run_one's words
        return [run_one(s) for s in specs]
    rows = []
    for i, (spec, d) in enumerate(zip(specs, drawn)):
        row = {"run": spec.index, "seed": spec.seed, "law": spec.law, "estimator": spec.estimator,
               "calibrated": spec.calibrated}
        err = batch.errors[i]
        row.update(_judged(verdicts[i], batch.plant_retries[i]) if err is None else _failed(err))
        row["wall_s"] = float(batch.wall_s[i])
        row.update(d[0])
        rows.append(row)
    return rows


def run_one(spec: RunSpec) -> dict:
    """Run one campaign member; returns its result row."""
    global _WORKER_SIM, _CAL_SIM
    from fivebar.ssp.cengine import CEngine, open_engine
    from fivebar.ssp.master import CoSimulation, PlantDiscarded
    from fivebar.ssp.run import run_scenario
    fixed, base = _base(spec)
    draws, plant, ctrl, master = draw(spec.seed, spec.index, spec.perturb, base)
    sc = base.with_(plant_overrides={**fixed["plant"], **plant},
                    controller_overrides={**fixed["controller"], **ctrl}, master=master)
    t0 = time.perf_counter()
    row = {"run": spec.index, "seed": spec.seed, "law": spec.law, "estimator": spec.estimator,
           "calibrated": spec.calibrated}
    try:
        kind = CEngine if spec.engine == "c" else CoSimulation
        _worker_engine(spec.engine, sc.parameters(), master)
        if spec.calibrated:
            # the controller's model (lengths, encoder offsets) is replaced by what its calibration run identifies
            # on this very plant (the run's engine records the plant's sensor outputs; one instance per worker)
            from fivebar.controller import calibration
            from fivebar.ssp import calibration_run
            if not isinstance(_CAL_SIM, kind):
                if _CAL_SIM is not None:
                    _CAL_SIM.close()
                _CAL_SIM = None
                _CAL_SIM = open_engine(spec.engine, parameters=base.parameters(), master=master)
            c = calibration_run.calibrate(plant, ctrl, sim=_CAL_SIM, master=master)
            ctrl = {**ctrl, **c.controller_parameters()}
            model = base.parameters()["plant"]
            row["calibration_error_um"] = max(abs(c.values[k] - float(plant.get(k, model[k]))) * 1e6
                                              for k in calibration.LENGTHS)
            row["calibration_se_um"] = max(c.std_errors[k] for k in calibration.LENGTHS) * 1e6
            row["offset_error_urad"] = max(abs(c.values[k] - float(plant.get(k, 0.0))) * 1e6
                                           for k in calibration.OFFSETS)
            cam = calibration.CAMERA_PLANT
            row["registration_error_um"] = max(abs(c.values[k] - float(plant.get(cam[k], 0.0))) * 1e6
                                               for k in ("est.cam_offset_x", "est.cam_offset_y"))
            row["rotation_error_urad"] = abs(c.values["est.cam_rotation"]
                                             - float(plant.get(cam["est.cam_rotation"], 0.0))) * 1e6
            sc = sc.with_(controller_overrides={**fixed["controller"], **ctrl})
        run = run_scenario(sc, _WORKER_SIM)
        row.update(_judged(run.metrics, run.result.plant_retries))
    except PlantDiscarded as exc:  # the controller drove the plant where no step integrates: a control failure
        release_engines()
        row.update(_failed(exc))
    except Exception as exc:  # a run that raised otherwise is an error, counted apart: never "not crossed"
        release_engines()  # the instances may be unusable: the next run makes fresh ones
        row.update(_failed(exc))
    row["wall_s"] = time.perf_counter() - t0
    row.update(draws)
    return row


def make_specs(n: int, seed: int, laws: Iterable[str], estimators: Iterable[str], perturb: Sequence[str],
               trajectory: str | Path, engine: str = "c",
               overrides: dict[str, dict[str, object]] | None = None, calibrated: bool = False,
               params: object = None, allow_other_robot: bool = False,
               plant_solver: str = PLANT_SOLVER) -> list[RunSpec]:
    """n runs per law x estimator; run i of every group shares its draws (paired comparison). overrides:
    {"plant": {...}, "controller": {...}} applied to every run before its draws (``--set``), on top of the plant's
    step `plant_solver` (PLANT_SOLVERS); params: the robot (default: the trajectory's own)."""
    if plant_solver not in PLANT_SOLVERS:
        raise ValueError(f"plant_solver '{plant_solver}' must be one of {', '.join(PLANT_SOLVERS)}")
    overrides = dict(overrides or {})
    overrides["plant"] = {**PLANT_SOLVERS[plant_solver], **overrides.get("plant", {})}
    fixed = tuple((comp, k, v) for comp, vals in overrides.items() for k, v in sorted(vals.items()))
    specs = []
    for law in laws:
        for est in estimators:
            for i in range(n):
                specs.append(RunSpec(i, seed, law, est, tuple(perturb), str(trajectory), engine, fixed, calibrated,
                                     params, allow_other_robot))
    return specs


CHUNK_MAX = 32  # runs per dask task: scheduling (~ms) is <1 % of a chunk, its recorded series ~12 MB
TASKS_PER_WORKER = 4  # chunks per worker at least, so the last ones do not leave a worker idle for long


def chunks(specs: Sequence[RunSpec], workers: int | None = None) -> list[list[RunSpec]]:
    """The specs in order, cut into chunks of runs that share everything but index and seed (run_chunk), of at
    most CHUNK_MAX, and for `workers` at least TASKS_PER_WORKER per worker when there are enough runs."""
    size = CHUNK_MAX if workers is None else math.ceil(len(specs) / (TASKS_PER_WORKER * max(1, workers)))
    size = max(1, min(CHUNK_MAX, size))
    out: list[list[RunSpec]] = []
    for s in specs:
        if out and len(out[-1]) < size and _group(out[-1][0]) == _group(s):
            out[-1].append(s)
        else:
            out.append([s])
    return out


# what summarize, write_outputs and the command's report read from a row (what a streamed campaign keeps)
SUMMARY_KEYS = ("run", "law", "estimator", "calibrated", "crossed", "modes_ok", "plant_discarded", "plant_retries",
                "peak_error_mm", "peak_tau", "error")


def run_campaign(specs: list[RunSpec], workers: int = 2, scheduler: str | None = None,
                 serial: bool = False, progress: bool = False, on_rows=None,
                 keep: Sequence[str] | None = None) -> tuple[list[dict], float]:
    """Run all specs in chunks (run_chunk); returns rows (in spec order) and the wall time. on_rows(rows) is
    called with each chunk's rows in spec order as they come (the command streams them to runs.csv); keep: only
    these keys of each row are returned (None: all), so a long campaign holds no more than its summary needs."""
    parts = chunks(specs, None if serial else workers)
    kept: list[dict] = []

    def take(rows: list[dict]) -> None:
        if on_rows is not None:
            on_rows(rows)
        kept.extend(rows if keep is None else [{k: r.get(k) for k in keep} for r in rows])

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(specs), unit="run", disable=None)  # None: only on a terminal
    t0 = time.perf_counter()
    try:
        if serial:
            try:
                for part in parts:
                    take(run_chunk(part))
                    if bar is not None:
                        bar.update(len(part))
            finally:
                release_engines()
            return kept, time.perf_counter() - t0
        return kept, _on_dask(parts, workers, scheduler, take, bar)
    finally:
        if bar is not None:
            bar.close()


def _on_dask(parts: list[list[RunSpec]], workers: int, scheduler: str | None, take, bar) -> float:
    """The chunks on dask workers, taken in order as they finish (the later ones held until the earlier have
    come); returns the wall time without the cluster's start-up."""
    from dask.distributed import Client, LocalCluster, as_completed

    from fivebar.controller import tempdirs
    cluster = scratch = None
    if scheduler:
        client = Client(scheduler)
    else:
        # dask keeps its scratch folder (locks, worker folders) in the temp folder for good: give it one that goes
        # with the campaign
        import dask
        scratch = tempdirs.new_dir("dask")
        with dask.config.set({"temporary-directory": str(scratch)}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   local_directory=str(scratch))
        client = Client(cluster)
    try:
        t0 = time.perf_counter()  # throughput excludes the cluster's start-up
        futures = client.map(run_chunk, parts, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        done: dict[int, list[dict]] = {}
        nxt = 0
        for fut in as_completed(futures):
            done[index[fut.key]] = fut.result()
            fut.release()  # the worker's copy goes as soon as the rows are here
            if bar is not None:
                bar.update(len(parts[index[fut.key]]))
            while nxt in done:
                take(done.pop(nxt))
                nxt += 1
        return time.perf_counter() - t0
    finally:
        try:
            client.run(release_engines)  # a scheduler's workers outlive the campaign: leave nothing on them
        except Exception:  # a worker already gone: its folders went with its process (controller.tempdirs)
            pass
        client.close()
        if cluster is not None:
            cluster.close()
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def summarize(rows: list[dict]) -> list[dict]:
    """Per law x estimator: success rate with its 95 % interval, error and torque percentiles."""
    groups: dict[tuple[str, str, bool], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["law"], r["estimator"], bool(r.get("calibrated"))), []).append(r)
    out = []
    for (law, est, calibrated), rs in groups.items():
        errors = [r for r in rs if r.get("error")]
        judged = [r for r in rs if not r.get("error")]
        k = sum(bool(r["crossed"]) for r in judged)
        lo, hi = wilson(k, len(judged))
        err = np.array([r["peak_error_mm"] for r in rs], dtype=float)
        tau = np.array([r["peak_tau"] for r in rs], dtype=float)
        pct = lambda a, q: float(np.nanpercentile(a, q)) if np.isfinite(a).any() else float("nan")
        out.append({"law": law, "estimator": est, "calibrated": calibrated, "runs": len(rs), "errors": len(errors),
                    "judged": len(judged),
                    "crossed": k, "rate": k / len(judged) if judged else float("nan"),
                    "ci95_low": lo, "ci95_high": hi,
                    # over every run, those that raised counted as not crossed: the rate a user gets
                    "rate_all": k / len(rs) if rs else float("nan"),
                    "discarded": sum(bool(r.get("plant_discarded")) for r in judged),
                    "plant_retries": sum(int(r.get("plant_retries") or 0) for r in rs),
                    # assembly modes as planned, whatever the settling: tells a crossing lost from an end pose
                    # biased by calibration errors (the paper's section 4.2)
                    "modes_ok": sum(bool(r.get("modes_ok")) for r in judged),
                    "peak_error_mm_p50": pct(err, 50), "peak_error_mm_p95": pct(err, 95),
                    "peak_tau_p50": pct(tau, 50), "peak_tau_p95": pct(tau, 95)})
    return out


def format_summary(summary: list[dict], wall: float, n_runs: int) -> str:
    lines = [f"{'law':<11}{'estimator':<10}{'crossed':>12}{'95% CI':>16}{'all runs':>15}{'modes ok':>10}"
             f"{'errors':>8}{'discard':>8}{'err p50':>10}{'err p95':>10}{'tau p50':>9}{'tau p95':>9}",
             f"{'':<21}{'':>12}{'':>16}{'':>15}{'':>10}{'':>8}{'':>8}{'[mm]':>10}{'[mm]':>10}{'[N m]':>9}"
             f"{'[N m]':>9}"]
    for s in summary:
        est = s["estimator"] + ("+cal" if s.get("calibrated") else "")
        lines.append(f"{s['law']:<11}{est:<10}{s['crossed']:>5}/{s['judged']:<4}{s['rate'] * 100:>5.1f}%"
                     f"  [{s['ci95_low'] * 100:5.1f},{s['ci95_high'] * 100:5.1f}]%"
                     f"{s['crossed']:>6}/{s['runs']:<4}{s['rate_all'] * 100:>4.0f}%"
                     f"{s['modes_ok']:>6}/{s['judged']:<4}{s['errors']:>8}{s['discarded']:>8}"
                     f"{s['peak_error_mm_p50']:>10.3f}{s['peak_error_mm_p95']:>10.3f}"
                     f"{s['peak_tau_p50']:>9.3f}{s['peak_tau_p95']:>9.3f}")
    lines.append(f"{n_runs} runs in {wall:.1f} s ({n_runs / wall:.2f} runs/s); crossed = controller.metrics (design "
                 "section 11) out of the runs judged; all runs = crossed out of every run, those that raised "
                 "counted as not crossed; errors = runs that raised (infrastructure: not judged, listed in runs.csv); "
                 "discard = runs the plant refused to integrate even after the engine halved the step (a control "
                 "failure, judged not crossed); modes ok = assembly modes as planned")
    return "\n".join(lines)


def parse_perturb(text: str) -> tuple[str, ...]:
    """'all', 'none' (or '') or a comma list of PERTURBATIONS."""
    from fivebar.ssp.cli_args import names
    if text == "all":
        return PERTURBATIONS
    if text in ("", "none"):
        return ()
    return names(PERTURBATIONS, "perturbations", special=("all", "none"))(text)


