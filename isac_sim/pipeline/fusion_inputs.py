"""Radio results as the fusion library's inputs: per-link measurements or position fixes.

``fusion/`` knows nothing of the simulator. Tight coupling turns each detected link of
:class:`~isac_sim.radio.measurements.RadioMeasurements` into ToA / TDoA / AoA / AoD
:class:`fusion.Measurement` objects; loose coupling turns each
:class:`~isac_sim.radio.measurements.PositionFixes` fix into one position measurement. Every
measurement carries its index in the returned list as its id, and ``ids[i]`` says which
``(epoch, base station)`` it came from: ``bs >= 0`` a link, ``-1`` the height aiding of that
epoch, ``-2`` a position fix.
"""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from fusion import Anchor, AoA, AoD, Doppler, Measurement, PositionFix, TDoA, ToA

from ..geometry import InputError
from ..radio.measurements import SPEED_OF_LIGHT, PositionFixes, RadioMeasurements

MAX_ANGLE_STD_RAD = 0.5
"""Angle measurements with a larger std (about 29 deg) are not fused: they carry no information."""

#: ``ids`` codes in the base-station column that are not a base station.
HEIGHT_ID, FIX_ID = -1, -2


def _angle_cov(s_t, s_p, corr):
    c = corr * s_t * s_p
    return np.array([[s_t * s_t, c], [c, s_p * s_p]])


def _height(t: float, known_z: float, height_std_m: float, mid: int) -> Measurement:
    return Measurement(t, PositionFix(np.array([[height_std_m ** 2]]), dims=(2,),
                                      source="height"), np.array([known_z]), track=False, id=mid)


