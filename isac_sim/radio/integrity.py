"""Integrity of radio-only fixes: RAIM fault detection and exclusion over link subsets, and
ARAIM-like protection levels by solution separation (multiple hypothesis solution separation).

Anchors: Brown, "A baseline GPS RAIM scheme and a note on the equivalence of three RAIM
methods", NAVIGATION 39(3), 1992 (the residual chi-square test); Blanch, Walter, Enge et al.,
"Baseline advanced RAIM user algorithm and possible improvements", IEEE TAES 51(1), 2015
(MHSS: fault modes, solution-separation thresholds, protection levels, unmonitored modes);
Walter & Enge, "Weighted RAIM for precision approach", ION GPS 1995.

A *link* is one base station's measurements at an epoch (ToA and/or the AoA pair); a link
fault is an NLOS first path (a biased range and a wrong angle), with the prior probability
``p_b`` of :func:`isac_sim.radio.nlos.fault_probability`, independent across links.

**Fault detection and exclusion** (:func:`select_subsets`): the all-in-view solution passes when
its weighted residual ``chi2 <= F^-1_{chi2(dof)}(1 - P_FA)``; otherwise every subset with one,
two, ... links removed that can be checked (``dof >= 1``) and passes its own test is a
candidate, and the largest wins; among equally large ones the most probable explanation,
``log P(removed links faulty, kept ones not) + log P(chi2_dof > chi2)`` (the prior of the
exclusion times the p-value of what is left). No candidate: the all-in-view solution is kept
with ``alarm`` set.

**Protection levels** (:func:`protection_levels`) for the selected link set ``S``, at the
integrity risk ``I``: the fault modes are the non-empty subsets ``F`` of ``S`` with prior
``pi_F = prod_{F} p prod_{S\\F} (1 - p)``. A mode is monitored when ``S \\ F`` still has a unique
solution (and at most ``max_removed`` links are removed in all); the rest, including ``F = S``,
is unmonitored with total prior ``P_nm = 1 - prod_S (1 - p) - sum_monitored pi_F``. When
``P_nm >= I`` the receiver cannot vouch for the fix (no integrity: ``available = False``).
Otherwise the budget ``I - P_nm`` (split equally between horizontal and vertical when the
height is solved) is shared equally by the ``N + 1`` modes (fault-free included) and, per
axis ``q`` (east, north, up; a horizontal axis gets half the horizontal budget ``a_q``):

* separation threshold ``T_{F,q} = K_fa sigma_ss,F,q``, ``sigma_ss^2 = P_F,qq - P_0,qq`` (the
  nested least-squares solutions' separation covariance), ``K_fa = Q^-1(P_FA / (2 n_axes N))``;
  any ``|x_F,q - x_0,q| > T_F,q`` is an alarm;
* ``PL_q = max(K_0 sigma_0,q, max_F (T_F,q + K_F sigma_F,q))`` with
  ``K_F = Q^-1(a_q / (2 (N + 1) pi_F))`` and ``K_0 = Q^-1(a_q / (2 (N + 1)))`` (the upper bound
  of Blanch et al. 2015, §"protection levels": each mode's missed-detection share);
* ``HPL = sqrt(PL_east^2 + PL_north^2)`` (both axes within their levels bounds the horizontal
  error: a union bound), ``VPL = PL_up``; NaN when the height is known.

Simplifications (documented, conservative or neutral): no nominal biases (the measurement
models' errors are zero-mean under LOS); the exclusion's own wrong-exclusion risk is not
added after an exclusion (the remaining set's modes and its alarm tests are what is
monitored); the equal-allocation bound is looser than solving the full MHSS equation.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from scipy.stats import chi2 as chi2_dist
from scipy.stats import norm

#: Upper bound on the number of removal subsets solved per epoch (ARAIM's N_faults,max idea).
MAX_SUBSETS = 128


def removal_sets(B: int, max_removed: int | None = None) -> list[tuple[int, ...]]:
    """Return the link subsets to remove, fewest first: every set of ``0 .. r`` of ``B`` links,
    ``r = max_removed`` or the largest that keeps the count at most :data:`MAX_SUBSETS`."""
    if max_removed is None:
        total, max_removed = 0, 0
        for r in range(B + 1):
            n = len(list(combinations(range(B), r)))
            if total + n > MAX_SUBSETS and r > 1:
                break
            total += n
            max_removed = r
    out: list[tuple[int, ...]] = []
    for r in range(min(max_removed, B) + 1):
        out.extend(combinations(range(B), r))
    return out


def codes(sets: list[tuple[int, ...]], B: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the bit codes ``(M,)`` of link sets and the lookup ``(2^B,)`` code -> index (-1)."""
    c = np.array([sum(1 << b for b in s) for s in sets], dtype=np.int64)
    lut = np.full(1 << B, -1, dtype=np.int64)
    lut[c] = np.arange(len(sets))
    return c, lut


def bits(mask: np.ndarray) -> np.ndarray:
    """Bit codes ``(E,)`` of boolean link masks ``(E, B)``."""
    return (np.asarray(mask, bool) * (1 << np.arange(mask.shape[-1]))).sum(-1).astype(np.int64)


def mode_log_prior(p: np.ndarray, kept: np.ndarray, faulty: np.ndarray) -> np.ndarray:
    """``log(prod_faulty p prod_{kept \\ faulty} (1 - p))`` per epoch; ``(E, B)`` inputs."""
    p = np.clip(np.nan_to_num(p, nan=0.5), 1e-300, 1 - 1e-16)
    return (np.sum(np.where(faulty, np.log(p), 0.0), -1)
            + np.sum(np.where(kept & ~faulty, np.log1p(-p), 0.0), -1))


