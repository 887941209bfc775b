"""Communication over the traced channels: beam codebooks, beam selection, rate, overhead.

One concept per module: :mod:`.codebook` (steering vectors, the DFT codebook), :mod:`.channel`
(a link's beamformed wideband gains), :mod:`.beams` (exhaustive and position-aided selection),
:mod:`.rate` (Shannon and NR-MCS spectral efficiency), :mod:`.overhead` (beam-training air
time), :mod:`.kpi` (the ``comms`` block of ``metrics.json``). The stage that runs them is
:func:`isac_sim.pipeline.comms.comms_stage`. Numpy and scipy only.
"""
