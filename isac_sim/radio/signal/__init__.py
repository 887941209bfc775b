"""Signal-level radio measurements: OFDM pilots, DFT beam sweeping, ML/ESPRIT estimation.

:class:`SignalModel` is the measurement model registered as ``signal``
(:mod:`isac_sim.radio.measurement_model`): ``SignalModel(radio)(table, rng)`` has the result
type of the geometric model; ``measure_signal(table, radio, rng)`` is its one-call form.
Modules:

- :mod:`.grid`     the pilot grid (subcarrier frequencies, comb, unambiguous delay) and the
  up-front checks of a configuration (resolvable delays, memory);
- :mod:`.prs`      the NR DL-PRS resource-element pattern (TS 38.211) and its de-staggering;
- :mod:`.synth`    the frequency response per antenna from the traced paths, AWGN, impairments;
- :mod:`.beams`    UPA steering vectors, the DFT codebook sweep and 2-D ML angle refinement;
- :mod:`.delay`    multipath delay extraction (ML/RELAX or ESPRIT) and first-path detection;
- :mod:`.estimate` the per-link estimator chain (sweep, delays, angles, refinement);
- :mod:`.model`    the measurement model that chains them, per chunk of (epoch, BS) links,
  on the shared link budget (:mod:`isac_sim.radio.link_budget`).

See ``docs/radio_signal.md``.
"""

__all__ = ["SignalModel", "SignalModelWarning", "first_path_crlb", "measure_signal"]


def __getattr__(name):
    # lazy, so the schema's check of the pilot grid (.grid, numpy only) loads no estimator
    if name in __all__:
        import importlib

        return getattr(importlib.import_module(".model", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
