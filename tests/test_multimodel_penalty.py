"""The multi-model CTC (Pagis et al. 2015: w_d = 0 imposed near the locus) pays a tracking penalty on a
trajectory planned under the t_s criterion, whose w_d near t* is not zero. The penalty is small (a few per cent
of a ~5 um RMS error, below one encoder count at the tip), so it is judged against the noise floor: paired
runs (the same encoder-noise seed for both laws, half a count of noise, the C engine), the mean RMS difference
more than three standard errors of the paired differences above zero."""

from __future__ import annotations

import math

import numpy as np

from fivebar.ssp.cengine import CEngine
from fivebar.ssp.run import run_scenario
from fivebar.ssp.scenario import Scenario

SEEDS = 40
NOISE = 0.5 * 2 * math.pi / 2 ** 17  # rad: half a count of the 2^17 encoders


def _rms_um(engine, law: str, seed: int) -> float:
    sc = Scenario(law=law, estimator="ekf", plant_overrides={"encoder.noise_std": NOISE, "seed": seed})
    m = run_scenario(sc, engine).metrics
    assert m.crossed, (law, seed, m.reason)  # both laws cross every run: the penalty is in accuracy only
    return m.rms_error * 1e6


def test_multimodel_rms_exceeds_the_paper_laws_by_more_than_three_standard_errors(fmu_build):
    with CEngine(parameters=Scenario().parameters()) as c:
        d = np.array([_rms_um(c, "multimodel", s) - _rms_um(c, "paper", s) for s in range(1, SEEDS + 1)])
    se = float(d.std(ddof=1) / math.sqrt(len(d)))
    print(f"multimodel - paper RMS: {d.mean():.3f} um, standard error {se:.3f} um over {len(d)} paired seeds")
    assert d.mean() > 3 * se, (d.mean(), se)
