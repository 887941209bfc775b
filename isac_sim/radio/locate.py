"""Radio-only positioning: batched weighted least squares (Levenberg-Marquardt) per epoch.

Unknowns per epoch: ``(x, y[, z])``, plus a UE clock bias when ``"tdoa"`` is in ``use``.
The bias is carried as a range ``c b`` [m] (so all unknowns share one unit and the normal
matrix stays well scaled) and reported in seconds.

ToA with a common unknown clock bias *is* TDoA: differencing the ToA rows against a reference
eliminates the bias, and estimating the bias jointly from the undifferenced rows gives exactly
the same position estimate and covariance (the Schur complement of the bias in the normal
matrix is the TDoA normal matrix with its correlated differences). Using the undifferenced
rows avoids choosing a reference base station and keeps the weights diagonal, so that is what
is done here. ``"toa"`` alone assumes a synchronised UE clock (bias 0).

Measurement rows per valid link: the range ``c toa_s`` with std ``c std_toa_s`` and/or the
angle pair ``(theta, phi)`` with the 2 x 2 covariance from ``std_aoa_*`` and ``corr_aoa``;
the azimuth residual is wrapped to ``(-pi, pi]``. ``"aod"`` in ``use`` is ignored here: the
angle at the UE is in its body frame, whose attitude radio-only positioning does not know
(fusion uses it).

All epochs are solved together: the loop runs over iterations (and, for outlier rejection,
over left-out base stations), never over epochs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import integrity, models
from .crlb import angle_cov, angle_information, psd_inverse
from .measurements import SPEED_OF_LIGHT, PositionFixes, RadioMeasurements

_USES = ("toa", "tdoa", "aoa", "aod")
_STEP_TOL_M = 1e-10          # absolute step [m] below which an epoch has converged
_REL_STEP_TOL = 1e-13        # ... plus this fraction of the coordinates' magnitude


@dataclass(frozen=True)
class _Problem:
    """The measurements of a set of epochs arranged for the solver. ``E`` epochs, ``B`` BS."""

    s: np.ndarray          # (B, 3) array centres [m]
    R: np.ndarray          # (B, 3, 3)
    dims: tuple[int, ...]  # solved position coordinates, (0, 1) or (0, 1, 2)
    bias: bool             # clock bias unknown
    z0: np.ndarray         # (E,) known (or initial) height [m]
    rho: np.ndarray        # (E, B) measured ranges c * toa [m], 0 where unusable
    w_toa: np.ndarray      # (E, B) range weights [m^-2], 0 where unusable
    ang: np.ndarray        # (E, B, 2) measured (theta, phi) [rad], 0 where unusable
    W_aoa: np.ndarray      # (E, B, 2, 2) angle information [rad^-2], 0 where unusable
    rank: np.ndarray       # (E, B) number of scalar measurements the link contributes
    front: np.ndarray      # (B,) bool: the array reports front-side mirrored azimuths

    @property
    def kp(self) -> int:
        return len(self.dims)

    @property
    def k(self) -> int:
        return self.kp + int(self.bias)

    def take(self, idx: np.ndarray) -> "_Problem":
        return _Problem(self.s, self.R, self.dims, self.bias, self.z0[idx], self.rho[idx],
                        self.w_toa[idx], self.ang[idx], self.W_aoa[idx], self.rank[idx],
                        self.front)

    def position(self, X: np.ndarray) -> np.ndarray:
        """Full 3-D positions ``(E, 3)`` from unknowns ``X (E, k)``."""
        p = np.empty((X.shape[0], 3))
        p[:, 2] = self.z0
        p[:, list(self.dims)] = X[:, :self.kp]
        return p


def _build(meas: RadioMeasurements, use: Sequence[str], solve_height: bool,
           known_z: float | np.ndarray | None) -> _Problem:
    bad = [u for u in use if u not in _USES]
    if bad:
        raise ValueError(f"use: {list(bad)} not understood; choose from {_USES}")
    bias = "tdoa" in use
    has_toa = bias or "toa" in use
    has_aoa = "aoa" in use
    E, B = meas.valid.shape
    if known_z is None:
        if not solve_height:
            raise ValueError("known_z: the UE height is required when solve_height=False; "
                             "pass known_z=<height [m]> or solve_height=True")
        # Start below the masts: on their plane the height is unobservable to first order.
        z0 = np.full(E, np.min(meas.bs_pos_m[:, 2]) - 10.0)
    else:
        z0 = np.broadcast_to(np.asarray(known_z, dtype=float), (E,)).copy()
    valid = np.asarray(meas.valid, dtype=bool)

    rho = SPEED_OF_LIGHT * np.asarray(meas.toa_s, dtype=float)
    sig = SPEED_OF_LIGHT * np.asarray(meas.std_toa_s, dtype=float)
    ok_t = has_toa & valid & np.isfinite(rho) & np.isfinite(sig) & (sig > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        w_toa = np.where(ok_t, 1.0 / sig ** 2, 0.0)
    rho = np.where(ok_t, rho, 0.0)

    ang = np.stack([meas.aoa_theta_rad, meas.aoa_phi_rad], axis=-1).astype(float)
    ok_a = has_aoa & valid & np.all(np.isfinite(ang), axis=-1)
    W = angle_information(angle_cov(meas.std_aoa_theta_rad, meas.std_aoa_phi_rad,
                                    meas.corr_aoa))
    W = np.where(ok_a[..., None, None], W, 0.0)
    ang = np.where(ok_a[..., None], ang, 0.0)
    rank = ok_t.astype(int) + (W[..., 0, 0] > 0) + (W[..., 1, 1] > 0)
    dims = (0, 1, 2) if solve_height else (0, 1)
    front = np.asarray(meas.aoa_front_side if meas.aoa_front_side is not None
                       else np.zeros(B, bool), dtype=bool)
    return _Problem(np.asarray(meas.bs_pos_m, float), np.asarray(meas.bs_rot, float), dims,
                    bias, z0, rho, w_toa, ang, W, rank, front)


def _normal(X: np.ndarray, pb: _Problem, active: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(chi2 (E,), N (E, k, k), g (E, k))``: weighted residual sum of squares,
    Gauss-Newton normal matrix ``H^T W H`` and gradient ``H^T W r`` at ``X (E, k)``."""
    E, B = active.shape
    k, kp = pb.k, pb.kp
    dims = list(pb.dims)
    p = pb.position(X)[:, None, :]                                   # (E, 1, 3)
    chi2 = np.zeros(E)
    N = np.zeros((E, k, k))
    g = np.zeros((E, k))

    w = np.where(active, pb.w_toa, 0.0)
    if np.any(w > 0):
        b_m = X[:, -1:] if pb.bias else 0.0
        r = pb.rho - (models.range_m(p, pb.s) + b_m)
        h = np.zeros((E, B, k))
        h[..., :kp] = models.range_jacobian(p, pb.s)[..., dims]
        if pb.bias:
            h[..., kp] = 1.0
        use = w > 0
        r = np.where(use, r, 0.0)
        h = np.where(use[..., None], h, 0.0)
        chi2 += np.einsum("eb,eb->e", w, r * r)
        N += np.einsum("eb,ebi,ebj->eij", w, h, h)
        g += np.einsum("eb,ebi,eb->ei", w, h, r)

    W = np.where(active[..., None, None], pb.W_aoa, 0.0)
    if np.any(W != 0):
        th, ph = models.aoa_local(p, pb.s[None], pb.R[None], pb.front[None])
        r = np.stack([pb.ang[..., 0] - th, models.wrap_angle(pb.ang[..., 1] - ph)], -1)
        H = np.zeros((E, B, 2, k))
        H[..., :kp] = models.aoa_jacobian(p, pb.s[None], pb.R[None], pb.front[None])[..., dims]
        use = np.any(W != 0, axis=(-1, -2)) & np.all(np.isfinite(H), axis=(-1, -2))
        W = np.where(use[..., None, None], W, 0.0)
        r = np.where(use[..., None], r, 0.0)
        H = np.where(use[..., None, None], H, 0.0)
        chi2 += np.einsum("ebm,ebmn,ebn->e", r, W, r)
        N += np.einsum("ebmi,ebmn,ebnj->eij", H, W, H)
        g += np.einsum("ebmi,ebmn,ebn->ei", H, W, r)
    return chi2, N, g


