"""Marker filters: the particle filter converges, smooths and carries through missing detections."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from experiment.bench import tracking as bench_tracking
from operator_station.config import FilterConfig
from operator_station.filter import KalmanBaseline, ParticleFilter, RawMeasurement, make_filter

DT = 1 / 30
SIGMA = np.array([0.0005, 0.0005, 0.002])  # lateral, lateral, axial noise of the measurements (m)


def _trajectory(n: int, seed: int = 0):
    """Three markers moving at constant velocity (different per marker), noisy measurements."""
    rng = np.random.default_rng(seed)
    start = np.array([[0.0, 0.0, 1.1], [0.09, -0.04, 1.1], [0.09, 0.04, 1.1]])
    velocity = np.array([[0.15, -0.05, 0.1], [0.15, -0.05, 0.12], [0.1, -0.05, 0.1]])
    t = np.arange(n) * DT
    truth = start[None] + t[:, None, None] * velocity[None]
    return t, truth, truth + rng.normal(0, 1, truth.shape) * SIGMA


#: white acceleration (m/s²) of palm, thumb, index for a steadily moving hand
STEADY = (0.5, 2.0, 2.0)


def _run(filt, t, z, valid=None):
    valid = np.ones((len(t), 3), bool) if valid is None else valid
    return [filt.update(ti, np.where(v[:, None], zi, np.nan), v) for ti, zi, v in zip(t, z, valid)]


def _rmse(estimates, truth, start=30) -> float:
    return float(np.sqrt(np.mean([np.sum((e.positions_m - x) ** 2) for e, x in zip(estimates[start:], truth[start:])])))


@pytest.mark.parametrize("k", [1, 3, 5])
def test_pf_converges_and_smooths(k):
    """The PF's error is that of the optimal (Kalman) filter of the same model, well below raw."""
    t, truth, z = _trajectory(150)
    # a model for steady motion (small white acceleration): then filtering pays most
    est = _run(ParticleFilter(FilterConfig(window_k=k, accel_noise_m_s2=STEADY)), t, z)
    err = np.array([np.linalg.norm(e.positions_m - x, axis=1) for e, x in zip(est, truth)])
    assert np.all(err[30:] < 0.008)
    kf = _run(KalmanBaseline(FilterConfig(kind="kf", accel_noise_m_s2=STEADY)), t, z)
    raw = np.sqrt(np.mean(np.sum((z[30:] - truth[30:]) ** 2, axis=2).sum(axis=1)))
    assert _rmse(est, truth) < 0.85 * raw and _rmse(est, truth) < 1.15 * _rmse(kf, truth)
    assert all(e.tracking for e in est)
    mean_velocity = np.mean([e.velocities_m_s for e in est[60:]], axis=0)
    assert np.allclose(mean_velocity, [[0.15, -0.05, 0.1], [0.15, -0.05, 0.12], [0.1, -0.05, 0.1]], atol=0.02)


def test_pf_resamples_with_filterpy(monkeypatch):
    import filterpy.monte_carlo

    calls = []
    real = filterpy.monte_carlo.systematic_resample
    monkeypatch.setattr(filterpy.monte_carlo, "systematic_resample", lambda w: calls.append(len(w)) or real(w))
    t, _, z = _trajectory(20)
    pf = ParticleFilter(FilterConfig())
    _run(pf, t, z)
    assert calls and set(calls) == {FilterConfig().n_particles} and pf.resampled == len(calls)


@pytest.mark.parametrize("kind", ["pf", "kf"])
def test_prediction_coasts_through_missing_detections_then_gives_up(kind):
    """Without any detection the prediction carries on at a velocity decaying with coast_tau_s
    (the last velocity v travels v·τ·(1 − e^(−t/τ))): well ahead of a frozen estimate, never
    past the marker's constant-velocity path; a marker that never comes back is lost."""
    cfg = FilterConfig(kind=kind, accel_noise_m_s2=STEADY, window_k=3)
    t, truth, z = _trajectory(90)
    valid = np.ones((90, 3), bool)
    valid[40:48] = False                  # 0.27 s without any detection: predict only
    valid[60:, 1] = False                 # the thumb never comes back
    est = _run(make_filter(cfg), t, z, valid)
    velocity = (truth[1] - truth[0]) / DT
    gap = t[40:48] - t[39]
    coast = truth[39] + (cfg.coast_tau_s * (1 - np.exp(-gap / cfg.coast_tau_s)))[:, None, None] * velocity
    predicted = np.array([e.positions_m for e in est[40:48]])
    held = np.linalg.norm(truth[40:48] - truth[39], axis=2)
    # the coasting path, up to the velocity estimate's error extrapolated
    assert np.all(np.linalg.norm(predicted - coast, axis=2) < 0.35 * held + 0.003)
    assert np.mean(np.linalg.norm(predicted - truth[40:48], axis=2)) < 0.5 * np.mean(held)
    heading = velocity / np.linalg.norm(velocity, axis=1, keepdims=True)
    travelled = np.einsum("tmi,mi->tm", predicted - truth[39], heading)
    assert np.all(travelled <= np.einsum("tmi,mi->tm", truth[40:48] - truth[39], heading) + 0.003)  # never past it
    assert all(e.tracking for e in est[40:48]) and not est[40].detected.any()
    lost = int(np.ceil(cfg.lost_after_s / DT))
    assert est[60 + lost - 2].tracking and not est[60 + lost + 1].tracking
    assert not any(e.tracking for e in est[60 + lost + 1:])


