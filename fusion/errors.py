"""Errors a caller of :mod:`fusion` can cause, each a :class:`ValueError` whose message ends with
the fix. Callers (the simulator's adapter) turn them into their own one-line input errors."""

from __future__ import annotations


class FusionInputError(ValueError):
    """Bad input to the fusion library. ``problem`` says what is wrong, ``fix`` what to do."""

    def __init__(self, problem: str, fix: str):
        self.problem = problem
        self.fix = fix
        super().__init__(f"{problem} (fix: {fix})")


class InconsistentRatesError(FusionInputError):
    """Time stamps that do not increase, or a declared rate that disagrees with them."""


class NoOverlapError(FusionInputError):
    """A sensor stream whose time stamps do not overlap the span being estimated."""


class NotPositiveDefiniteError(FusionInputError):
    """A covariance that is not symmetric positive definite (or holds nan/inf)."""


class UnknownMeasurementError(FusionInputError):
    """A measurement type the library has no model for."""


class TrajectoryFileError(FusionInputError):
    """An external VO/SLAM trajectory file that cannot be read."""
