"""Scenario schema: defaults, overrides, and one-line errors for bad input."""

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from isac_sim.geometry import InputError
from isac_sim.scenario import apply_overrides, load_scenario, parse_scenario

MINIMAL = {"name": "t", "radio": {"base_stations": [{"name": "a", "position": [0, 0, 10]}]}}


def test_defaults_fill_in():
    scn = parse_scenario(MINIMAL)
    assert scn.radio.frequency_hz == 28e9
    assert scn.scene.kind == "procedural"
    assert scn.trajectory.kind == "drive"
    assert scn.radio.base_stations[0].array.rows == 8


def test_shipped_scenarios_validate():
    for name in ("default", "smoke"):
        scn = load_scenario(f"scenes/{name}.yaml")
        assert len(scn.radio.base_stations) >= 2


def test_default_scenario_meets_the_flagship_spec():
    scn = load_scenario("scenes/default.yaml")
    assert scn.scene.kind == "procedural" and min(scn.scene.blocks) >= 2
    assert len(scn.radio.base_stations) >= 3
    assert all(b.array.rows * b.array.cols >= 64 for b in scn.radio.base_stations)
    assert scn.radio.frequency_hz == 28e9 and scn.radio.bandwidth_hz == 400e6
    assert scn.trajectory.length_m >= 300 and scn.trajectory.rate_hz == 10


@pytest.mark.parametrize("override, expect", [
    (["radio.frequency_hz=1.4e11"], ("radio", "frequency_hz", 1.4e11)),
    (["seed=9"], (None, "seed", 9)),
    (["radio.base_stations.0.position=[1, 2, 30]"], None),
])
def test_dotted_overrides(override, expect):
    data = apply_overrides(MINIMAL, override)
    scn = parse_scenario(data)
    if expect is None:
        assert scn.radio.base_stations[0].position == (1, 2, 30)
    else:
        sec, key, val = expect
        assert getattr(scn.radio if sec else scn, key) == val
    assert MINIMAL["radio"].get("frequency_hz") is None  # the input is not mutated


@pytest.mark.parametrize("data, field", [
    ({**MINIMAL, "bogus": 1}, "bogus"),
    ({**MINIMAL, "radio": {**MINIMAL["radio"], "bandwidth_hz": -1}}, "radio.bandwidth_hz"),
    ({**MINIMAL, "radio": {**MINIMAL["radio"], "max_depth": "three"}}, "radio.max_depth"),
    ({**MINIMAL, "scene": {"kind": "nope"}}, "scene"),
    ({**MINIMAL, "radio": {"base_stations": [{"name": "a", "position": [0, 0]}]}},
     "radio.base_stations[0].position"),
    ({**MINIMAL, "radio": {"base_stations": [{"name": "a", "position": [0, 0, 1]},
                                             {"name": "a", "position": [1, 0, 1]}]}},
     "radio.base_stations"),
])
def test_bad_input_names_the_field(data, field):
    with pytest.raises(InputError) as exc:
        parse_scenario(data, source="x.yaml")
    msg = str(exc.value)
    assert msg.startswith(f"x.yaml: {field}"), msg
    assert "\n" not in msg and "(fix: " in msg


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_scenario(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_scenario(bad)


def test_relative_paths_resolve_against_the_yaml(tmp_path):
    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "s.yaml"
    f.write_text(yaml.safe_dump({**MINIMAL, "scene": {"kind": "file", "path": "city.xml"}}))
    scn = load_scenario(f)
    assert scn.scene.path == (tmp_path / "sub" / "city.xml").resolve()


def test_digest_ignores_nothing_and_is_stable():
    a = parse_scenario(MINIMAL)
    b = parse_scenario(apply_overrides(MINIMAL, ["radio.tx_power_dbm=31"]))
    assert a.digest() == parse_scenario(MINIMAL).digest()
    assert a.digest() != b.digest()
    assert a.digest("scene") == b.digest("scene")


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.text(min_size=1, max_size=8), st.one_of(
    st.integers(), st.floats(allow_nan=False), st.text(max_size=5), st.none()), max_size=4))
def test_garbage_sections_raise_input_error_only(junk):
    data = {**MINIMAL, "radio": {**MINIMAL["radio"], **junk}}
    try:
        parse_scenario(data)
    except InputError as err:
        assert "\n" not in str(err)
