"""Campaign chunks (ssp.campaign.run_chunk): many runs per call of the C engine (CEngine.run_batch), judged at once
(controller.metrics.evaluate_batch), give the rows the per-run path (run_one) gives, run for run; the rows reach
runs.csv as they come and the campaign holds only what its summary needs."""

from __future__ import annotations

import csv
import math
import tracemalloc

import numpy as np
import pytest

from fivebar.ssp import campaign
from fivebar.ssp.cengine import CEngine
from fivebar.ssp.master import ParameterRefused, UnknownVariable
from fivebar.ssp.run import RECORDED
from fivebar.ssp.scenario import Scenario

TRAJ = Scenario().trajectory


def _same(a: dict, b: dict) -> list[str]:
    """The keys where two rows differ (their wall times aside)."""
    nan = lambda v: isinstance(v, float) and math.isnan(v)  # noqa: E731
    return [k for k in a if k != "wall_s" and not (a[k] == b.get(k) or (nan(a[k]) and nan(b.get(k))))] + \
        ([] if list(a) == list(b) else ["(columns)"])


@pytest.mark.parametrize("estimator", ["ekf", "fused"])
def test_a_seeded_chunk_gives_the_per_run_rows_run_for_run(fmu_build, monkeypatch, estimator):
    real_draw = campaign.draw

    def draw(seed, index, perturb, base, model=None):
        draws, plant, ctrl, master = real_draw(seed, index, perturb, base, model)
        if index == 1:  # a value the plant refuses, inside a stretch of runs that set the same parameters
            plant["ee.m"] = -3.0
        if index == 3:  # a controller the plant's RK4 cannot follow: a discarded step (tests/test_plant_discard.py)
            plant.update({"solver.tol": 0.0, "solver.h_max": 1e-4, "init.x": 0.053})
            ctrl.update({"ctrl.tau_max": 1e5, "ctrl.Kp": 1e6, "ctrl.Kd": 2e3, "leg1.Ia": 1.0, "leg2.Ia": 1.0})
        return draws, plant, ctrl, master

    monkeypatch.setattr(campaign, "draw", draw)
    # every perturbation; the fused estimator's without the camera's: an uncalibrated mounted camera settles the
    # fused runs where its frame says (README, "The camera as it is"), and this test needs verdicts of both kinds.
    # The EKF's runs still carry the camera's draws to both FMUs, so its parameter names go through the batch.
    perturb = campaign.IDEAL_CAMERA if estimator == "fused" else campaign.PERTURBATIONS
    specs = campaign.make_specs(6, 11, ["paper"], [estimator], perturb, TRAJ)
    try:
        per_run = [campaign.run_one(s) for s in specs]
        chunk = campaign.run_chunk(specs)
    finally:
        campaign.release_engines()
    assert [r["run"] for r in chunk] == list(range(6))
    assert "ee.m = -3 must be >= 0" in chunk[1]["error"] and chunk[1]["crossed"] is None
    assert chunk[3]["plant_discarded"] and chunk[3]["crossed"] is False, str(chunk[3])
    others = [chunk[i] for i in (0, 2, 4, 5)]  # judged to their end: the batch went on after each failure
    assert all(not r["error"] and not r["plant_discarded"] and math.isfinite(r["peak_error_mm"]) for r in others)
    assert any(r["crossed"] for r in others)
    for a, b in zip(per_run, chunk):
        assert not _same(a, b), (a["run"], _same(a, b))


