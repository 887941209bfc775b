"""The run's PEB counts line-of-sight links only (isac_sim.pipeline.radio.los_peb_m): an NLOS
link with an unknown bias adds no position information (Shen & Win 2010, Part I)."""

from __future__ import annotations

import numpy as np
import pytest

from isac_sim.pipeline.radio import los_peb_m
from isac_sim.radio.measurements import SPEED_OF_LIGHT as C
from isac_sim.radio.measurements import RadioMeasurements


def _two_links(los_second: bool, valid_first: bool = True):
    """Epoch 0: BS 0 at the UE's height 50 m west of it (array facing +x, boresight on the UE),
    BS 1 60 m north of it; ToA std 1 ns (0.3 m), AoA stds 10 mrad."""
    E, B = 1, 2
    bs = np.array([[0.0, 0.0, 1.5], [50.0, 60.0, 1.5]])
    rot = np.stack([np.eye(3), np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])])
    full = lambda v: np.full((E, B), v, float)
    valid = np.array([[valid_first, True]])
    return RadioMeasurements(
        t_s=np.zeros(E), bs_names=("a", "b"), bs_pos_m=bs, bs_rot=rot, valid=valid,
        toa_s=full(1e-7), aoa_theta_rad=full(np.pi / 2), aoa_phi_rad=full(0.0),
        aod_theta_rad=full(np.nan), aod_phi_rad=full(np.nan), std_toa_s=full(1e-9),
        std_aoa_theta_rad=full(0.01), std_aoa_phi_rad=full(0.01), corr_aoa=full(0.0),
        std_aod_theta_rad=full(np.nan), std_aod_phi_rad=full(np.nan), corr_aod=full(np.nan),
        snr_db=full(30.0), los=np.array([[True, los_second]]), clock_offset_s=np.zeros(E),
        bias_m=full(0.0))


UE = np.array([[50.0, 0.0, 1.5]])


def test_an_nlos_link_adds_no_information_hand_computed_two_link_case():
    # the LOS link alone, height known: its range fixes x (0.3 m), its azimuth y (d 10 mrad =
    # 0.5 m); its zenith says nothing in the horizontal plane at the array's height
    meas = _two_links(los_second=False)
    expected = np.hypot(C * 1e-9, 50.0 * 0.01)
    peb = los_peb_m(UE, meas, use=("toa", "aoa"), solve_height=False)
    assert peb[0] == pytest.approx(expected, rel=1e-9)
    # counting the NLOS link as LOS (the former bound) is optimistic
    optimistic = los_peb_m(UE, meas, use=("toa", "aoa"), solve_height=False, all_links=True)
    assert optimistic[0] < 0.8 * expected
    # both links LOS: the two-link bound, the same as counting every link
    both = _two_links(los_second=True)
    assert los_peb_m(UE, both, use=("toa", "aoa"), solve_height=False)[0] == \
        pytest.approx(optimistic[0], rel=1e-12)


def test_no_los_link_means_no_finite_bound():
    meas = _two_links(los_second=False, valid_first=False)
    assert np.isnan(los_peb_m(UE, meas, use=("toa", "aoa"), solve_height=False)[0])
    # a single LOS range without angles does not fix a 2-D position either
    meas = _two_links(los_second=False)
    assert np.isnan(los_peb_m(UE, meas, use=("toa",), solve_height=False)[0])