def test_filter_reinitialises_on_a_jump():
    t, truth, z = _trajectory(40)
    z[30:, 0] += [0.2, 0.0, 0.0]           # the palm measurement jumps 20 cm (e.g. a re-detection)
    for kind in ("pf", "kf"):
        est = _run(make_filter(FilterConfig(kind=kind)), t, z)
        assert np.linalg.norm(est[30].positions_m[0] - z[30, 0]) < 0.01


def test_bridged_measurements_count_but_do_not_keep_tracking():
    cfg = FilterConfig(lost_after_s=0.3)
    t, truth, z = _trajectory(60)
    detected = np.ones((60, 3), bool)
    detected[20:, 2] = False
    pf = ParticleFilter(cfg)
    est = [pf.update(ti, zi, d, bridged=~d) for ti, zi, d in zip(t, z, detected)]
    err = np.linalg.norm(est[-1].positions_m[2] - truth[-1, 2])
    assert err < 0.005 and est[30].bridged[2] and not est[-1].tracking


def test_kalman_baseline_and_raw_measurement():
    t, truth, z = _trajectory(120)
    kf = _run(KalmanBaseline(FilterConfig(kind="kf", accel_noise_m_s2=STEADY)), t, z)
    raw = _run(RawMeasurement(FilterConfig(kind="none")), t, z)
    np.testing.assert_allclose(raw[-1].positions_m, z[-1])
    raw_err = np.sqrt(np.mean(np.sum((z[30:] - truth[30:]) ** 2, axis=2).sum(axis=1)))
    assert _rmse(kf, truth) < 0.85 * raw_err
    mean_velocity = np.mean([e.velocities_m_s for e in kf[60:]], axis=0)
    assert np.allclose(mean_velocity, [[0.15, -0.05, 0.1], [0.15, -0.05, 0.12], [0.1, -0.05, 0.1]], atol=0.02)
    assert isinstance(make_filter(FilterConfig(kind="pf")), ParticleFilter)


def test_time_going_backwards_restarts_the_filter():
    t, truth, z = _trajectory(20)
    pf = ParticleFilter(FilterConfig())
    _run(pf, t, z)
    est = pf.update(0.0, z[0], np.ones(3, bool))
    np.testing.assert_allclose(est.positions_m, z[0], atol=0.006)


@pytest.mark.slow
def test_tracking_benchmark_on_wave_keeps_every_frame_and_the_palm_within_3_mm():
    """What ``hmi-bench tracking --scenario wave --seed 0`` measures and holds with margin: every
    frame tracked, the hand position within 3 mm RMS (measured 1.4 mm) and never worse than the raw
    detections, the gripper right in >= 99 % of frames (measured 100 %), the orientation within
    3 deg RMS (measured 2.3 deg for the particle filter, 2.4 deg raw).

    The orientation target of 2 deg RMS is not met under the Kinect sensor model for any filter;
    the benchmark reports it (docs/sensor-model.md)."""
    parser = argparse.ArgumentParser()
    bench_tracking.configure(parser)
    result = bench_tracking.run(parser.parse_args(["--scenario", "wave", "--filters", "none,pf"]))
    pf, raw = result["filters"]["pf"], result["filters"]["none"]
    assert result["frames"] == 900
    assert pf["tracking_lost_pct"] == 0.0
    assert pf["hand_position_rmse_mm"] <= 3.0
    assert pf["hand_position_rmse_mm"] <= raw["hand_position_rmse_mm"]
    assert pf["gripper_accuracy_pct"] >= 99.0
    assert pf["orientation_rmse_deg"] <= 3.0


@pytest.mark.parametrize("kind", ["pf", "kf"])
def test_the_gate_rejects_an_imposter_and_lets_a_lost_marker_back(kind):
    """A palm detection 6 cm off a well-tracked prediction (the forearm's skin taken for the palm
    marker) fails the gate; the true one passes; a marker whose detections fail for lost_after_s is
    let back (and re-initialised) at the next one."""
    t, truth, z = _trajectory(60)
    filt = make_filter(FilterConfig(kind=kind, accel_noise_m_s2=STEADY))
    _run(filt, t[:30], z[:30])
    imposter = z[30].copy()
    imposter[0] += [0.0, 0.06, 0.0]
    assert filt.gate(t[30], imposter, np.ones(3, bool)).tolist() == [False, True, True]
    assert filt.gate(t[30], z[30], np.ones(3, bool)).all()
    assert RawMeasurement(FilterConfig()).gate(t[30], imposter, np.ones(3, bool)).all()
    moved = z.copy()
    moved[30:, 0] += [0.0, 0.06, 0.0]      # the palm really is elsewhere now (say, a wrong track before)
    passed = []
    for i in range(30, 60):
        ok = filt.gate(t[i], moved[i], np.ones(3, bool))
        passed.append(bool(ok[0]))
        filt.update(t[i], moved[i], ok)
    first = passed.index(True)
    assert not any(passed[:first]) and (first - 1) * DT >= FilterConfig().lost_after_s - DT
    assert np.linalg.norm(filt.update(t[-1] + DT, moved[-1], np.ones(3, bool)).positions_m[0] - moved[-1, 0]) < 0.01
