"""The UE clock: the offset common to all of a UE's ToAs at each radio epoch.

Three parts, each off by default (a synchronised UE clock, ToA usable as range):

- ``clock_offset_std_s``: white, redrawn every epoch (a UE that re-synchronises each epoch);
- ``clock_drift_ppm``: a constant frequency offset: the offset grows by ``ppm * 1e-6`` seconds
  per second from the first epoch (NR requires a UE's carrier within ±0.1 ppm of the one it
  receives, TS 38.101-2 §6.4.1; a free-running TCXO is ±0.5-2 ppm);
- ``clock_random_walk_s_per_sqrt_s``: a Wiener phase (random-walk) offset, the white-frequency
  noise of an oscillator (std ``q sqrt(dt)`` per step ``dt``).

With any of them ToA alone is biased; TDoA (a clock state per epoch) is what removes it.
"""

from __future__ import annotations

import numpy as np


def ue_clock_offsets(t_s: np.ndarray, m, rng: np.random.Generator) -> np.ndarray:
    """Return the UE clock offset [s] at each epoch ``t_s (E,)`` for the measurement config
    ``m`` (:class:`~isac_sim.scenario.MeasurementConfig`). Draws in a fixed order (white, then
    random walk), each only when configured, so a seed fixes every number."""
    t = np.asarray(t_s, dtype=float)
    E = len(t)
    clock = rng.normal(0.0, m.clock_offset_std_s, E) if m.clock_offset_std_s > 0 else np.zeros(E)
    if m.clock_drift_ppm != 0.0 and E:
        clock = clock + m.clock_drift_ppm * 1e-6 * (t - t[0])
    q = m.clock_random_walk_s_per_sqrt_s
    if q > 0 and E:
        dt = np.diff(t, prepend=t[0])
        clock = clock + np.cumsum(rng.standard_normal(E) * q * np.sqrt(dt))
    return clock
