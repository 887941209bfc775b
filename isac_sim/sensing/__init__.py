"""Radar sensing at the base stations on their own OFDM signal.

One concept per module: :mod:`.radar` (the frame's time-frequency grid, echo samples,
range-Doppler maps, delay/Doppler bounds), :mod:`.cfar` (CA-CFAR), :mod:`.estimate` (ML
refinement of a detection, with its bounds), :mod:`.geometry` (a detection's position and
covariance, monostatic or bistatic), :mod:`.tracking` (multi-target tracking with Stone Soup,
OSPA), :mod:`.kpi` (the ``sensing`` block of ``metrics.json``). The stage that runs them is
:func:`isac_sim.pipeline.sensing.sensing_stage`; the echoes come from Sionna's RCS solver
there. The modules here import numpy, scipy and (tracking) Stone Soup only.
"""
