"""Doppler of the ego links in the fusion, end to end on the smoke city (Sionna trace, no
mocks): the carrier-offset state finds the UE's true offset, a signal model without Doppler is
refused, and the shifts' innovations are consistent."""

import numpy as np
import pandas as pd
import pytest

from isac_sim.geometry import InputError
from isac_sim.pipeline import run_scenario
from isac_sim.pipeline.context import build_context
from isac_sim.pipeline.fusion import fusion_stage
from isac_sim.pipeline.radio import radio_stage
from isac_sim.pipeline.vo import vo_stage
from isac_sim.scenario import load_scenario

BASE = ["positioning.integrity=false", "vo.method=emulated", "camera=null"]


def _scn(tmp, *more):
    return load_scenario("scenes/smoke.yaml", [f"output.dir={tmp}",
                                               f"output.cache_dir={tmp / 'cache'}", *BASE, *more])


def test_cfo_state_converges_to_the_ue_carrier_offset(tmp_path):
    # a drifting UE clock: TDoA for the ranges, and its frequency error in every Doppler shift
    scn = _scn(tmp_path, "radio.measurement.clock_drift_ppm=0.02",
               "radio.measurement.use=[tdoa, aoa]", "fusion.use=[tdoa, aoa, doppler]")
    ctx = build_context(scn, cache_dir=tmp_path / "cache", progress=False)
    radio = radio_stage(ctx)
    fz = fusion_stage(ctx, radio, vo_stage(ctx, None))
    lay = fz.result.layout
    assert lay.cfo and lay.names[-1] == "cfo"
    true_cfo = 0.02e-6 * scn.radio.frequency_hz                         # 560 Hz
    est = fz.result.x[-1, lay.cfo_index]
    std = np.sqrt(fz.result.P[-1, lay.cfo_index, lay.cfo_index])
    assert abs(est - true_cfo) < 4 * std and std < 0.05 * true_cfo


def test_doppler_is_refused_without_a_measurement_model_that_has_it(tmp_path):
    scn = _scn(tmp_path, "radio.measurement.model=signal", "fusion.use=[toa, aoa, doppler]")
    with pytest.raises(InputError, match="fusion.use"):
        run_scenario(scn, out=tmp_path / "x", progress=False, log=lambda *a: None)


def test_doppler_updates_are_consistent_and_cost_no_accuracy(tmp_path):
    """The Doppler shifts' innovations match their stated noise (mean NIS of the accepted ones
    near its dof, 1), and fusing them keeps the fused error where it was (one LOS link an epoch
    here: with the carrier-offset state a single shift says little)."""
    p90 = {}
    for name, use in (("plain", "[toa, aoa]"), ("doppler", "[toa, aoa, doppler]")):
        res = run_scenario(_scn(tmp_path, f"fusion.use={use}"), out=tmp_path / name,
                           progress=False, log=lambda *a: None)
        p90[name] = res.metrics["fused"]["p90_m"]
        if name == "doppler":

            g = pd.read_parquet(res.run_dir / "gate_log.parquet")
            d = g[(g.kind == "doppler") & g.accepted]
            assert len(d) > 50
            assert 0.5 < d.nis.mean() < 1.5, d.nis.mean()
    assert p90["doppler"] <= 1.2 * p90["plain"], p90