def test_a_batch_records_what_single_runs_record_bit_for_bit(fmu_build):
    base = Scenario().parameters()
    values = np.array([[0.01, 1], [0.03, 2], [0.06, 3]])  # the end effector's mass [kg], the encoders' noise seed
    with CEngine(parameters=base) as e:
        batch = e.run_batch(1.0, [("plant", "ee.m"), ("plant", "seed")], values, RECORDED)
        for r, (mass, seed) in enumerate(values):
            e.reset({"plant": {**base["plant"], "ee.m": float(mass), "seed": int(seed)},
                     "controller": base["controller"]})
            one = e.run(1.0)
            for k in RECORDED:
                assert np.array_equal(batch.signals[k][r], one.signals[k]), (r, k)
            assert batch.errors[r] is None and batch.plant_retries[r] == one.plant_retries
    assert not np.array_equal(batch.signals["plant.x"][0], batch.signals["plant.x"][2])  # the values reached it


def test_a_batch_refuses_what_cannot_vary_per_run_in_words(fmu_build):
    sc = Scenario()
    with CEngine(parameters=sc.parameters()) as e:
        with pytest.raises(ValueError, match="runs x 1"):
            e.run_batch(0.1, [("plant", "ee.m")], np.zeros((2, 2)), RECORDED)
        with pytest.raises(UnknownVariable, match="no variable 'ee.mass'"):
            e.run_batch(0.1, [("plant", "ee.mass")], np.zeros((2, 1)), RECORDED)
        with pytest.raises(ParameterRefused, match="String"):
            e.run_batch(0.1, [("controller", "ref.file")], np.zeros((2, 1)), RECORDED)
        with pytest.raises(UnknownVariable, match="plant.nothing"):
            e.run_batch(0.1, [], np.zeros((2, 0)), ["plant.nothing"])


def test_chunks_keep_the_order_share_everything_but_the_seed_and_balance_the_workers():
    specs = campaign.make_specs(40, 1, ["paper"], ["ekf", "fused"], (), TRAJ)
    parts = campaign.chunks(specs, workers=2)
    assert [s for p in parts for s in p] == specs
    assert all(len({campaign._group(s) for s in p}) == 1 for p in parts)
    assert len(parts) >= campaign.TASKS_PER_WORKER * 2 and max(map(len, parts)) <= campaign.CHUNK_MAX
    assert max(map(len, campaign.chunks(specs * 20))) == campaign.CHUNK_MAX


def test_rows_stream_to_runs_csv_in_order_and_memory_stays_at_one_chunk(fmu_build, tmp_path, monkeypatch):
    monkeypatch.setattr(campaign, "CHUNK_MAX", 2)
    specs = campaign.make_specs(8, 5, ["paper"], ["ekf"], ("payload",), TRAJ)
    sc = Scenario()
    # what one chunk records: RECORDED (9 Reals, the Integer status) at every step of its runs
    chunk_bytes = campaign.CHUNK_MAX * round(sc.t_end / sc.step) * (9 * 8 + 4)
    peaks = {}
    release = campaign.release_engines
    monkeypatch.setattr(campaign, "release_engines", lambda: None)  # one warm engine for every measure
    try:
        campaign.run_campaign(specs[:1], serial=True)  # the engine's set-up (unzipped FMUs, descriptions) first
        for n in (2, 8):
            path = tmp_path / f"runs{n}.csv"
            tracemalloc.start()
            with campaign.RunsCsv(path) as sink:
                rows, _ = campaign.run_campaign(specs[:n], serial=True, on_rows=sink, keep=campaign.SUMMARY_KEYS)
            peaks[n] = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            with path.open() as f:
                back = list(csv.DictReader(f))
            assert [int(r["run"]) for r in back] == list(range(n)) and "payload" in back[0]
            assert [set(r) for r in rows] == [set(campaign.SUMMARY_KEYS)] * n
    finally:
        release()
    # four chunks hold no more than one: what grows with the runs is their rows, not their series
    print(f"peak traced memory: {peaks}, one chunk records {chunk_bytes} bytes")
    assert peaks[8] - peaks[2] < 0.5 * chunk_bytes, peaks
    assert peaks[2] > chunk_bytes  # the measure sees the chunk's series (it would pass vacuously otherwise)


