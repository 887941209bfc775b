"""Errors a caller of :mod:`fusion` can cause.

Each is an :class:`isac_sim.geometry.errors.InputError` (hence also a :class:`ValueError`) with
``field`` (what is wrong: a file and line, or the kind of input), ``problem`` and ``fix``, so the
simulator (or any caller) reports it as it stands: no translation needed. ``field`` defaults to
the class's :attr:`FusionInputError.default_field`.
"""

from __future__ import annotations

from isac_sim.geometry.errors import InputError


class FusionInputError(InputError):
    """Bad input to the fusion library. ``problem`` says what is wrong, ``fix`` what to do;
    ``field`` what it is about (default :attr:`default_field`)."""

    #: ``field`` of an error raised without one.
    default_field = "fusion input"

    def __init__(self, problem: str, fix: str | None, field: str | None = None):
        super().__init__(self.default_field if field is None else field, problem, fix)


class InconsistentRatesError(FusionInputError):
    """Time stamps that do not increase, or a declared rate that disagrees with them."""

    default_field = "time stamps"


class NoOverlapError(FusionInputError):
    """A sensor stream whose time stamps do not overlap the span being estimated."""

    default_field = "time span"


class NotPositiveDefiniteError(FusionInputError):
    """A covariance that is not symmetric positive definite (or holds nan/inf)."""

    default_field = "covariance"


class UnknownMeasurementError(FusionInputError):
    """A measurement type the library has no model for."""

    default_field = "measurement"


class TrajectoryFileError(FusionInputError):
    """An external VO/SLAM trajectory file that cannot be read (``field``: ``file:line``)."""

    default_field = "VO file"

    @classmethod
    def at(cls, field: str, problem: str, fix: str | None = None) -> "TrajectoryFileError":
        """Return the error for ``field`` (the ``(field, problem, fix)`` order of
        :class:`~isac_sim.geometry.errors.InputError`, as the geometry readers call it)."""
        return cls(problem, fix, field=field)


__all__ = ["FusionInputError", "InconsistentRatesError", "NoOverlapError",
           "NotPositiveDefiniteError", "UnknownMeasurementError", "TrajectoryFileError"]
