"""The measurement-model interface and its registry of names.

A measurement model turns a ray-traced :class:`~isac_sim.radio.trace.PathTable` into noisy
first-path observations (:class:`~isac_sim.radio.measurements.RadioMeasurements`). It is
configured once from the radio configuration and then called, Sionna's ``Solver()(scene)``
idiom::

    model = make_measurement_model(radio)          # isac_sim.radio.measure
    meas = model(table, rng)

Models are registered by the name ``radio.measurement.model`` selects. The built-in ones are
``geometric`` (:class:`isac_sim.radio.geometric.GeometricModel`) and ``signal``
(:class:`isac_sim.radio.signal.model.SignalModel`); a user adds one with the decorator::

    @register_measurement_model("my-model")
    class MyModel(MeasurementModel):
        def __init__(self, radio): ...
        def __call__(self, table, rng): ...   # -> RadioMeasurements

Any callable ``factory(radio) -> model`` may be registered, a :class:`MeasurementModel`
subclass being the usual one. :func:`isac_sim.radio.measure.make_measurement_model` looks a
name up (it imports the built-in models, so they are always registered there).
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from typing import Callable, ClassVar

import numpy as np

from ..geometry.errors import InputError
from .measurements import RadioMeasurements

_REGISTRY: dict[str, Callable] = {}

#: The built-in models: name -> the module that registers it, imported on first use, so
#: checking a name (``isac-sim validate``) loads no model.
BUILTIN_MODELS: dict[str, str] = {"geometric": "isac_sim.radio.geometric",
                                  "signal": "isac_sim.radio.signal.model"}


class MeasurementModel(ABC):
    """A measurement model configured from one radio configuration.

    Subclasses take the radio configuration (:class:`isac_sim.scenario.RadioConfig`) in
    ``__init__`` and do all per-configuration work there; ``__call__(table, rng)`` measures
    one path table, drawing every random number from ``rng`` in a fixed order (one seed fixes
    every number).
    """

    name: ClassVar[str] = ""
    """The registered name (set by :func:`register_measurement_model`)."""

    def __init__(self, radio):
        self.radio = radio

    @abstractmethod
    def __call__(self, table, rng: np.random.Generator) -> RadioMeasurements:
        """Return the measurements of every (epoch, base station) link of ``table``
        (:class:`~isac_sim.radio.trace.PathTable`); shapes ``(E, B)``."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def register_measurement_model(name: str, *, replace: bool = False):
    """Return a decorator that registers ``factory(radio) -> model`` under ``name``.

    ``name`` is what ``radio.measurement.model`` selects. Registering a taken name is a
    ``ValueError`` unless ``replace`` is true. A class factory gets ``name`` as its ``name``
    attribute. The decorator returns the factory unchanged.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a measurement model name must be a non-empty string, not {name!r}")

    def decorate(factory):
        if not callable(factory):
            raise TypeError(f"measurement model {name!r}: {factory!r} is not callable")
        old = _REGISTRY.get(name)
        if old is not None and old is not factory and not replace:
            raise ValueError(f"measurement model {name!r} is already registered ({old!r}); "
                             "pass replace=True to replace it")
        _REGISTRY[name] = factory
        if isinstance(factory, type):
            factory.name = name
        return factory

    return decorate


def registered_measurement_models() -> tuple[str, ...]:
    """Return the registered model names (the built-in ones included), sorted."""
    return tuple(sorted(set(_REGISTRY) | set(BUILTIN_MODELS)))


def check_measurement_model(name: str) -> None:
    """Raise the :class:`~isac_sim.geometry.errors.InputError` of
    :func:`measurement_model_factory` when ``name`` is not registered (imports no model)."""
    if name not in _REGISTRY and name not in BUILTIN_MODELS:
        measurement_model_factory(name)


def measurement_model_factory(name: str) -> Callable:
    """Return the factory registered under ``name`` (a built-in one is imported, and so
    registered, on first use); an unknown name is an
    :class:`~isac_sim.geometry.errors.InputError` on ``radio.measurement.model`` naming the
    registered ones."""
    if name not in _REGISTRY and name in BUILTIN_MODELS:
        importlib.import_module(BUILTIN_MODELS[name])
    try:
        return _REGISTRY[name]
    except KeyError:
        raise InputError("radio.measurement.model",
                         f"unknown measurement model {name!r}; registered: "
                         f"{', '.join(registered_measurement_models())}",
                         "use one of the registered names, or register yours with "
                         "isac_sim.radio.measure.register_measurement_model") from None
