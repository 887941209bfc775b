"""The run's consistency figures (``isac_sim.pipeline.scoring``): horizontal NEES where
road-height aiding pins the height, gate-truncated NIS, batch-means intervals in metrics."""

import numpy as np
import pytest

from fusion import FilterConfig, GateConfig, Measurement, PositionFix, ProcessNoise, run_filter
from fusion.simulate import default_base_stations, simulate_drive, simulate_radio, simulate_vo
from isac_sim.geometry import Trajectory
from isac_sim.pipeline.scoring import (NEES_STATES, NEES_STATES_HEIGHT_PINNED, _flat_consistency,
                                       consistency, is_height_pinned, nees_series)

P0 = np.diag([0.5, 0.5, 0.5, 0.02, 1.0, 1.0, 1.0, 0.1, 0.05]) ** 2


def _run(seed, *, height_aiding):
    rng = np.random.default_rng(seed)
    truth = simulate_drive(30.0)
    t_vo = np.round(np.arange(0.0, 30.0 + 1e-9, 0.1), 3)
    vo = simulate_vo(rng, truth, t_vo)
    t_r = np.round(np.arange(0.05, 30.0, 0.2), 3)
    meas, _, _ = simulate_radio(rng, truth, t_r, default_base_stations(), nlos_probability=0.0)
    if height_aiding:   # the known road height: exact, taken with a 0.3 m std as the pipeline does
        z = truth.state(t_r)[:, 2]
        meas += [Measurement(float(t), PositionFix(np.array([[0.09]]), dims=(2,), source="height"),
                             np.array([zz]), track=False) for t, zz in zip(t_r, z)]
    x0 = truth.state([0.0])[0]
    x0[:4] += rng.normal(0, np.sqrt(np.diag(P0)[:4]))
    res = run_filter(x0, P0, 0.0, vo=vo, measurements=meas, t_out=t_r, config=FilterConfig(
        noise=ProcessNoise(), gate=GateConfig(probability=0.99)))
    t_gt = np.round(np.arange(0.0, 30.0 + 1e-9, 0.01), 3)
    return Trajectory(t_gt, truth.poses(t_gt)), res, t_r


def test_height_pinned_nees_is_horizontal_with_expected_two():
    gt, res, t_r = _run(0, height_aiding=True)
    assert is_height_pinned(res)
    c = consistency(gt, res, times=t_r)
    assert c["nees_pos"]["expected"] == 2 and c["nees_pos"]["states"] == [0, 1]
    assert c["nees_pos_yaw"]["expected"] == 3 and c["nees_pos_yaw"]["states"] == [0, 1, 3]
    # the caller may force either set; the horizontal NEES is the 3-dof one less the height
    full = nees_series(gt, res, t_r, height_pinned=False)
    horiz = nees_series(gt, res, t_r)
    assert set(full) == {n for n, _ in NEES_STATES} == {n for n, _ in NEES_STATES_HEIGHT_PINNED}
    assert (full["nees_pos"] >= horiz["nees_pos"] - 1e-9).all()
    assert consistency(gt, res, times=t_r, height_pinned=False)["nees_pos"]["expected"] == 3
    assert c["nees_pos"]["mean_lo"] < c["nees_pos"]["mean"] < c["nees_pos"]["mean_hi"]
    assert c["nees_pos"]["batches"] >= 2 and c["nees_pos"]["count"] == len(t_r)
    # series given by the caller: the same figures
    c2 = consistency(gt, res, series=horiz)
    assert c2["nees_pos"]["mean"] == pytest.approx(c["nees_pos"]["mean"])
    flat = _flat_consistency(c)
    assert flat["nees_pos_expected"] == 2 and flat["nees_pos_dof"] == 2
    assert flat["nees_pos_states"] == "xy" and flat["nees_pos_yaw_states"] == "xy+yaw"
    assert flat["nees_pos_mean_lo"] <= flat["nees_pos_mean"] <= flat["nees_pos_mean_hi"]
    # NIS: truncated by the 0.99 gate, so expected below the mean dof, and consistent here
    g = [r for r in res.gates if r.accepted and r.source != "height" and r.kind != "vo"
         and r.nis <= r.threshold]
    d = np.array([r.dof for r in g])
    want = np.mean(np.where(d == 1, 0.92460, 1.90695))   # d F_{d+2}(g) / F_d(g) at P_G = 0.99
    assert set(d) == {1, 2} and flat["nis_expected"] == pytest.approx(want, rel=1e-4)
    assert flat["nis_expected"] < d.mean()
    assert flat["nis_mean_lo"] < flat["nis_mean"] < flat["nis_mean_hi"]


def test_without_height_aiding_the_nees_is_three_dimensional():
    gt, res, t_r = _run(1, height_aiding=False)
    assert not is_height_pinned(res)
    flat = _flat_consistency(consistency(gt, res, times=t_r))
    assert flat["nees_pos_expected"] == 3 and flat["nees_pos_states"] == "xyz"
    assert flat["nees_pos_yaw_expected"] == 4 and flat["nees_pos_yaw_dof"] == 4
