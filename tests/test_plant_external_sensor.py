"""The plant FMU's external pose sensor (x_cam, y_cam, cam_valid, cam_age): off by default; when on, the true
pose sampled at cam.rate, delivered cam.latency later, with seeded Gaussian noise and dropouts, deterministic
per cam.seed and without touching the plant's trajectory or the encoders' noise."""

from __future__ import annotations

import numpy as np
import pytest

from fivebar.ssp.master import CoSimulation, CoSimulationError
from fivebar.ssp.scenario import Scenario

T_END = 1.5  # s: through the first crossing (t* = 0.90 s)


def _run(fmu_build, **cam):
    sc = Scenario(plant_overrides={"encoder.noise_std": 1e-5, "seed": 5, **cam})
    with CoSimulation(parameters=sc.parameters()) as sim:
        return sim.run(T_END, 1e-3)


@pytest.fixture(scope="module")
def off(fmu_build):
    return _run(fmu_build)


@pytest.fixture(scope="module")
def exact(fmu_build):
    return _run(fmu_build, **{"cam.enabled": 1, "cam.noise_std": 0.0})


def _sample_index(res):
    """Index of the communication point each output sample was taken at (t - cam_age)."""
    ts = res.time - res["plant.cam_age"]
    return np.rint(ts / 1e-3).astype(int), ts


def test_the_sensor_is_off_by_default(off):
    assert np.all(off["plant.cam_valid"] == 0) and np.all(off["plant.x_cam"] == 0.0)
    assert np.all(off["plant.cam_age"] == 0.0)


def test_switching_the_sensor_on_changes_neither_the_trajectory_nor_the_encoder_noise(off, exact):
    for name in ("plant.x", "plant.y", "plant.q11", "plant.q21", "controller.tau1"):
        assert np.array_equal(off[name], exact[name]), name


def test_samples_come_at_the_rate_and_latency_and_report_the_true_pose_then(exact):
    valid = exact["plant.cam_valid"] == 1
    assert not valid[:5].any() and valid[5:].all()  # the first sample (t = 0) arrives after 5 ms
    age = exact["plant.cam_age"][valid]
    assert age.min() == pytest.approx(5e-3, abs=1e-12) and age.max() == pytest.approx(5e-3 + 4e-3, abs=1e-12)
    k, ts = _sample_index(exact)
    assert np.allclose(ts[valid] * 200.0, np.rint(ts[valid] * 200.0), atol=1e-9)  # sampled at j / 200 Hz
    assert len(np.unique(k[valid])) == pytest.approx(T_END * 200, abs=2)
    # noise 0: exactly the true pose at the sample time (the master's row k holds the plant at t_k)
    assert np.array_equal(exact["plant.x_cam"][valid], exact["plant.x"][k[valid]])
    assert np.array_equal(exact["plant.y_cam"][valid], exact["plant.y"][k[valid]])


def test_noise_has_the_stated_standard_deviation_and_is_seeded(fmu_build, exact):
    a = _run(fmu_build, **{"cam.enabled": 1})
    b = _run(fmu_build, **{"cam.enabled": 1})
    c = _run(fmu_build, **{"cam.enabled": 1, "cam.seed": 99})
    assert np.array_equal(a["plant.x_cam"], b["plant.x_cam"])  # same seed, same noise
    assert not np.array_equal(a["plant.x_cam"], c["plant.x_cam"])
    valid = a["plant.cam_valid"] == 1
    k, _ = _sample_index(a)
    first = np.r_[True, np.diff(k) != 0] & valid  # one row per sample
    e = np.concatenate([a["plant.x_cam"][first] - a["plant.x"][k[first]],
                        a["plant.y_cam"][first] - a["plant.y"][k[first]]])
    assert len(e) > 550
    assert np.std(e) == pytest.approx(2e-5, rel=0.1) and abs(np.mean(e)) < 3e-6


def test_dropouts_lose_samples_and_the_held_sample_ages(fmu_build):
    r = _run(fmu_build, **{"cam.enabled": 1, "cam.dropout": 0.3})
    valid = r["plant.cam_valid"] == 1
    k, _ = _sample_index(r)
    delivered = len(np.unique(k[valid]))
    assert delivered == pytest.approx(0.7 * T_END * 200, rel=0.15)
    assert r["plant.cam_age"].max() > 5e-3 + 5e-3  # at least one sample lost: the previous one held longer


