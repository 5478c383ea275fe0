"""Perception errors: bounded walks, their correlation time, outlier rates, the spherical model's statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sbc_cli.errors import InputError
from sbc_cli.sim.noise import (
    SPHERICAL_BOUNDS,
    PerceptionNoise,
    fold_unit,
    spherical_error_world,
    walk_autocorrelation,
)
from sbc_cli.sim.simulator import sample_perception_noise


@given(st.floats(-1e9, 1e9, allow_nan=False))
def test_fold_maps_every_real_into_the_bounds(x):
    y = float(fold_unit(x))
    assert -1.0 <= y <= 1.0
    if -1.0 <= x <= 1.0:
        assert y == pytest.approx(x, abs=1e-12)  # the identity inside


@settings(max_examples=40, deadline=None)
@given(
    corr_s=st.floats(0.01, 100.0),
    dt_s=st.sampled_from([0.01, 0.05, 0.1]),
    seed=st.integers(0, 2**31),
    bounds=st.tuples(*[st.floats(0.0, 2.0)] * 3),
    yaw_deg=st.floats(0.0, 30.0),
)
def test_correlated_errors_never_leave_the_bounds(corr_s, dt_s, seed, bounds, yaw_deg):
    noise = PerceptionNoise("uniform", bounds, yaw_deg, dt_s, corr_s)
    rng = np.random.default_rng(seed)
    for step in range(300):
        gate = step // 100  # a new gate every 100 steps restarts the walk
        delta, dyaw = noise.sample(rng, gate, step, np.zeros(3), 0.0, np.ones(3))
        assert np.all(np.abs(delta) <= np.asarray(bounds))
        assert abs(dyaw) <= math.radians(yaw_deg)
        assert not noise.outside_bounds(delta, dyaw)


def _series(noise, n, seed=0):
    rng = np.random.default_rng(seed)
    return np.array([noise.unit(rng, 0, k) for k in range(n)])


def test_the_walk_has_the_requested_correlation_time_and_a_uniform_marginal():
    tau, dt, n = 0.5, 0.05, 40_000
    e = _series(PerceptionNoise(dt_s=dt, corr_s=tau), n)
    assert np.abs(e).max() <= 1.0
    np.testing.assert_allclose(e.var(axis=0), 1 / 3, atol=0.03)  # U[-1, 1] has variance 1/3
    lag = round(tau / dt)
    x = e - e.mean(axis=0)
    acf = (x[:-lag] * x[lag:]).mean(axis=0) / x.var(axis=0)
    expected = float(walk_autocorrelation(tau, tau))
    assert expected == pytest.approx(0.9855 * math.exp(-1), abs=2e-3)
    np.testing.assert_allclose(acf, expected, atol=0.05)
    # the estimated correlation time: -lag / ln(acf), within 15 %
    np.testing.assert_allclose(-lag * dt / np.log(acf), tau, rtol=0.15)


def test_independent_draws_are_the_original_model_bit_for_bit():
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    noise = PerceptionNoise("uniform", (0.25, 0.25, 0.15), 8.0)
    for k in range(50):
        d1, y1 = noise.sample(a, 0, k, np.zeros(3), 0.0, np.ones(3))
        d2, y2 = sample_perception_noise(b, (0.25, 0.25, 0.15), 8.0)
        assert np.array_equal(d1, d2) and y1 == float(y2)


@pytest.mark.parametrize("corr_s", [0.0, 1.0])
def test_the_bound_violation_rate_and_size_are_as_requested(corr_s):
    p, excess, n, dt = 0.1, 0.5, 40_000, 0.05
    noise = PerceptionNoise("uniform", (0.25, 0.25, 0.15), 8.0, dt, corr_s, p, excess)
    e = _series(noise, n, seed=1)
    out = np.abs(e).max(axis=1) > 1.0
    assert noise.outliers == out.sum()
    # within 4 standard deviations of p: binomial, inflated by (1 + lam) / (1 - lam) for the
    # episodes' two-state chain (lam = 1 - enter - leave, its second eigenvalue)
    inflation = 1.0
    if corr_s:
        leave = 1 - math.exp(-dt / corr_s)
        lam = 1 - leave - leave * p / (1 - p)
        inflation = (1 + lam) / (1 - lam)
        # episodes last corr_s on average (a geometric number of steps, mean 1 / leave)
        starts = np.flatnonzero(np.diff(out.astype(int)) == 1)
        ends = np.flatnonzero(np.diff(out.astype(int)) == -1)
        lengths = ends[ends > starts[0]][: len(starts) - 1] - starts[: len(starts) - 1]
        assert lengths.mean() * dt == pytest.approx(dt / leave, rel=0.15)
        # an outlier is held through its episode
        inside = np.flatnonzero(out[1:] & out[:-1])
        assert np.array_equal(e[inside], e[inside + 1])
    assert abs(out.mean() - p) <= 4 * math.sqrt(p * (1 - p) / n * inflation)
    # every component of an outlier is beyond its bound by at most the excess
    assert np.all((np.abs(e[out]) > 1.0) & (np.abs(e[out]) <= 1.0 + excess))
    assert np.all(np.abs(e[~out]) <= 1.0)


def test_bad_noise_settings_are_refused():
    for kw, name in (
        (dict(corr_s=-1.0), "noise_corr_s"),
        (dict(violation_rate=1.5), "bound_violations"),
        (dict(excess=0.0), "bound_excess"),
        (dict(model="gauss"), "noise"),
    ):
        with pytest.raises(InputError) as err:
            PerceptionNoise(**kw)
        assert err.value.parameter == name


def test_spherical_errors_grow_with_range():
    """Range error uniform in +-(base + per_m * rho); angles uniform in their bounds; lateral error ~ rho."""
    rng = np.random.default_rng(0)
    b = SPHERICAL_BOUNDS
    n = 20_000
    lateral_std = {}
    for rho in (2.0, 8.0):
        gate = np.array([rho, 0.0, 0.0])  # straight ahead: range along x, azimuth along y, elevation along z
        unit = rng.uniform(-1, 1, size=(n, 4))
        err = np.array([spherical_error_world(u, gate, np.zeros(3)) for u in unit])
        moved = gate + err
        r_err = np.linalg.norm(moved, axis=1) - rho
        bound = b.range_base_m + b.range_per_m * rho
        assert np.abs(r_err).max() <= bound * (1 + 1e-9)
        assert r_err.std() == pytest.approx(bound / math.sqrt(3), rel=0.03)
        az = np.degrees(np.arctan2(moved[:, 1], moved[:, 0]))
        el = np.degrees(np.arctan2(moved[:, 2], np.hypot(moved[:, 0], moved[:, 1])))
        assert np.abs(az).max() <= b.azimuth_deg * (1 + 1e-9) and np.abs(el).max() <= b.elevation_deg * (1 + 1e-9)
        assert az.std() == pytest.approx(b.azimuth_deg / math.sqrt(3), rel=0.03)
        assert abs(r_err.mean()) < 0.02 * bound and abs(az.mean()) < 0.02 * b.azimuth_deg
        lateral_std[rho] = err[:, 1].std()
    # the lateral error is rho * sin(azimuth error): 4 x the range, about 4 x the spread
    assert lateral_std[8.0] / lateral_std[2.0] == pytest.approx(4.0, rel=0.1)


def test_spherical_model_in_the_gate_frame_and_its_outside_count():
    noise = PerceptionNoise("spherical", (0.25, 0.25, 0.15), 8.0)
    rng = np.random.default_rng(0)
    far = [noise.sample(rng, 0, k, np.array([12.0, 0.0, 0.0]), 0.0, np.zeros(3)) for k in range(2000)]
    near = [noise.sample(rng, 1, k, np.array([1.0, 0.0, 0.0]), 0.0, np.zeros(3)) for k in range(2000)]
    out_far = np.mean([noise.outside_bounds(d, y) for d, y in far])
    out_near = np.mean([noise.outside_bounds(d, y) for d, y in near])
    # at 12 m the range error reaches 0.53 m, beyond the assumed 0.25 m; at 1 m none exceeds the box
    assert out_near == 0.0 and out_far > 0.3
