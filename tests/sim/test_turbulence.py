"""Dryden turbulence: the standard's scales, exact variances, spectra, stationarity."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from payloadstl.sim.turbulence import FT, DrydenScales, DrydenTurbulence, spectrum


def test_low_altitude_scales_follow_mil_f_8785c():
    s = DrydenScales.low_altitude(w20=10.0, altitude=100 * FT)
    k = 0.177 + 0.000823 * 100
    assert s.sigma[2] == pytest.approx(1.0)  # 0.1 W20
    assert s.sigma[0] == s.sigma[1] == pytest.approx(1.0 / k**0.4)
    assert s.length[2] == pytest.approx(100 * FT)
    assert s.length[0] == pytest.approx(100 / k**1.2 * FT)
    # clamped to the model's 10-1000 ft
    assert DrydenScales.low_altitude(5.0, 0.5) == DrydenScales.low_altitude(5.0, 10 * FT)


@pytest.mark.parametrize("airspeed", [0.0, 3.0, 12.0])
def test_stationary_variances_are_the_intensities(airspeed):
    scales = DrydenScales.low_altitude(6.0, 8.0)
    t = DrydenTurbulence(scales, airspeed, 0.4)
    assert np.allclose(t.variances(), np.square(scales.sigma), rtol=1e-9)
    # the exact discretisation keeps the stationary covariance for any step
    for dt in (1e-3, 0.02, 1.0):
        ad, qd = t.discrete(dt)
        assert np.allclose(ad @ t.stationary @ ad.T + qd, t.stationary, atol=1e-12)


def test_spectra_integrate_to_the_variances():
    scales = DrydenScales.low_altitude(5.0, 6.0)
    omega = np.logspace(-6, 6, 400001)
    phi = spectrum(scales, 5.0, omega)
    total = np.trapezoid(phi, omega, axis=1)
    assert np.allclose(total, np.square(scales.sigma), rtol=2e-3)


def test_samples_have_the_dryden_spectrum_and_heading():
    """Welch estimate of a long seeded record against Phi (within 25 % per decade band)."""
    scales = DrydenScales(sigma=(1.0, 1.0, 0.5), length=(20.0, 20.0, 6.0))
    heading = math.radians(90.0)  # wind toward +y: u along y, v along -x
    t = DrydenTurbulence(scales, 5.0, heading)
    t.reset(np.random.default_rng(3))
    dt = 0.05
    g = np.array([t.step(dt) for _ in range(200_000)])
    u, v, w = g[:, 1], -g[:, 0], g[:, 2]
    for axis, series in enumerate((u, v, w)):
        f, pxx = scipy.signal.welch(series, fs=1 / dt, nperseg=4096)
        omega = 2 * math.pi * f
        model = spectrum(scales, 5.0, omega)[axis] * (2 * math.pi)  # per Hz: Phi_f = 2 pi Phi_omega
        for lo, hi in ((0.05, 0.5), (0.5, 2.0), (2.0, 8.0)):
            band = (omega >= lo) & (omega < hi)
            ratio = pxx[band].sum() / model[band].sum()
            assert 0.75 < ratio < 1.25, (axis, lo, hi, ratio)


def test_same_seed_same_gusts_and_stationary_start():
    scales = DrydenScales.low_altitude(5.0, 6.0)
    a, b = DrydenTurbulence(scales, 5.0, 0.0), DrydenTurbulence(scales, 5.0, 0.0)
    ga, gb = a.reset(np.random.default_rng(7)), b.reset(np.random.default_rng(7))
    assert np.array_equal(ga, gb) and np.array_equal(a.step(0.02), b.step(0.02))
    # started from the stationary law: the first samples over many seeds have the full sigma
    first = np.array(
        [DrydenTurbulence(scales, 5.0, 0.0).reset(np.random.default_rng(s)) for s in range(4000)]
    )
    assert np.allclose(first.std(axis=0), scales.sigma, rtol=0.06)
