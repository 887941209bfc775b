"""Beam selection: an exhaustive codebook sweep, or a few candidates from a position estimate.

* **exhaustive**: every base station sweeps its whole codebook (one SSB per beam); the UE
  reports the beam of the largest received power, and the best (base station, beam) serves.
* **position-aided** (from the fused or the radio-only estimate): each base station points at
  the estimated position. The candidates are the beams that point best at the estimate and at
  the sigma points of its covariance scaled to a confidence region (``p̂ ± s·√λ_i·v_i`` for the
  eigenpairs ``(λ_i, v_i)`` of the 3×3 covariance, ``s² = χ²₃(confidence)``): one beam when the
  region is narrower than a beam, a few when it is not. Only these are swept; the UE reports
  the best as before.

The received power of a beam is the traced channel's wideband mean ``mean_k ‖H_k w‖²``; it is
measured without error (the SSB's own SNR is not modelled), the same for every strategy.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from .codebook import Codebook, best_beam_towards


def sigma_points(mean: np.ndarray, cov: np.ndarray, confidence: float) -> np.ndarray:
    """Return ``(7, 3)`` points: ``mean`` and ``mean ± s·√λ_i·v_i`` (``s² = χ²₃(confidence)``).

    ``cov (3, 3)`` [m²] may be singular (a known height has a zero row): its null directions
    give points equal to the mean.
    """
    lam, vec = np.linalg.eigh(0.5 * (cov + cov.T))
    axes = (np.sqrt(chi2.ppf(confidence, 3)) * np.sqrt(np.clip(lam, 0.0, None)) * vec).T  # (3, 3)
    return np.concatenate([mean[None], mean + axes, mean - axes])


def candidate_beams(est_pos_m: np.ndarray, cov_m2: np.ndarray, bs_pos_m: np.ndarray,
                    bs_rot: np.ndarray, coords: np.ndarray, codebook: Codebook,
                    confidence: float, max_candidates: int) -> np.ndarray:
    """Return the candidate beam indices of one base station for a position estimate.

    ``est_pos_m (3,)`` and ``cov_m2 (3, 3)`` the estimate [m, m²], ``bs_pos_m (3,)`` and
    ``bs_rot (3, 3)`` (``R_world_array``) the base station, ``coords`` its element coordinates.
    The beam towards the estimate itself comes first; then those towards the sigma points, in
    order, without repeats, at most ``max_candidates`` in all.
    """
    pts = sigma_points(est_pos_m, cov_m2, confidence)
    d = pts - bs_pos_m
    k_local = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ bs_rot   # R^T k, row-wise
    beams = best_beam_towards(codebook, coords, k_local)
    _, first = np.unique(beams, return_index=True)
    return beams[np.sort(first)][:max_candidates]


def select(rsrp: np.ndarray, candidates: list[np.ndarray]) -> tuple[int, int]:
    """Return the serving ``(base station, beam)``: the largest measured power ``rsrp (B, C)``
    among each base station's swept ``candidates[b]`` (an empty array: that one sweeps none)."""
    best, arg = -np.inf, (0, 0)
    for b, cand in enumerate(candidates):
        if len(cand) == 0:
            continue
        c = cand[int(np.argmax(rsrp[b, cand]))]
        if rsrp[b, c] > best:
            best, arg = rsrp[b, c], (b, int(c))
    return arg