# --------------------------------------------------------------------------- initialisation
def _solve_small(A: np.ndarray, y: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares per epoch of rows ``A (E, n, q) x = y (E, n)`` kept where ``m (E, n)``.
    Return ``(x (E, q), ok (E,))``."""
    A = np.where(m[..., None], A, 0.0)
    y = np.where(m, y, 0.0)
    inv, ok = psd_inverse(np.einsum("eni,enj->eij", A, A))
    ok &= m.sum(axis=1) >= A.shape[-1]
    x = np.einsum("eij,enj,en->ei", np.where(ok[:, None, None], inv, 0.0), A, y)
    return x, ok


def _init_toa_aoa(pb: _Problem, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Single-BS fixes ``s + rho R k(theta, phi)`` averaged over the links that have both."""
    m = active & (pb.w_toa > 0) & (pb.rank == 3)
    kw = (pb.R[None] @ models.unit_vector(pb.ang[..., 0], pb.ang[..., 1])[..., None])[..., 0]
    fix = pb.s[None] + pb.rho[..., None] * kw                       # (E, B, 3)
    n = m.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.einsum("eb,ebi->ei", m.astype(float), np.where(m[..., None], fix, 0.0)) / n[:, None]
    return p[:, list(pb.dims)], n > 0


def _init_toa_ls(pb: _Problem, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linearised ranges in the plane ``z = z0``: ``(rho - c b)^2 = |q - s'|^2 + h^2`` is
    linear in ``(q, c b, R)`` with the extra unknown ``R = |q|^2 - (c b)^2`` (``q``, ``s'``
    horizontal coordinates about the BS centroid, ``h = z0 - s_z``).

    The height is held at ``z0`` even when it is solved: masts of similar height leave it
    nearly unobservable in this linear form, and a mirror solution above the masts fits the
    ranges as well, so the Gauss-Newton refinement starts on the UE's side of them.
    """
    m = active & (pb.w_toa > 0)
    c = pb.s.mean(axis=0)[:2]
    sp = pb.s[:, :2] - c                                             # (B, 2)
    E, B = active.shape
    h2 = (pb.z0[:, None] - pb.s[None, :, 2]) ** 2
    rho = pb.rho
    if pb.bias:
        # The bias is free, so the ranges may be shifted by a common amount: shifting them to
        # start at 0 keeps the "2 rho" column from being nearly collinear with the constant
        # one when a large clock offset dominates every range.
        rho = rho - np.min(np.where(m, rho, np.inf), axis=1, keepdims=True)
    cols = [np.broadcast_to(-2.0 * sp, (E, B, 2))]
    if pb.bias:
        cols.append(2.0 * rho[..., None])
    cols.append(np.ones((E, B, 1)))
    A = np.concatenate(cols, axis=-1)
    y = rho ** 2 - np.sum(sp ** 2, axis=-1)[None] - h2
    x, ok = _solve_small(A, y, m)
    xyz = np.column_stack([x[:, :2] + c, pb.z0])
    return xyz[:, list(pb.dims)], ok


def _init_aoa(pb: _Problem, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangulation: the point (on the plane ``z = z0`` when z is known) nearest to the
    bearing lines in the least-squares sense; one bearing suffices when z is known."""
    dims = list(pb.dims)
    m = active & (pb.rank - (pb.w_toa > 0) == 2)
    kw = (pb.R[None] @ models.unit_vector(pb.ang[..., 0], pb.ang[..., 1])[..., None])[..., 0]
    P = np.eye(3) - kw[..., :, None] * kw[..., None, :]              # (E, B, 3, 3)
    P = np.where(m[..., None, None], P, 0.0)
    c0 = np.zeros((active.shape[0], 3))
    if 2 not in dims:
        c0[:, 2] = pb.z0
    M = P[..., dims, :][..., :, dims].sum(axis=1)
    rhs = np.einsum("ebij,ebj->ei", P[..., dims, :], pb.s[None] - c0[:, None, :])
    inv, ok = psd_inverse(M)
    x = np.einsum("eij,ej->ei", np.where(ok[:, None, None], inv, 0.0), rhs)
    return x, ok


def _front_back_start(pb: _Problem, active: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Return starting positions ``(E, kp)`` that respect a planar array's front/back
    ambiguity: an array that reports back-side arrivals mirrored (``pb.front``) puts each of
    its single-link fixes ``s + rho R k`` on either side, so every link's front and back
    candidates and the given start ``x`` are scored by the weighted residuals of all links, and
    the best one per epoch is kept (the mirror a naive start would lock onto fits badly)."""
    m = active & (pb.w_toa > 0) & (pb.rank == 3)
    if not m.any():
        return x
    k_loc = models.unit_vector(pb.ang[..., 0], pb.ang[..., 1])            # (E, B, 3)
    cands = [x]
    for flip in (False, True):
        kl = k_loc.copy()
        if flip:
            kl[..., 0] = np.where(pb.front[None], -kl[..., 0], kl[..., 0])
        kw = (pb.R[None] @ kl[..., None])[..., 0]
        fix = pb.s[None] + pb.rho[..., None] * kw                          # (E, B, 3)
        for b in range(pb.s.shape[0]):
            if flip and not pb.front[b]:
                continue
            c = np.where(m[:, b, None], fix[:, b][:, list(pb.dims)], np.nan)
            cands.append(c)
    best, cost = x.copy(), np.full(x.shape[0], np.inf)
    for c in cands:
        ok = np.all(np.isfinite(c), axis=1)
        chi2, _, _ = _normal(np.where(ok[:, None], c, 0.0), pb, active)
        better = ok & np.isfinite(chi2) & (chi2 < cost)
        best[better], cost[better] = c[better], chi2[better]
    return best


def _initial(pb: _Problem, active: np.ndarray) -> np.ndarray:
    """Return starting unknowns ``(E, k)``: the first closed form that applies per epoch."""
    E = active.shape[0]
    dims = list(pb.dims)
    cands = ([] if pb.bias else [_init_toa_aoa]) + [_init_toa_ls, _init_aoa]
    x = np.full((E, pb.kp), np.nan)
    todo = np.ones(E, dtype=bool)
    for f in cands:
        xi, ok = f(pb, active)
        ok &= todo & np.all(np.isfinite(xi), axis=1)
        x[ok] = xi[ok]
        todo &= ~ok
    if np.any(todo):            # last resort: the centroid of the links in use
        m = active & (pb.rank > 0)
        m = np.where(m.any(axis=1, keepdims=True), m, True)
        cen = (m.astype(float) @ pb.s) / m.sum(axis=1, keepdims=True)
        x[todo] = cen[todo][:, dims]
        if 2 in dims:
            x[todo, 2] = pb.z0[todo]
    if not pb.bias and pb.front.any():
        x = _front_back_start(pb, active, x)
    if not pb.bias:
        return x
    # Bias that best explains the ranges from the starting position (exact without noise).
    X = np.concatenate([x, np.zeros((E, 1))], axis=1)
    d = models.range_m(pb.position(X)[:, None, :], pb.s)
    m = active & (pb.w_toa > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.sum(np.where(m, pb.rho - d, 0.0), axis=1) / m.sum(axis=1)
    X[:, -1] = np.where(np.isfinite(b), b, 0.0)
    return X


# --------------------------------------------------------------------------- solver
def _solve(pb: _Problem, active: np.ndarray, max_iterations: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on all epochs at once. Return ``(X (E, k), chi2 (E,),
    cov (E, k, k), ok (E,), dof (E,))``; ``cov = (H^T W H)^-1`` at the solution."""
    E = active.shape[0]
    k = pb.k
    dof = np.sum(np.where(active, pb.rank, 0), axis=1) - k
    # Ranges alone fix a point uniquely only with one link more than unknowns: as many links
    # as unknowns may meet twice (two circles in the plane, four TDoA spheres in space), so
    # without any angle that is no fix.
    n_toa = np.sum(active & (pb.w_toa > 0), axis=1)
    n_ang = np.sum(np.where(active, pb.rank, 0), axis=1) - n_toa
    unique = (n_ang > 0) | (n_toa >= k + 1)
    X = _initial(pb, active)
    chi2, N, g = _normal(X, pb, active)
    lam = np.full(E, 1e-3)
    done = (dof < 0) | ~unique
    eye = np.eye(k)
    for _ in range(max_iterations):
        # Marquardt's scaling by diag(N) keeps the damping meaningful across m and rad rows.
        A = N + lam[:, None, None] * (np.diagonal(N, axis1=1, axis2=2)[:, :, None] * eye)
        _, solvable = psd_inverse(N)
        live = ~done & solvable & np.all(np.isfinite(X), axis=1)
        if not np.any(live):
            break
        A = np.where(live[:, None, None], A, eye)
        delta = np.linalg.solve(A, np.where(live[:, None], g, 0.0)[..., None])[..., 0]
        Xn = X + delta
        chi2n, Nn, gn = _normal(Xn, pb, active)
        acc = live & np.isfinite(chi2n) & (chi2n <= chi2)
        X = np.where(acc[:, None], Xn, X)
        chi2 = np.where(acc, chi2n, chi2)
        N = np.where(acc[:, None, None], Nn, N)
        g = np.where(acc[:, None], gn, g)
        lam = np.where(acc, np.maximum(lam * 0.1, 1e-12), lam * 10.0)
        step = np.linalg.norm(delta, axis=1)
        tiny = step <= _STEP_TOL_M + _REL_STEP_TOL * np.linalg.norm(X, axis=1)
        done |= live & (tiny | (lam > 1e12))
        done |= ~live
    cov, ok = psd_inverse(N)
    ok &= (dof >= 0) & unique & np.all(np.isfinite(X), axis=1) & np.isfinite(chi2)
    return X, chi2, cov, ok, dof


def _linearised_modes(pb: _Problem, x0: np.ndarray, active0: np.ndarray, removed: np.ndarray,
                      monitored: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the fault modes' subset solutions ``(M, E, k)`` and covariances ``(M, E, k, k)``
    **linearised at the selected solution** ``x0 (E, k)``: one Gauss-Newton step from ``x0``
    with the mode's links, ``x0 + N_m^-1 g_m(x0)``, and ``N_m^-1``.

    This is the ARAIM baseline's subset solution (Blanch et al., "Baseline advanced RAIM user
    algorithm and possible improvements", IEEE T-AES 51(1), 2015: every subset uses the
    all-in-view geometry matrix). The separation statistic ``x_m - x0`` then has covariance
    ``P_m - P_0`` exactly, which the separation test assumes. Separately solved subsets do
    not: a single-link ToA+AoA fix metres off along its range circle (an angle error) is off
    the circle's tangent by ``d^2 / 2r`` (centimetres at 3 m and 100 m), which the test reads
    as a multi-sigma separation on the axis the range measures to millimetres. NaN where a
    mode is not monitored or its normal matrix is singular."""
    M = removed.shape[0]
    E, k = x0.shape
    Xl = np.full((M, E, k), np.nan)
    Pl = np.full((M, E, k, k), np.nan)
    for m in range(1, M):
        idx = np.flatnonzero(monitored[m] & np.all(np.isfinite(x0), axis=1))
        if idx.size == 0:
            continue
        act = active0[idx] & ~removed[m][None]
        _, N, g = _normal(x0[idx], pb.take(idx), act)
        inv, ok = psd_inverse(N)
        step = np.einsum("eij,ej->ei", np.where(ok[:, None, None], inv, 0.0), g)
        Xl[m, idx] = np.where(ok[:, None], x0[idx] + step, np.nan)
        Pl[m, idx] = np.where(ok[:, None, None], inv, np.nan)
    return Xl, Pl


def locate(meas: RadioMeasurements, *, use: Sequence[str] = ("toa", "aoa"),
           solve_height: bool = False, known_z: float | np.ndarray | None = None,
           robust: bool = True, gate_chi2: float = 0.99, max_iterations: int = 20,
           fault_prob: np.ndarray | None = None, integrity_risk: float = 1e-3,
           false_alarm_probability: float | None = None, max_faults: int | None = None
           ) -> PositionFixes:
    """Return radio-only position fixes for every epoch of ``meas`` (``E`` epochs, ``B`` BS).

    ``use``: observables, any of ``"toa"`` (synchronised ranges), ``"tdoa"`` (ranges with an
    unknown common clock bias, see the module docstring), ``"aoa"``; ``"aod"`` is ignored.
    ``solve_height``: estimate z too; otherwise z is ``known_z`` [m] (scalar or ``(E,)``),
    which is then required. With ``solve_height=True`` a given ``known_z`` is only the
    starting height where the closed forms leave it open (ranges alone); without it the
    start is 10 m below the lowest mast.
    ``robust``: RAIM fault detection and exclusion (:func:`isac_sim.radio.integrity.
    select_subsets`): the all-in-view solution is tested with the chi-square test at the
    false-alarm probability ``false_alarm_probability`` (default ``1 - gate_chi2``); when it
    fails, the largest link subset (1, 2, ... links removed, up to ``max_faults``) that can be
    checked (``dof >= 1``) and passes its own test replaces it, ties broken by the removed
    links' fault priors and the chi-square p-value; its removed links are ``rejected``. With
    no such subset the all-in-view solution is kept and ``alarm`` is set.
    ``fault_prob (E, B)``: prior fault (NLOS) probability of each link
    (:func:`isac_sim.radio.nlos.fault_probability`). Given, integrity is monitored: protection
    levels ``hpl_m`` / ``vpl_m`` at ``integrity_risk`` by solution separation over the fault
    modes of the selected links (:func:`isac_sim.radio.integrity.protection_levels`), and
    ``valid`` only where the receiver can vouch for the fix: no alarm, and the prior of the
    fault modes it cannot monitor (every link faulty, a single link, ...) below the risk. A
    fix it cannot vouch for keeps its solution in ``pos_m`` / ``cov_m2`` with ``solved``
    True (e.g. a single-link ToA+AoA fix with its fault-free covariance). Without
    ``fault_prob`` every solution is ``valid`` and the protection levels are NaN.
    ``max_iterations``: Levenberg-Marquardt iterations.

    Epochs with too few (or degenerate) measurements get ``solved=valid=False`` and NaN;
    without angles, ranges count as enough only with one link more than unknowns (otherwise
    the fix may be either of two mirror points). The covariance is ``(H^T W H)^-1`` at the
    solution, position block, embedded in 3 x 3 with a zero row and column for a known z; the
    clock bias is marginalised in it. ``chi2`` is ``r^T W r`` at the solution and ``dof`` the
    number of scalar measurements minus unknowns.

    Every link subset is solved for all epochs at once: the loops run over subsets, never
    over epochs.
    """
    pb = _build(meas, use, solve_height, known_z)
    E, B = meas.valid.shape
    kp = pb.kp
    active0 = pb.rank > 0
    p_fa = (1.0 - gate_chi2) if false_alarm_probability is None else false_alarm_probability
    monitor = fault_prob is not None
    sets = integrity.removal_sets(B, max_faults) if (robust or monitor) else [()]
    set_codes, lut = integrity.codes(sets, B)
    M = len(sets)
    act_code = integrity.bits(active0)
    X = np.full((M, E, pb.k), np.nan)
    P = np.full((M, E, pb.k, pb.k), np.nan)
    c2 = np.full((M, E), np.nan)
    dofs = np.full((M, E), -1)
    oks = np.zeros((M, E), bool)
    nl = np.zeros((M, E), int)
    X[0], c2[0], P[0], oks[0], dofs[0] = _solve(pb, active0, max_iterations)
    nl[0] = active0.sum(1)
    if robust and not monitor:          # only the epochs that fail the test need subsets
        need = ~(oks[0] & ((dofs[0] < 1) | (c2[0] <= integrity.chi2_gate(dofs[0], p_fa))))
    else:
        need = np.ones(E, bool)
    for m in range(1, M):
        # a hypothesis of an epoch removes only links it has, and keeps at least one
        idx = np.flatnonzero(need & ((act_code & set_codes[m]) == set_codes[m])
                             & ((act_code & ~set_codes[m]) != 0))
        if idx.size == 0:
            continue
        act = active0[idx].copy()
        act[:, list(sets[m])] = False
        X[m, idx], c2[m, idx], P[m, idx], oks[m, idx], dofs[m, idx] = _solve(
            pb.take(idx), act, max_iterations)
        nl[m, idx] = act.sum(1)
    removed = np.array([[b in s for b in range(B)] for s in sets])          # (M, B)
    p = (np.where(active0, np.nan_to_num(np.asarray(fault_prob, float), nan=0.5), 0.0)
         if monitor else np.full((E, B), 0.5))
    lp = np.stack([integrity.mode_log_prior(p, active0, removed[m][None] & active0)
                   for m in range(M)])
    if robust:
        choice, alarm = integrity.select_subsets(c2, dofs, oks, nl, lp, p_fa)
    else:
        choice, alarm = np.zeros(E, int), np.zeros(E, bool)
    ar = np.arange(E)
    Xs, covs, chi2, ok, dof = X[choice, ar], P[choice, ar], c2[choice, ar], oks[choice, ar], \
        dofs[choice, ar]
    rejected = removed[choice] & active0
    active = active0 & ~rejected
    if robust and not monitor:
        # legacy behaviour: without priors a failed test that no subset fixes keeps the fix
        alarm &= False
    hpl = vpl = p_nm = None
    valid = ok & ~alarm
    if monitor:
        def levels(choice):
            kept = active0 & ~(removed[choice] & active0)
            sel_code = set_codes[choice]
            mon = np.zeros((M, E), bool)
            for m in range(1, M):
                # fault modes of the selected set: supersets of the exclusion, in the epoch
                sup = ((set_codes[m] & sel_code) == sel_code) & (set_codes[m] != sel_code)
                mon[m] = sup & oks[m] & ((act_code & set_codes[m]) == set_codes[m])
            lpm = np.stack([integrity.mode_log_prior(p, kept, removed[m][None] & kept)
                            for m in range(M)])
            p_ff = np.exp(integrity.mode_log_prior(p, kept, np.zeros_like(kept)))
            x_sel = X[choice, ar]
            Xl, Pl = _linearised_modes(pb, x_sel, active0, removed, mon)
            return integrity.protection_levels(x_sel[:, :kp], P[choice, ar][:, :kp, :kp],
                                               Xl[..., :kp], Pl[..., :kp, :kp], lpm, mon,
                                               p_ff, integrity_risk, p_fa,
                                               vertical=solve_height)

        res = levels(choice)
        # exclusion after a separation alarm (ARAIM FDE, one round): the mode that failed its
        # test most becomes the selection if its own chi-square test passes; its own modes
        # and separation tests are then evaluated afresh
        w = res["worst"]
        cand = ok & res["alarm"] & (w >= 0)
        wi = np.where(cand, w, 0)
        passes = cand & oks[wi, ar] & ((dofs[wi, ar] < 1) | (
            c2[wi, ar] <= integrity.chi2_gate(dofs[wi, ar], p_fa)))
        if passes.any():
            choice = np.where(passes, wi, choice)
            Xs, covs, chi2, ok, dof = (X[choice, ar], P[choice, ar], c2[choice, ar],
                                       oks[choice, ar], dofs[choice, ar])
            rejected = removed[choice] & active0
            active = active0 & ~rejected
            res = levels(choice)
        hpl, vpl, p_nm = res["hpl"], res["vpl"], res["p_unmonitored"]
        alarm = alarm | (ok & res["alarm"])
        valid = ok & ~alarm & res["available"]
        hpl = np.where(ok, hpl, np.nan)
        vpl = np.where(ok, vpl, np.nan)
        p_nm = np.where(ok, p_nm, np.nan)

    pos = pb.position(Xs)
    cov3 = np.zeros((E, 3, 3))
    cov3[:, :kp, :kp] = covs[:, :kp, :kp]
    pos[~ok] = np.nan
    cov3[~ok] = np.nan
    clock = Xs[:, -1] / SPEED_OF_LIGHT if pb.bias else np.full(E, np.nan)
    clock = np.where(ok, clock, np.nan)
    return PositionFixes(
        t_s=np.asarray(meas.t_s, dtype=float).copy(),
        pos_m=pos,
        cov_m2=cov3,
        valid=valid,
        num_bs=np.where(ok, np.sum(active, axis=1), 0).astype(int),
        rejected=rejected,
        clock_bias_s=clock,
        chi2=np.where(ok, chi2, np.nan),
        dof=dof.astype(int),
        solved=ok.copy(),
        hpl_m=hpl if hpl is not None else np.full(E, np.nan),
        vpl_m=vpl if vpl is not None else np.full(E, np.nan),
        fault_prob=np.where(active0, p, np.nan) if monitor else None,
        p_unmonitored=p_nm if p_nm is not None else np.full(E, np.nan),
        alarm=alarm,
    )