def chi2_gate(dof: np.ndarray, p_fa: float) -> np.ndarray:
    """The chi-square test threshold at false-alarm probability ``p_fa`` (inf for dof < 1)."""
    d = np.asarray(dof)
    with np.errstate(invalid="ignore"):
        g = chi2_dist.isf(p_fa, np.maximum(d, 1))
    return np.where(d >= 1, g, np.inf)


def select_subsets(chi2: np.ndarray, dof: np.ndarray, ok: np.ndarray, n_links: np.ndarray,
                   log_prior: np.ndarray, p_fa: float) -> tuple[np.ndarray, np.ndarray]:
    """Fault detection and exclusion. Inputs ``(M, E)`` per removal set (index 0 = nothing
    removed; ``ok`` False where the set is not a hypothesis of the epoch or has no solution).
    Return ``(choice (E,) index of the selected set, alarm (E,) bool)``."""
    gate = chi2_gate(dof, p_fa)
    full_pass = ok[0] & ((dof[0] < 1) | (chi2[0] <= gate[0]))
    cand = ok & (dof >= 1) & (chi2 <= gate)
    cand[0] = False
    with np.errstate(divide="ignore", invalid="ignore"):
        score = log_prior + np.log(np.maximum(chi2_dist.sf(chi2, np.maximum(dof, 1)), 1e-300))
    key = np.where(cand, n_links * 1e4 + np.clip(np.nan_to_num(score, nan=-1e3), -1e3, 0), -np.inf)
    best = np.argmax(key, axis=0)
    found = np.isfinite(key[best, np.arange(key.shape[1])])
    choice = np.where(full_pass | ~found, 0, best)
    return choice, ~full_pass & ~found


def k_of(alpha: np.ndarray) -> np.ndarray:
    """``Q^-1(alpha)`` clipped to >= 0 (an allocation of 1/2 or more needs no margin)."""
    return norm.isf(np.clip(alpha, 1e-300, 0.5))


def protection_levels(x0: np.ndarray, P0: np.ndarray, Xm: np.ndarray, Pm: np.ndarray,
                      log_prior: np.ndarray, monitored: np.ndarray, p_fault_free: np.ndarray,
                      integrity_risk: float, p_fa: float, vertical: bool
                      ) -> dict[str, np.ndarray]:
    """Solution-separation protection levels (module docstring).

    ``x0 (E, kp)``, ``P0 (E, kp, kp)``: the selected solution and its covariance (position
    unknowns, east/north[/up]); ``Xm (M, E, kp)``, ``Pm (M, E, kp, kp)``: the fault modes'
    subset solutions; ``log_prior (M, E)`` their priors; ``monitored (M, E)`` which are fault
    modes of the epoch with a solution; ``p_fault_free (E,)`` the prior of no fault among the
    selected links. Returns ``hpl``, ``vpl`` (NaN unless ``vertical``), ``p_unmonitored``,
    ``available`` (``P_nm < integrity_risk``), ``alarm`` (a separation test failed) and
    ``worst`` (the mode whose separation exceeds its threshold most, -1 without an alarm:
    the candidate exclusion).
    """
    M, E = monitored.shape
    pi = np.where(monitored, np.exp(log_prior), 0.0)
    p_nm = np.clip(1.0 - p_fault_free - pi.sum(0), 0.0, 1.0)
    available = p_nm < integrity_risk
    budget = np.maximum(integrity_risk - p_nm, 1e-300)
    n_mon = monitored.sum(0)
    n_axes = 3 if vertical else 2
    a_h = budget / (2.0 if vertical else 1.0) / 2.0            # per horizontal axis
    a_v = budget / 2.0
    k_fa = k_of(p_fa / (2.0 * n_axes * np.maximum(n_mon, 1)))
    alarm = np.zeros(E, bool)
    worst = np.full(E, -1)                 # the mode whose separation exceeds its test most
    worst_ratio = np.ones(E)
    pl = []
    for q in range(n_axes):
        a = a_v if q == 2 else a_h
        s0 = np.sqrt(np.maximum(P0[:, q, q], 0.0))
        level = k_of(a / (2.0 * (n_mon + 1))) * s0
        for m in range(M):
            mon = monitored[m]
            if not mon.any():
                continue
            sk = np.sqrt(np.maximum(Pm[m, :, q, q], 0.0))
            sss = np.sqrt(np.maximum(Pm[m, :, q, q] - P0[:, q, q], 0.0))
            thr = k_fa * sss
            with np.errstate(divide="ignore", invalid="ignore"):
                km = k_of(a / (2.0 * (n_mon + 1) * np.maximum(pi[m], 1e-300)))
            sep = np.abs(Xm[m, :, q] - x0[:, q])
            over = mon & (sep > thr * (1 + 1e-9) + 1e-12)
            alarm |= over
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(over, sep / np.maximum(thr, 1e-300), 0.0)
            hit = over & (ratio > worst_ratio)
            worst = np.where(hit, m, worst)
            worst_ratio = np.where(hit, ratio, worst_ratio)
            level = np.where(mon, np.maximum(level, thr + km * sk), level)
        pl.append(level)
    hpl = np.hypot(pl[0], pl[1])
    vpl = pl[2] if vertical else np.full(E, np.nan)
    return dict(hpl=hpl, vpl=vpl, p_unmonitored=p_nm, available=available, alarm=alarm,
                worst=worst)
