"""The NR downlink positioning reference signal's resource-element pattern (TS 38.211 §7.4.1.7).

A DL-PRS resource occupies ``L_PRS`` consecutive OFDM symbols with a comb of size
``K_comb``: in symbol ``l`` (counted from the resource's first symbol) subcarrier ``k`` carries
PRS where ``k = m K_comb + ((k_offset + k'(l)) mod K_comb)``, with the resource's RE offset
``k_offset`` and the per-symbol frequency offset ``k'(l)`` of TS 38.211 Table 7.4.1.7.3-1
(Rel-16):

    ================  ========================================
    K_comb            k'(l) for l = 0, 1, ..., 11
    ================  ========================================
    2                 0 1 0 1 0 1 0 1 0 1 0 1
    4                 0 2 1 3 0 2 1 3 0 2 1 3
    6                 0 3 1 4 2 5 0 3 1 4 2 5
    12                0 6 3 9 1 7 4 10 2 8 5 11
    ================  ========================================

and the (``K_comb``, ``L_PRS``) pairs the table defines: comb 2 with 2, 4, 6 or 12 symbols,
comb 4 with 4 or 12, comb 6 with 6 or 12, comb 12 with 12. In every such pair each residue
``0 .. K_comb - 1`` recurs ``L_PRS / K_comb`` times, so the receiver's de-staggering (the
average of each subcarrier over the symbols that carry it) gives a full-band comb-1
estimate: the unambiguous delay range of the whole symbol, ``N / B``, instead of
``N / (K_comb B)``.

Energy: a symbol's power sits on its ``N / K_comb`` PRS subcarriers (a boost of ``K_comb``
per RE, as a PRS symbol that carries nothing else), so each de-staggered subcarrier has the
energy of ``L_PRS`` full-grid REs: the resource's post-processing SNR is ``L_PRS`` times that
of one full-grid symbol.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

K_PRIME = {2: (0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1),
           4: (0, 2, 1, 3, 0, 2, 1, 3, 0, 2, 1, 3),
           6: (0, 3, 1, 4, 2, 5, 0, 3, 1, 4, 2, 5),
           12: (0, 6, 3, 9, 1, 7, 4, 10, 2, 8, 5, 11)}
"""TS 38.211 Table 7.4.1.7.3-1: ``k'`` by comb size, for symbols 0..11 of the resource."""

SYMBOLS = {2: (2, 4, 6, 12), 4: (4, 12), 6: (6, 12), 12: (12,)}
"""The number of symbols ``L_PRS`` the table defines for each comb size (Rel-16)."""


def check_prs(comb_size: int, symbols: int, re_offset: int) -> None:
    """Raise ``ValueError("... (fix: ...)")`` for a comb / symbol / RE-offset combination that
    TS 38.211 does not define."""
    if comb_size not in K_PRIME:
        raise ValueError(f"measurement.signal.prs.comb_size: {comb_size} is not an NR DL-PRS "
                         f"comb (fix: one of {sorted(K_PRIME)})")
    if symbols not in SYMBOLS[comb_size]:
        raise ValueError(f"measurement.signal.prs.symbols: {symbols} symbols with comb "
                         f"{comb_size} is not in TS 38.211 Table 7.4.1.7.3-1 (fix: one of "
                         f"{list(SYMBOLS[comb_size])})")
    if not 0 <= re_offset < comb_size:
        raise ValueError(f"measurement.signal.prs.re_offset: {re_offset} must be in "
                         f"0..{comb_size - 1} for comb {comb_size} (fix: a value below the comb "
                         "size)")


def symbol_offsets(comb_size: int, symbols: int, re_offset: int = 0) -> np.ndarray:
    """Return ``(L_PRS,)`` the first PRS subcarrier of each symbol of the resource,
    ``(k_offset + k'(l)) mod K_comb``."""
    check_prs(comb_size, symbols, re_offset)
    return (re_offset + np.asarray(K_PRIME[comb_size][:symbols])) % comb_size


def symbol_subcarriers(num_subcarriers: int, comb_size: int, symbols: int,
                       re_offset: int = 0) -> list[np.ndarray]:
    """Return, per symbol of the resource, the ``(N / K_comb,)`` subcarrier indices that carry
    PRS (0-based over the ``N`` subcarriers of the grid)."""
    return [np.arange(o, num_subcarriers, comb_size)
            for o in symbol_offsets(comb_size, symbols, re_offset)]


def destagger(pairs: Iterable[tuple[np.ndarray, np.ndarray]], num_subcarriers: int
              ) -> np.ndarray:
    """Return the de-staggered estimate ``(L, N, ...)`` from ``(y, idx)`` pairs, one per symbol
    of the resource (consumed one at a time, so a generator keeps one symbol in memory):
    ``y (L, K_l, ...)`` the symbol's values at its PRS subcarriers ``idx (K_l,)``. Each
    subcarrier is the sum of the values at it over the ``n_k`` symbols that carry it, divided
    by ``sqrt(n_k)``: unit noise per RE stays unit noise and a per-RE amplitude ``a`` becomes
    ``a sqrt(n_k)``. Raises ``ValueError`` if a subcarrier is carried by no symbol."""
    out = None
    count = np.zeros(num_subcarriers)
    for y, idx in pairs:
        if out is None:
            out = np.zeros((y.shape[0], num_subcarriers) + y.shape[2:], dtype=y.dtype)
        out[:, idx] += y
        count[idx] += 1
    if out is None or np.any(count == 0):
        raise ValueError("PRS resource leaves subcarriers uncovered (fix: a TS 38.211 "
                         "comb / symbol pair)")
    scale = (1.0 / np.sqrt(count)).astype(out.real.dtype)
    return out * scale.reshape((1, -1) + (1,) * (out.ndim - 2))
