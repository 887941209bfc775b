"""Signal-level radio measurements: OFDM pilots, DFT beam sweeping, ML/ESPRIT estimation.

``measure_signal(table, radio, rng)`` has the signature and result type of the geometric
:func:`isac_sim.radio.measure.measure`; :mod:`isac_sim.radio.measure` dispatches to it when
``radio.measurement.model == "signal"``. Modules:

- :mod:`.grid`   the pilot grid (subcarrier frequencies, comb, unambiguous delay) and the
  up-front checks of a configuration (resolvable delays, memory);
- :mod:`.synth`  the frequency response per antenna from the traced paths, AWGN, impairments;
- :mod:`.beams`  UPA steering vectors, the DFT codebook sweep and 2-D ML angle refinement;
- :mod:`.delay`  multipath delay extraction (ML/RELAX or ESPRIT) and first-path detection;
- :mod:`.model`  the measurement model that chains them, per chunk of (epoch, BS) links.

See ``docs/radio_signal.md``.
"""

from .model import measure_signal

__all__ = ["measure_signal"]
