"""Frequency-dependent radio materials from mmWave to THz.

Sionna RT ships the ITU-R P.2040-3 (2023) Table 3 fits (``ε' = a·f^b``, ``σ = c·f^d`` with f in
GHz) but only inside each material's measured band, and checks every loaded material whenever
the carrier is set. isac-sim keeps those fits as they are and extends them where published
physics or measurements allow (see ``docs/materials.md`` for sources):

* **metal** above 100 GHz: the Drude conductivity of Al, Cu, Fe, ... equals its DC value to
  within a few per cent up to ~1 THz (ωτ ≪ 1; Ordal et al., Appl. Opt. 22(7):1099, 1983), so the
  ITU value σ = 10⁷ S/m holds to 1 THz.
* **gaps between two ITU bands** of one material (brick 40–110 GHz, concrete 100–110 GHz,
  marble 60–100 GHz, ...): ε' and σ are interpolated log-linearly in frequency between the two
  bands' edge values. This is marked ``interpolated`` in :func:`material_at`'s answer and in
  the run's provenance.

Anything else (e.g. ground types above 10 GHz, asphalt above 40 GHz) has no data: asking for it
raises :class:`~isac_sim.geometry.InputError` naming the material and the data it has. Users can
always give their own ``(ε', σ)`` per material in ``radio.materials``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..geometry import InputError


def _itu_table() -> dict[str, dict[tuple[float, float], tuple[float, float, float, float]]]:
    # Sionna's copy of ITU-R P.2040-3 Table 3 is the reference; importing it (rather than
    # copying numbers) keeps us in step with Sionna's corrections.
    from sionna.rt.radio_materials.itu import ITU_MATERIALS_PROPERTIES  # noqa: PLC0415

    return ITU_MATERIALS_PROPERTIES


# Extensions beyond ITU-R P.2040-3: name -> list of (f_lo_ghz, f_hi_ghz, eps_r, sigma_s_per_m, source)
EXTENSIONS: dict[str, list[tuple[float, float, float, float, str]]] = {
    "metal": [(100.0, 1000.0, 1.0, 1.0e7,
               "Drude conductivity ~ DC value below 1 THz (Ordal et al., Appl. Opt. 1983)")],
}


@dataclass(frozen=True)
class MaterialParams:
    """Radio parameters of a material at one frequency."""

    name: str
    relative_permittivity: float
    conductivity_s_per_m: float
    source: str  # "ITU-R P.2040-3", "interpolated ...", an extension's citation, or "user"


def _eval_fit(params: tuple[float, float, float, float], f_ghz: float) -> tuple[float, float]:
    a, b, c, d = params
    return a * f_ghz ** b, c * f_ghz ** d


def known_materials() -> list[str]:
    return sorted(set(_itu_table()) | set(EXTENSIONS))


def coverage_ghz(name: str) -> list[tuple[float, float]]:
    """Return the frequency bands [GHz] for which ``name`` has data (incl. bridged gaps)."""
    bands = sorted(list(_itu_table().get(name, {}).keys()) +
                   [(lo, hi) for lo, hi, *_ in EXTENSIONS.get(name, [])])
    merged: list[list[float]] = []
    for lo, hi in bands:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    # bridged gaps join everything between the first and last band
    return [(merged[0][0], merged[-1][1])] if merged else []


def material_at(name: str, frequency_hz: float, *, field: str = "radio.frequency_hz"
                ) -> MaterialParams:
    """Return ``(ε', σ)`` of material ``name`` at ``frequency_hz``.

    Raises InputError when the material is unknown or has no data at that frequency.
    """
    table = _itu_table()
    if name not in table and name not in EXTENSIONS:
        raise InputError(f"material '{name}'", "unknown radio material",
                         f"use one of {', '.join(known_materials())} or give its permittivity "
                         "and conductivity in radio.materials")
    f = frequency_hz / 1e9
    # Exact bands first, ITU before extensions; Sionna takes the first matching ITU band.
    for band, params in table.get(name, {}).items():
        if band[0] <= f <= band[1]:
            eps, sig = _eval_fit(params, f)
            return MaterialParams(name, eps, sig, "ITU-R P.2040-3")
    for lo, hi, eps, sig, src in EXTENSIONS.get(name, []):
        if lo <= f <= hi:
            return MaterialParams(name, eps, sig, src)
    # A gap between two measured bands: interpolate log-linearly between the nearest edges.
    edges: list[tuple[float, float, float]] = []  # (f_edge, eps, sigma)
    for band, params in table.get(name, {}).items():
        for fe in band:
            edges.append((fe, *_eval_fit(params, fe)))
    for lo, hi, eps, sig, _ in EXTENSIONS.get(name, []):
        edges += [(lo, eps, sig), (hi, eps, sig)]
    below = [e for e in edges if e[0] < f]
    above = [e for e in edges if e[0] > f]
    if below and above:
        f0, e0, s0 = max(below, key=lambda e: e[0])
        f1, e1, s1 = min(above, key=lambda e: e[0])
        w = math.log(f / f0) / math.log(f1 / f0)
        eps = math.exp((1 - w) * math.log(e0) + w * math.log(e1))
        sig = math.exp((1 - w) * math.log(max(s0, 1e-12)) + w * math.log(max(s1, 1e-12)))
        return MaterialParams(name, eps, sig,
                              f"interpolated between ITU-R P.2040-3 bands at {f0:g} and {f1:g} GHz")
    cov = ", ".join(f"{lo:g}-{hi:g}" for lo, hi in coverage_ghz(name))
    raise InputError(field, f"material '{name}' has no data at {f:g} GHz (data: {cov} GHz)",
                     f"choose a carrier in {cov} GHz, use another material, or give "
                     f"radio.materials.{name}.relative_permittivity and conductivity_s_per_m")