def _run_median_per_bs(x: np.ndarray) -> np.ndarray:
    """Return ``(B, ...)`` the median over the epochs of ``x (E, B, ...)``; a base station never
    detected (all NaN) gets the median of the others (0 without any)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # a base station never detected
        out = np.nanmedian(x, axis=0)
    fill = np.nanmedian(out) if np.isfinite(out).any() else 0.0
    return np.where(np.isfinite(out), out, fill)


def _without_persistent(sd: float, bias_sd: float, floor: float) -> float:
    """Return the white part ``sqrt(sd^2 - bias_sd^2)`` of a reported std (at least ``floor``)
    whose persistent part ``bias_sd`` a bias state carries (NaN: none)."""
    return float(np.sqrt(max(sd ** 2 - np.nan_to_num(bias_sd) ** 2, floor ** 2)))


def toa_bias_stds(meas: RadioMeasurements) -> np.ndarray | None:
    """Return ``(B,)`` the prior stds [m] of each base station's range bias: ``c`` times the
    median over the run of the persistent ToA part the measurement model reports
    (``bias_std_toa_s``), or None when it reports none."""
    bt = meas.bias_std_toa_s
    if bt is None or not (np.nan_to_num(bt) > 0).any():
        return None
    return SPEED_OF_LIGHT * _run_median_per_bs(bt)


def _range_model(u: str, meas: RadioMeasurements, e: int, b: int,
                 bias_index: int | None = None):
    """Return ``(model, z)`` of a ToA/TDoA of link ``(e, b)``, or None when it is not usable.
    With ``bias_index`` the range's persistent part is the state there, so the model's noise
    is the rest of the reported variance."""
    z, sd = SPEED_OF_LIGHT * meas.toa_s[e, b], SPEED_OF_LIGHT * meas.std_toa_s[e, b]
    if not (np.isfinite(z) and np.isfinite(sd) and sd > 0):
        return None
    if bias_index is not None:
        sd = _without_persistent(sd, SPEED_OF_LIGHT * meas.bias_std_toa_s[e, b], 1e-3 * sd)
    src = meas.bs_names[b]
    return (ToA if u == "toa" else TDoA)(meas.bs_pos_m[b], sd, source=src,
                                         bias_index=bias_index), np.array([z])


def _doppler_model(meas: RadioMeasurements, e: int, b: int, cfo_index: int | None,
                   lag_s: float = 0.0):
    """Return ``(model, z)`` of the Doppler shift of link ``(e, b)``, or None when it is not
    usable (no measurement, or a non-finite or zero std). ``lag_s``: half the VO step
    (:class:`fusion.Doppler`)."""
    z, sd = meas.doppler_hz[e, b], meas.std_doppler_hz[e, b]
    if not (np.isfinite(z) and np.isfinite(sd) and sd > 0):
        return None
    return Doppler(meas.bs_pos_m[b], SPEED_OF_LIGHT / meas.carrier_hz, sd,
                   source=meas.bs_names[b], cfo_index=cfo_index, lag_s=lag_s), np.array([z])


def aoa_bias_stds(meas: RadioMeasurements) -> np.ndarray | None:
    """Return ``(B, 2)`` the stationary stds [rad] of each base station's AoA bias (zenith,
    azimuth): the median over the run of the persistent part the measurement model reports
    (``bias_std_aoa_*``), or None when it reports none (every AoA error then white)."""
    bt, bp = meas.bias_std_aoa_theta_rad, meas.bias_std_aoa_phi_rad
    if bt is None or bp is None or not (np.nan_to_num(bt) > 0).any():
        return None
    return _run_median_per_bs(np.stack([bt, bp], axis=-1))


def _angle_model(u: str, meas: RadioMeasurements, e: int, b: int, bias_index: int | None = None):
    """Return ``(model, z)`` of an AoA/AoD of link ``(e, b)``, or None when it is not usable.
    With ``bias_index`` (AoA only) the AoA's persistent part is the state there, so the
    model's noise is the rest (the reported covariance less the bias variances)."""
    zz = np.array([getattr(meas, f"{u}_theta_rad")[e, b], getattr(meas, f"{u}_phi_rad")[e, b]])
    s_t, s_p = getattr(meas, f"std_{u}_theta_rad")[e, b], getattr(meas, f"std_{u}_phi_rad")[e, b]
    if bias_index is not None:
        floor = 1e-3 * min(s_t, s_p) if np.isfinite(min(s_t, s_p)) else 0.0
        s_t = _without_persistent(s_t, meas.bias_std_aoa_theta_rad[e, b], floor)
        s_p = _without_persistent(s_p, meas.bias_std_aoa_phi_rad[e, b], floor)
    C = _angle_cov(s_t, s_p, getattr(meas, f"corr_{u}")[e, b])
    # An estimate at the array's end-fire edge (e.g. a path from behind the panel, mirrored by
    # the planar array) has an unobservable azimuth: its std runs to 1e13 rad, which carries no
    # information and makes S singular.
    if not (np.isfinite(zz).all() and np.isfinite(C).all()) or \
            np.linalg.eigvalsh(C).min() <= 0 or np.sqrt(np.diag(C)).max() > MAX_ANGLE_STD_RAD:
        return None
    src = meas.bs_names[b]
    s = meas.bs_pos_m[b]
    if u == "aoa":
        front = bool(meas.aoa_front_side[b]) if meas.aoa_front_side is not None else False
        return AoA(s, meas.bs_rot[b], C, source=src, bias_index=bias_index,
                   front_side=front), zz
    return AoD(s, C, source=src, front_side=bool(meas.aod_front_side)), zz


