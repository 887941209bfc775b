"""The measurement-model registry: configured callables selected by name."""

import numpy as np
import pytest

from isac_sim.geometry import InputError
from isac_sim.radio import measurement_model as mm
from isac_sim.radio.geometric import GeometricModel
from isac_sim.radio.measure import MeasurementModel, make_measurement_model, measure, \
    register_measurement_model, registered_measurement_models
from isac_sim.radio.signal.model import SignalModel
from isac_sim.scenario import BaseStation, RadioConfig
from tests.radio.test_measure import _radio as _two_bs_radio
from tests.radio.test_measure import _table as _two_bs_table

BS = [BaseStation(name="a", position=(0.0, 0.0, 20.0))]


def _radio(model="geometric", **kw):
    radio = RadioConfig(base_stations=BS, **kw)
    if model != radio.measurement.model:     # a name the scenario schema does not know
        radio = radio.model_copy(update=dict(
            measurement=radio.measurement.model_copy(update=dict(model=model))))
    return radio


@pytest.fixture
def clean_registry():
    saved = dict(mm._REGISTRY)
    yield
    mm._REGISTRY.clear()
    mm._REGISTRY.update(saved)


def test_built_in_models_are_registered_and_configured_once():
    assert {"geometric", "signal"} <= set(registered_measurement_models())
    geo = make_measurement_model(_radio())
    assert type(geo) is GeometricModel and geo.name == "geometric"
    sig = make_measurement_model(RadioConfig(base_stations=BS, num_subcarriers=128,
                                             measurement=dict(model="signal")))
    assert type(sig) is SignalModel and sig.name == "signal"
    assert sig.grid.num_pilots == 128 and sig.threshold > 1.0


def test_unknown_model_is_an_input_error_naming_the_field_and_the_choices():
    with pytest.raises(InputError) as exc:
        make_measurement_model(_radio("magic"))
    err = exc.value
    assert err.field == "radio.measurement.model"
    assert "'magic'" in err.problem
    assert "geometric" in err.problem and "signal" in err.problem
    assert "register_measurement_model" in err.fix


def test_a_user_registered_model_is_called(clean_registry):
    calls = []

    @register_measurement_model("constant")
    class Constant(MeasurementModel):
        def __init__(self, radio):
            super().__init__(radio)
            calls.append(("init", radio.tx_power_dbm))

        def __call__(self, table, rng):
            calls.append(("call", table, rng.integers(10)))
            return "measurements"

    assert "constant" in registered_measurement_models() and Constant.name == "constant"
    radio = _radio("constant", tx_power_dbm=17.0)
    assert measure("table", radio, np.random.default_rng(0)) == "measurements"
    assert calls == [("init", 17.0), ("call", "table", np.random.default_rng(0).integers(10))]
    # a plain factory function works too
    register_measurement_model("lambda")(lambda r: (lambda table, rng: (r, table)))
    assert measure("t", _radio("lambda"), None) == (_radio("lambda"), "t")


def test_a_taken_name_needs_replace(clean_registry):
    class Other(GeometricModel):
        pass

    with pytest.raises(ValueError, match="already registered"):
        register_measurement_model("geometric")(Other)
    assert type(make_measurement_model(_radio())) is GeometricModel
    register_measurement_model("geometric", replace=True)(Other)
    assert type(make_measurement_model(_radio())) is Other
    with pytest.raises(ValueError, match="non-empty"):
        register_measurement_model("")


def test_measure_is_the_model_call():
    # the one-call form and the configured model give the same numbers for the same seed
    tab = _two_bs_table(np.array([[50.0, 0.0, 1.5]] * 20))
    model = make_measurement_model(_two_bs_radio())
    a = measure(tab, _two_bs_radio(), np.random.default_rng(4))
    b = model(tab, np.random.default_rng(4))
    c = model(tab, np.random.default_rng(4))           # a model is reusable
    assert np.array_equal(b.toa_s, c.toa_s, equal_nan=True)
    for f in ("toa_s", "aoa_theta_rad", "aoa_phi_rad", "std_toa_s", "snr_db"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