def test_a_rate_off_the_communication_grid_samples_inside_the_step(fmu_build):
    r = _run(fmu_build, **{"cam.enabled": 1, "cam.rate": 300.0, "cam.latency": 2e-3, "cam.noise_std": 0.0})
    valid = r["plant.cam_valid"] == 1
    ts = (r.time - r["plant.cam_age"])[valid]
    assert np.allclose(ts * 300.0, np.rint(ts * 300.0), atol=1e-9)
    assert len(np.unique(np.rint(ts * 300.0))) == pytest.approx(T_END * 300, abs=2)
    # a sample between two communication points is the pose then: within the linear interpolation's error
    # (|x''| (1 ms)^2 / 8 < 1e-7 m here) of the poses there, and not one of them
    x = r["plant.x"]
    lo = np.floor(ts / 1e-3 + 1e-9).astype(int)
    w = ts / 1e-3 - lo
    inside = w > 1e-6
    xc = r["plant.x_cam"][valid]
    interp = (1 - w) * x[lo] + w * x[np.minimum(lo + 1, len(x) - 1)]
    assert inside.sum() > 0.5 * len(ts)  # two samples in three fall inside a step
    assert np.max(np.abs(xc - interp)) < 1e-7
    moving = inside & (np.abs(np.diff(x, append=x[-1])[lo]) > 1e-6)
    assert moving.sum() > 100 and np.all(xc[moving] != x[lo[moving]])


def test_a_latency_beyond_the_queue_is_refused_at_initialization(fmu_build):
    # (the master does not yet pass the FMU's log line on: issue 16; the message names cam.latency and cam.rate)
    _run(fmu_build, **{"cam.enabled": 1, "cam.latency": 0.25})  # 50 samples in flight: fine
    with pytest.raises(CoSimulationError, match="exitInitializationMode"):
        _run(fmu_build, **{"cam.enabled": 1, "cam.latency": 3.0})  # 600 in flight: more than the queue holds
    with pytest.raises(CoSimulationError, match="cam.dropout"):
        _run(fmu_build, **{"cam.enabled": 1, "cam.dropout": 1.5})


def test_a_mounted_camera_reports_the_pose_in_its_own_frame(fmu_build, exact):
    """cam.offset_x/y, cam.rotation: x_cam = R(-rotation) (x - offset), sample for sample (noise 0)."""
    o, th = np.array([0.8e-3, -0.5e-3]), 4e-3
    mounted = _run(fmu_build, **{"cam.enabled": 1, "cam.noise_std": 0.0, "cam.offset_x": o[0], "cam.offset_y": o[1],
                                 "cam.rotation": th})
    valid = exact["plant.cam_valid"] == 1
    k, _ = _sample_index(exact)
    x = np.column_stack((exact["plant.x"][k[valid]], exact["plant.y"][k[valid]])) - o
    c, s = np.cos(th), np.sin(th)
    expect = np.column_stack((c * x[:, 0] + s * x[:, 1], -s * x[:, 0] + c * x[:, 1]))
    got = np.column_stack((mounted["plant.x_cam"][valid], mounted["plant.y_cam"][valid]))
    assert np.max(np.abs(got - expect)) < 1e-15  # round-off of one rotation
    assert np.max(np.abs(got - (x + o))) > 0.4e-3  # and the frame matters: ~0.5 mm at this pose
    assert np.array_equal(mounted["plant.cam_age"], exact["plant.cam_age"])
    assert np.array_equal(mounted["plant.x"], exact["plant.x"])  # the robot does not notice


def test_the_reported_age_carries_its_bias_and_jitter_and_the_samples_stay_the_same(fmu_build, exact):
    bias, jitter = 1.5e-3, 0.5e-3
    late = _run(fmu_build, **{"cam.enabled": 1, "cam.noise_std": 0.0, "cam.age_bias": bias})
    valid = exact["plant.cam_valid"] == 1
    assert np.max(np.abs(late["plant.cam_age"][valid] - exact["plant.cam_age"][valid] - bias)) < 1e-12
    jit = _run(fmu_build, **{"cam.enabled": 1, "cam.noise_std": 0.0, "cam.age_jitter": jitter})
    e = (jit["plant.cam_age"] - exact["plant.cam_age"])[valid]
    ts = (exact.time - exact["plant.cam_age"])[valid]
    e = e[np.r_[True, np.abs(np.diff(ts)) > 1e-9]]  # one error per sample (a held sample keeps its own)
    # the sample std within its 95 % chi^2 interval for ~300 samples (+-8 %)
    assert len(e) > 250 and abs(np.std(e) / jitter - 1.0) < 0.1 and abs(np.mean(e)) < 3 * jitter / np.sqrt(len(e))
    # its own generator: the samples (noise, dropouts) are those of the camera without jitter
    assert np.array_equal(jit["plant.x_cam"], exact["plant.x_cam"])
