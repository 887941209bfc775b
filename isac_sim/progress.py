"""Progress of a long stage: a tqdm bar on a terminal, one line per stage in a log file.

``progress_bar(iterable, desc=..., total=..., unit=...)`` is a drop-in for the few tqdm calls
the stages make (iterate over it, or call ``update(n)`` and ``close()``; also a context
manager). On a terminal (or in a notebook) it is a tqdm bar that vanishes when done; when
stderr is a file or a pipe (``make demo > log 2>&1``, a batch job) it writes one line instead
of carriage-return frames::

    rendering 555 frames ... done in 65 s

(the part before ``done`` when the stage starts, the rest when it ends, or
``stopped after 12 of 555 frames`` when it ends early). ``enabled=False`` writes nothing.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Iterable, Iterator


def _interactive(stream: IO) -> bool:
    """A terminal, or a Jupyter kernel (its stderr is no tty but renders ``\\r`` bars)."""
    try:
        if stream.isatty():
            return True
    except (AttributeError, ValueError):
        return False
    return "ipykernel" in sys.modules and stream is sys.stderr


def bars_wanted(enabled: bool = True, stream: IO | None = None) -> bool:
    """Return whether a library's own tqdm bars should be shown: ``enabled`` and ``stream``
    (default stderr) a terminal or a notebook. Elsewhere the stage logs one line instead."""
    return bool(enabled) and _interactive(sys.stderr if stream is None else stream)


def _plural(n: int, unit: str) -> str:
    return f"{n} {unit}" if n == 1 or unit.endswith("s") else f"{n} {unit}s"


def _seconds(s: float) -> str:
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"


class LineProgress:
    """One line per stage: ``<desc> <total> <unit>s ...`` at the start and ``done in <t>``
    at :meth:`close` (see the module docstring). Iterating over it iterates ``iterable`` and
    counts; :meth:`update` counts by hand."""

    def __init__(self, iterable: Iterable | None, *, desc: str, total: int | None, unit: str,
                 stream: IO):
        self.iterable, self.desc, self.unit, self.stream = iterable, desc, unit, stream
        if total is None and iterable is not None:
            try:
                total = len(iterable)  # type: ignore[arg-type]
            except TypeError:
                total = None
        self.total, self.n, self.closed = total, 0, False
        self.t0 = time.perf_counter()
        what = "" if total is None else " " + _plural(total, unit)
        self._write(f"{desc}{what} ... ")

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # a closed stream: progress is never worth a failure
            pass

    def update(self, n: int = 1) -> None:
        self.n += n

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        dt = _seconds(time.perf_counter() - self.t0)
        if self.total is None:
            self._write(f"done, {_plural(self.n, self.unit)} in {dt}\n")
        elif self.n >= self.total:
            self._write(f"done in {dt}\n")
        else:
            self._write(f"stopped after {self.n} of {_plural(self.total, self.unit)} ({dt})\n")

    def __iter__(self) -> Iterator:
        try:
            for x in self.iterable:
                yield x
                self.n += 1
        finally:
            self.close()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


class _Silent:
    def __init__(self, iterable):
        self.iterable = iterable

    def __iter__(self):
        return iter(self.iterable)

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        return False


def progress_bar(iterable: Iterable | None = None, *, desc: str, total: int | None = None,
                 unit: str = "it", enabled: bool = True, stream: IO | None = None):
    """Return a progress reporter over ``iterable`` (or one to :meth:`update` by hand).

    ``stream`` defaults to ``sys.stderr``: a tqdm bar when it is interactive (``leave=False``),
    else a :class:`LineProgress`; nothing when ``enabled`` is False.
    """
    if not enabled:
        return _Silent(iterable)
    stream = sys.stderr if stream is None else stream
    if _interactive(stream):
        from tqdm import tqdm  # noqa: PLC0415  (third party, loaded only for a bar)

        return tqdm(iterable, desc=desc, total=total, unit=unit, leave=False, file=stream)
    return LineProgress(iterable, desc=desc, total=total, unit=unit, stream=stream)