def test_runs_csv_takes_a_later_column_without_dropping_it(tmp_path):
    path = tmp_path / "runs.csv"
    with campaign.RunsCsv(path) as sink:
        sink([{"run": 0, "error": "calibration raised"}])
        sink([{"run": 1, "error": "", "calibration_error_um": 1.5}])
    with path.open() as f:
        back = list(csv.DictReader(f))
    assert back == [{"run": "0", "error": "calibration raised", "calibration_error_um": ""},
                    {"run": "1", "error": "", "calibration_error_um": "1.5"}]


@pytest.mark.parametrize("estimator", ["ekf", "fused"])
def test_the_default_dp54_plant_gives_the_rk4_campaigns_verdicts_run_for_run(fmu_build, estimator):
    """The campaign's plant step (campaign.PLANT_SOLVER, Dormand-Prince at the accuracy study's 3.3e-11 m) judges a
    seeded chunk as the fixed RK4 step before it did, run for run; the runs differ by what an encoder count moved
    (the plant-accuracy study: ~1e-6 m in the closed loop), not by what a verdict sees."""
    assert campaign.PLANT_SOLVER == "dp54"
    perturb = campaign.IDEAL_CAMERA if estimator == "fused" else campaign.PERTURBATIONS
    make = lambda solver: campaign.make_specs(8, 7, ["paper"], [estimator], perturb, TRAJ,  # noqa: E731
                                              plant_solver=solver)
    assert ("plant", "solver.tol", 1e-8) in make("dp54")[0].overrides == campaign.make_specs(
        1, 7, ["paper"], [estimator], perturb, TRAJ)[0].overrides
    try:
        dp54, rk4 = campaign.run_chunk(make("dp54")), campaign.run_chunk(make("rk4"))
    finally:
        campaign.release_engines()
    assert all(not r["error"] for r in dp54 + rk4)
    verdict = lambda r: (r["run"], r["crossed"], r["modes_ok"], r["reason"], r["plant_discarded"])  # noqa: E731
    assert [verdict(r) for r in dp54] == [verdict(r) for r in rk4]
    assert {r["crossed"] for r in dp54} == {True, False} or estimator == "fused"  # the verdicts of both kinds
    # mm: the two steps' runs differ (rms over the run: the peak may be the initial offset, the same in both), by
    # less than a micrometre
    diff = {k: max(abs(a[k] - b[k]) for a, b in zip(dp54, rk4)) for k in ("peak_error_mm", "rms_error_mm")}
    assert 0 < diff["rms_error_mm"] and max(diff.values()) < 1e-3, diff


def test_a_plant_solver_that_is_not_one_is_a_clear_error():
    with pytest.raises(ValueError, match="dp54, rk4"):
        campaign.make_specs(1, 1, ["paper"], ["ekf"], (), TRAJ, plant_solver="euler")
    user = campaign.make_specs(1, 1, ["paper"], ["ekf"], (), TRAJ, overrides={"plant": {"solver.tol": 1e-7}})
    assert dict(((c, k), v) for c, k, v in user[0].overrides)[("plant", "solver.tol")] == 1e-7  # --set on top


def test_a_worker_reads_a_groups_scenario_once_per_campaign(fmu_build, monkeypatch):
    reads = []
    real = Scenario.parameters
    monkeypatch.setattr(Scenario, "parameters", lambda self: reads.append(1) or real(self))
    specs = campaign.make_specs(4, 3, ["paper"], ["ekf"], ("payload",), TRAJ)
    try:
        first = campaign.run_chunk(specs[:2]) + campaign.run_chunk(specs[2:])
        assert len(reads) == 1  # the robot's files, the trajectory's sidecar: read for the first chunk only
    finally:
        campaign.release_engines()  # the campaign's end: the next one reads its files again
    again = campaign.run_chunk(specs)
    campaign.release_engines()
    assert len(reads) == 2 and [(r["crossed"], r["peak_error_mm"]) for r in first] == \
        [(r["crossed"], r["peak_error_mm"]) for r in again]
