"""The measurement layer's front door: pick a measurement model by name, measure, tabulate.

``model = make_measurement_model(radio)`` returns the model ``radio.measurement.model`` names,
configured once from the radio configuration; ``meas = model(table, rng)`` turns a ray-traced
:class:`~isac_sim.radio.trace.PathTable` into :class:`~isac_sim.radio.measurements.
RadioMeasurements`. Built in (both on the shared :mod:`isac_sim.radio.link_budget`):

- ``geometric`` :class:`~isac_sim.radio.geometric.GeometricModel`: first-path truth plus
  Gaussian errors at the Cramér-Rao bounds;
- ``signal`` :class:`~isac_sim.radio.signal.model.SignalModel`: OFDM pilots, beam sweep and
  ML / ESPRIT estimation on the synthesised channel.

A new model subclasses :class:`MeasurementModel` and registers itself with
``@register_measurement_model("name")`` (:mod:`isac_sim.radio.measurement_model`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .geometric import GeometricModel
from .link_budget import noise_power_dbm
from .measurement_model import MeasurementModel, measurement_model_factory, \
    register_measurement_model, registered_measurement_models
from .measurements import RadioMeasurements
from .signal.model import SignalModel
from .trace import PathTable

__all__ = ["GeometricModel", "MeasurementModel", "SignalModel", "make_measurement_model",
           "measure", "measurements_frame", "noise_power_dbm", "register_measurement_model",
           "registered_measurement_models"]


def make_measurement_model(radio) -> MeasurementModel:
    """Return the measurement model ``radio.measurement.model`` names, configured from the
    radio configuration ``radio`` (:class:`isac_sim.scenario.RadioConfig`).

    An unregistered name is an :class:`~isac_sim.geometry.errors.InputError` on
    ``radio.measurement.model`` that lists the registered ones.
    """
    return measurement_model_factory(radio.measurement.model)(radio)


def measure(table: PathTable, radio, rng: np.random.Generator) -> RadioMeasurements:
    """Return the measurements of every (epoch, base station) link: the one-call form of
    ``make_measurement_model(radio)(table, rng)``."""
    return make_measurement_model(radio)(table, rng)


def measurements_frame(meas: RadioMeasurements, peb_m: np.ndarray | None = None):
    """Return a pandas table with one row per (epoch, base station)."""
    E, B = meas.valid.shape
    ee, bb = np.meshgrid(np.arange(E), np.arange(B), indexing="ij")
    cols = dict(epoch=ee.ravel(), t_s=meas.t_s[ee.ravel()],
                bs=np.array(meas.bs_names, dtype=object)[bb.ravel()])
    for name in ("valid", "los", "toa_s", "std_toa_s", "aoa_theta_rad", "aoa_phi_rad",
                 "std_aoa_theta_rad", "std_aoa_phi_rad", "corr_aoa", "aod_theta_rad",
                 "aod_phi_rad", "std_aod_theta_rad", "std_aod_phi_rad", "corr_aod", "snr_db",
                 "bias_m"):
        cols[name] = getattr(meas, name).ravel()
    for name in ("k_factor_db", "los_hint", "crlb_std_toa_s", "crlb_std_aoa_theta_rad",
                 "crlb_std_aoa_phi_rad", "crlb_corr_aoa", "link_power_db",
                 "bias_std_aoa_theta_rad", "bias_std_aoa_phi_rad",
                 "bias_std_toa_s", "doppler_hz", "std_doppler_hz"):   # optional fields
        if getattr(meas, name, None) is not None:
            cols[name] = getattr(meas, name).ravel()
    cols["clock_offset_s"] = meas.clock_offset_s[ee.ravel()]
    if peb_m is not None:
        cols["peb_m"] = peb_m[ee.ravel()]
    return pd.DataFrame(cols)
