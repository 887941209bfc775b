"""NR numerology presets against the TS 38.101-1/-2 resource-block tables, and the consistency
checks of the free-form grid keys."""

from __future__ import annotations

import pytest

from isac_sim.geometry import InputError
from isac_sim.radio.numerology import N_RB, PRESETS, nr_carrier
from isac_sim.scenario import parse_scenario

BS = [{"name": "a", "position": [0, 0, 10]}]


@pytest.mark.parametrize("scs, bw, f, n_rb", [
    # TS 38.101-1 Table 5.3.2-1 (FR1): 15 kHz 20 MHz 106 RB, 30 kHz 100 MHz 273, 60 kHz 100 MHz 135
    (15, 20, 3.5e9, 106), (30, 100, 3.5e9, 273), (30, 40, 3.5e9, 106), (60, 100, 3.5e9, 135),
    # TS 38.101-2 Table 5.3.2-1 (FR2-1): 120 kHz 400 MHz 264, 100 MHz 66; 60 kHz 200 MHz 264
    (120, 400, 28e9, 264), (120, 100, 28e9, 66), (60, 200, 39e9, 264),
    # FR2-2 (Rel-17): 960 kHz 2000 MHz 148, 480 kHz 1600 MHz 248
    (960, 2000, 60e9, 148), (480, 1600, 66e9, 248),
])
def test_resource_blocks_match_ts_38_101(scs, bw, f, n_rb):
    c = nr_carrier(scs, bw, f)
    assert c.n_rb == n_rb and c.num_subcarriers == 12 * n_rb
    assert c.bandwidth_hz == pytest.approx(12 * n_rb * scs * 1e3)
    assert c.bandwidth_hz < c.channel_bandwidth_hz          # guard bands on both sides


def test_every_table_entry_fits_its_channel_with_a_guard_band():
    for (_, scs), table in N_RB.items():
        for bw, n in table.items():
            occupied = 12 * n * scs * 1e3
            assert 0.75 * bw * 1e6 < occupied < bw * 1e6, (scs, bw)


def test_presets_resolve_in_a_scenario_and_the_run_states_the_spacing():
    scn = parse_scenario({"name": "t", "radio": {"frequency_hz": 28e9, "base_stations": BS,
                                                  "numerology": {"preset": "fr2_120khz_400mhz"}}})
    r = scn.radio
    assert (r.num_subcarriers, r.nr_resource_blocks) == (3168, 264)
    assert r.bandwidth_hz == pytest.approx(380.16e6)
    assert r.subcarrier_spacing_hz == pytest.approx(120e3)
    # the resolved scenario round-trips (a run folder's scenario.yaml parses back the same)
    again = parse_scenario(scn.model_dump(mode="json"))
    assert again.radio == r
    sub = parse_scenario({"name": "t", "radio": {"frequency_hz": 140e9, "base_stations": BS,
                                                  "numerology": {"preset": "subthz_960khz_2000mhz"}}})
    assert sub.radio.num_subcarriers == 12 * 148
    assert set(PRESETS) >= {"fr1_30khz_100mhz", "fr2_120khz_400mhz", "subthz_960khz_2000mhz"}
    # free-form keys stay, with their spacing stated
    free = parse_scenario({"name": "t", "radio": {"base_stations": BS}}).radio
    assert free.numerology is None and free.subcarrier_spacing_hz == pytest.approx(390625.0)


@pytest.mark.parametrize("radio, field", [
    ({"numerology": {"scs_khz": 120, "channel_bandwidth_mhz": 300}},
     "radio.numerology.channel_bandwidth_mhz"),
    ({"numerology": {"scs_khz": 90, "channel_bandwidth_mhz": 100}}, "radio.numerology.scs_khz"),
    ({"numerology": {"preset": "fr2_120khz_400mhz"}, "num_subcarriers": 1024},
     "radio.num_subcarriers"),
    ({"frequency_hz": 3.5e9, "numerology": {"preset": "fr2_120khz_400mhz"}},
     "radio.numerology.preset"),
    ({"numerology": {"preset": "nope"}}, "radio.numerology.preset"),
    ({"numerology": {"scs_khz": 120}}, "radio.numerology"),
    ({"frequency_hz": 140e9, "numerology": {"scs_khz": 960, "channel_bandwidth_mhz": 2000}},
     "radio.numerology"),
    ({"subcarrier_spacing_hz": 120e3}, "radio.subcarrier_spacing_hz"),
])
def test_inconsistent_grids_are_one_line_errors_naming_the_field(radio, field):
    with pytest.raises(InputError) as e:
        parse_scenario({"name": "t", "radio": dict(radio, base_stations=BS)})
    msg = str(e.value)
    assert field in msg and "fix:" in msg and "\n" not in msg
