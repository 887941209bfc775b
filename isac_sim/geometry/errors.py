"""The project's own exception types, shared by :mod:`isac_sim`, :mod:`vo` and :mod:`fusion`.

Errors a user can cause (a bad scenario, a missing file, a base station inside a building, a
carrier without material data, a malformed trajectory file) raise :class:`InputError`: ``field``
names the offending item (a scenario key, ``file:line``), ``problem`` says what is wrong and
``fix`` what to do. The isac-sim CLI turns it into one line on stderr and exit code 2; anything
else is a bug or an environment problem and exits with 1.

:class:`InputError` is also a :class:`ValueError`, so library callers that catch ``ValueError``
keep working. The libraries' own input errors (``vo.VOInputError``, ``fusion.FusionInputError``
and its subclasses) derive from it, so one ``except InputError`` catches all of them.
"""

from __future__ import annotations


class IsacError(Exception):
    """Base class of all errors raised on purpose by isac-sim (and its vo / fusion libraries)."""


class InputError(IsacError, ValueError):
    """Bad user input. ``field`` names the offending item, ``problem`` what is wrong, ``fix``
    what to do (or None). ``str(e)`` is ``"field: problem (fix: fix)"``, one line."""

    def __init__(self, field: str, problem: str, fix: str | None = None):
        self.field = field
        self.problem = problem
        self.fix = fix
        msg = f"{field}: {problem}"
        if fix:
            msg += f" (fix: {fix})"
        super().__init__(msg)


class EnvironmentProblem(IsacError):
    """The machine lacks something isac-sim needs (e.g. a libLLVM >= 16 for Dr.Jit)."""


__all__ = ["IsacError", "InputError", "EnvironmentProblem"]