def tight_measurements(meas: RadioMeasurements, use: Sequence[str], *,
                       known_z: float | None = None, height_std_m: float | None = None,
                       nlos_prior: np.ndarray | None = None,
                       aoa_bias_base: int | None = None, toa_bias_base: int | None = None,
                       cfo_index: int | None = None, doppler_lag_s: float = 0.0
                       ) -> tuple[list[Measurement], np.ndarray]:
    """Return per-link measurements and their ``(epoch, bs)`` ids ``(M, 2)``.

    ``use`` picks observables: ``toa`` (range ``c toa``), ``tdoa`` (the same pseudorange with the
    clock-bias state), ``aoa`` (at the BS array), ``aod`` (at the UE, body frame). Links with
    non-finite values or stds are skipped. With ``known_z`` and ``height_std_m`` a height
    measurement per epoch is added (id ``(epoch, -1)``). ``nlos_prior (E, B)``: each link's
    prior NLOS probability from the receiver's observables (the radio stage's
    ``fixes.fault_prob``), carried by its measurements for the filter's link test.
    ``aoa_bias_base``: the state index of base station 0's AoA-bias pair (base station ``b``'s
    at ``aoa_bias_base + 2 b``); None: no bias states. ``toa_bias_base``: the same for the
    range biases (base station ``b``'s at ``toa_bias_base + b``). ``doppler`` (each link's
    Doppler shift, a velocity measurement) needs the measurement model's Doppler; ``cfo_index``
    the state index of the UE's carrier offset it carries (None: none), ``doppler_lag_s`` half
    the VO step (:class:`fusion.Doppler`).
    """
    for u in use:
        if u not in ("toa", "tdoa", "aoa", "aod", "doppler"):
            raise InputError("fusion.use", f"unknown observable {u!r}",
                             "use toa, tdoa, aoa, aod or doppler")
    if "doppler" in use and meas.doppler_hz is None:
        raise InputError("fusion.use", "doppler needs the measurement model's Doppler shifts, and "
                         "this one measures none (the signal model, or a trace without them)",
                         "use radio.measurement.model: geometric, or drop doppler")
    out, ids = [], []
    E, _ = meas.valid.shape
    for e in range(E):
        t = float(meas.t_s[e])
        for b in np.flatnonzero(meas.valid[e]):
            for u in use:
                if u in ("toa", "tdoa"):
                    got = _range_model(u, meas, e, b, None if toa_bias_base is None
                                       else toa_bias_base + int(b))
                elif u == "doppler":
                    got = _doppler_model(meas, e, b, cfo_index, doppler_lag_s)
                else:
                    got = _angle_model(u, meas, e, b, None if aoa_bias_base is None or u != "aoa"
                                       else aoa_bias_base + 2 * int(b))
                if got is None:
                    continue
                p = None if nlos_prior is None or not np.isfinite(nlos_prior[e, b]) \
                    else float(nlos_prior[e, b])
                out.append(Measurement(t, got[0], got[1], id=len(out), nlos_prior=p))
                ids.append((e, b))
        if known_z is not None and height_std_m is not None:
            out.append(_height(t, known_z, height_std_m, len(out)))
            ids.append((e, HEIGHT_ID))
    return out, np.array(ids, dtype=int).reshape(-1, 2)


def loose_measurements(fixes: PositionFixes, *, known_z: float | None = None,
                       height_std_m: float | None = None) -> tuple[list[Measurement], np.ndarray]:
    """Return one position-fix measurement per valid fix (``(epoch, -2)`` ids), 2-D where the
    fix's height was taken as known (zero row in its covariance), plus the height measurement."""
    out, ids = [], []
    for e in np.flatnonzero(fixes.valid):
        C = fixes.cov_m2[e]
        dims = [d for d in range(3) if C[d, d] > 0]
        Cd = C[np.ix_(dims, dims)]
        if not (np.isfinite(Cd).all() and np.isfinite(fixes.pos_m[e, dims]).all()) or \
                np.linalg.eigvalsh(Cd).min() <= 0:
            continue
        t = float(fixes.t_s[e])
        out.append(Measurement(t, PositionFix(Cd, dims=dims, source="fix",
                                              num_sources=int(fixes.num_bs[e])),
                               fixes.pos_m[e, dims], id=len(out)))
        ids.append((e, FIX_ID))
        if known_z is not None and height_std_m is not None and 2 not in dims:
            out.append(_height(t, known_z, height_std_m, len(out)))
            ids.append((e, HEIGHT_ID))
    return out, np.array(ids, dtype=int).reshape(-1, 2)


def radio_anchors(fixes: PositionFixes) -> list[Anchor]:
    """Return the radio-only fixes the receiver vouches for (``fixes.valid``: passed the RAIM
    test with a protection level at the configured integrity risk) as the filter's
    :class:`fusion.Anchor` stream: they tell the filter when its state is wrong (false lock on
    NLOS links, drift: farther from the fix than its HPL) and where to re-initialise. Their
    covariance is the fault-free one, their ``hpl_m`` the horizontal protection level."""
    out = []
    for e in np.flatnonzero(fixes.valid):
        C = np.asarray(fixes.cov_m2[e], float)
        if np.isfinite(C).all() and np.isfinite(fixes.pos_m[e]).all():
            hpl = (float(fixes.hpl_m[e]) if fixes.hpl_m is not None and np.isfinite(fixes.hpl_m[e])
                   else None)
            out.append(Anchor(float(fixes.t_s[e]), np.asarray(fixes.pos_m[e], float), C, hpl))
    return out
