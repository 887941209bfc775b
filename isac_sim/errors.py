"""The project's own exception types.

Errors a user can cause (a bad scenario, a missing file, a base station inside a building, a
carrier without material data) raise :class:`InputError`; the CLI turns it into one line on
stderr and exit code 2. Anything else is a bug or an environment problem and exits with 1.
"""

from __future__ import annotations


class IsacError(Exception):
    """Base class of all errors raised on purpose by isac-sim."""


class InputError(IsacError):
    """Bad user input. ``field`` names the offending item, ``fix`` says what to do."""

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
