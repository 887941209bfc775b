"""The UE clock model (isac_sim/radio/clock.py): closed forms and the random walk's variance."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from isac_sim.radio.clock import ue_clock_offsets
from isac_sim.scenario import MeasurementConfig


def test_a_constant_frequency_offset_grows_linearly():
    t = np.arange(0.0, 10.0, 0.1) + 3.0
    c = ue_clock_offsets(t, MeasurementConfig(clock_drift_ppm=0.1), np.random.default_rng(0))
    np.testing.assert_allclose(c, 0.1e-6 * (t - 3.0), rtol=0, atol=1e-18)


def test_white_offsets_are_the_former_draws():
    """Only the white part configured: the same draws as before the clock model existed."""
    t = np.arange(50) * 0.1
    c = ue_clock_offsets(t, MeasurementConfig(clock_offset_std_s=1e-8), np.random.default_rng(4))
    np.testing.assert_array_equal(c, np.random.default_rng(4).normal(0.0, 1e-8, 50))
    assert not ue_clock_offsets(t, MeasurementConfig(), np.random.default_rng(4)).any()


def test_the_random_walk_has_variance_q2_dt_per_step():
    q, dt = 1e-9, 0.1
    t = np.arange(5000) * dt
    c = ue_clock_offsets(t, MeasurementConfig(clock_random_walk_s_per_sqrt_s=q),
                         np.random.default_rng(5))
    inc = np.diff(c) / (q * np.sqrt(dt))           # standard normal if the law holds
    n = len(inc)
    lo, hi = chi2.ppf([0.0005, 0.9995], n)
    assert lo <= np.sum(inc ** 2) <= hi
