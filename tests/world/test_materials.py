"""Radio materials: ITU fits where measured, documented extensions, clear errors elsewhere."""

import math

import pytest

from isac_sim.geometry import InputError
from isac_sim.llvm import use_variant
from isac_sim.world.materials import coverage_ghz, material_at


def test_itu_values_match_the_recommendation_formula():
    # ITU-R P.2040-3 Table 3, concrete 1-100 GHz: eps' = 5.24, sigma = 0.0462 f^0.7822
    m = material_at("concrete", 28e9)
    assert m.relative_permittivity == pytest.approx(5.24)
    assert m.conductivity_s_per_m == pytest.approx(0.0462 * 28 ** 0.7822)
    assert m.source == "ITU-R P.2040-3"
    # brick 110-330 GHz band (sub-THz rows of P.2040-3)
    m = material_at("brick", 140e9)
    assert m.relative_permittivity == pytest.approx(4.15)
    assert m.conductivity_s_per_m == pytest.approx(0.0006 * 140 ** 1.5712)


def test_agrees_with_sionna_where_sionna_has_data():
    import drjit as dr  # noqa: F401
    use_variant("radio")  # points Dr.Jit at a libLLVM before mitsuba loads
    import mitsuba as mi
    from sionna.rt.radio_materials.itu import itu_material
    for name, f in [("concrete", 28e9), ("glass", 300e9), ("brick", 300e9), ("metal", 60e9),
                    ("wood", 140e9)]:
        eps, sig = itu_material(name, mi.Float(f))
        m = material_at(name, f)
        assert m.relative_permittivity == pytest.approx(float(eps[0]), rel=1e-5)
        assert m.conductivity_s_per_m == pytest.approx(float(sig[0]), rel=1e-5)


def test_metal_extends_to_thz_and_gaps_are_bridged_continuously():
    assert material_at("metal", 300e9).conductivity_s_per_m == 1e7
    # brick 40-110 GHz gap: log-linear between the two band edges, continuous at both ends
    lo, hi = material_at("brick", 40e9), material_at("brick", 110e9)
    mid = material_at("brick", 66.33e9)
    assert "interpolated" in mid.source
    w = math.log(66.33 / 40) / math.log(110 / 40)
    assert mid.relative_permittivity == pytest.approx(
        lo.relative_permittivity ** (1 - w) * hi.relative_permittivity ** w)
    just_in = material_at("brick", 40.0001e9)
    assert just_in.conductivity_s_per_m == pytest.approx(lo.conductivity_s_per_m, rel=1e-3)


@pytest.mark.parametrize("name, f", [("medium_dry_ground", 28e9), ("asphalt_concrete", 140e9),
                                     ("concrete", 400e9)])
def test_no_data_is_a_clear_error(name, f):
    with pytest.raises(InputError) as exc:
        material_at(name, f)
    msg = str(exc.value)
    assert msg.startswith("radio.frequency_hz") and name in msg and "fix:" in msg


def test_unknown_material():
    with pytest.raises(InputError, match="unknown radio material"):
        material_at("unobtainium", 28e9)


def test_coverage():
    assert coverage_ghz("medium_dry_ground") == [(1.0, 10.0)]
    assert coverage_ghz("metal") == [(1.0, 1000.0)]
