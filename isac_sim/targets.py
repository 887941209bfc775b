"""3GPP positioning accuracy targets, and which of them an estimate meets.

Each target is a horizontal (and, where stated, vertical) error bound that a share of the
epochs must meet (3GPP states it over UEs; a run's epochs are the samples here):

* Rel-16 commercial (TR 38.855 §4, the study's requirements for commercial use cases):
  horizontal error below 3 m indoor / 10 m outdoor for 80 % of the UEs;
* Rel-17 commercial (TR 38.857 §5.1): horizontal below 1 m and vertical below 3 m for 90 %;
* Rel-17 IIoT (TR 38.857 §5.1, industrial IoT): horizontal below 0.2 m and vertical below
  1 m for 90 %.

Latency and availability parts of those requirements are not checked. The percentiles come
from :func:`isac_sim.metrics.compare` (``p80_h_m``, ``p90_h_m``, ``p90_v_m``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    """A 3GPP accuracy target: ``level`` [%] of the epochs within ``h_m`` horizontally and,
    if given, ``v_m`` vertically [m]; ``source`` the document that states it."""

    name: str
    level: int
    h_m: float
    v_m: float | None
    source: str
    short: str = ""
    """A label for plots."""


TARGETS = (
    Target("Rel-16 commercial indoor", 80, 3.0, None, "3GPP TR 38.855 §4", "R16 indoor"),
    Target("Rel-16 commercial outdoor", 80, 10.0, None, "3GPP TR 38.855 §4", "R16 outdoor"),
    Target("Rel-17 commercial", 90, 1.0, 3.0, "3GPP TR 38.857 §5.1", "R17"),
    Target("Rel-17 IIoT", 90, 0.2, 1.0, "3GPP TR 38.857 §5.1", "R17 IIoT"),
)


def targets_met(block: dict) -> dict[str, bool | None]:
    """Return ``{target name: met}`` for an estimator block of ``metrics.json`` (the
    :func:`~isac_sim.metrics.compare` keys): True when its ``p{level}_h_m`` (and
    ``p{level}_v_m``) are within the target's bounds, None without those percentiles (no
    estimate)."""
    out: dict[str, bool | None] = {}
    for t in TARGETS:
        h = block.get(f"p{t.level}_h_m")
        v = block.get(f"p{t.level}_v_m") if t.v_m is not None else None
        if h is None or (t.v_m is not None and v is None):
            out[t.name] = None
        else:
            out[t.name] = bool(h <= t.h_m and (t.v_m is None or v <= t.v_m))
    return out
