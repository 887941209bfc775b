"""NLOS identification from what a receiver observes, and the per-link fault prior of RAIM.

Genie knowledge (the ray tracer's ``los`` label, ``bias_m``, true poses) is never read here.

**Observables** (per (epoch, BS) link, from the detected multipath of the link's own channel
estimate; :func:`multipath_features` for the geometric model, the signal model fills what its
estimator gives):

* ``first_to_strongest_db``: first detected path power over the strongest one [dB] (<= 0); a
  line-of-sight path is never weaker than a reflection of it (longer, lossy), so clearly
  negative values mean the first path is obstructed;
* ``k_factor_db``: Rician K-factor, first path over the sum of the other detected paths [dB];
* ``delay_spread_s``: power-weighted RMS delay spread of the detected paths [s];
* ``angle_spread_rad``: power-weighted angle spread at the BS array, ``sqrt(2 (1 - |R|))`` with
  ``R`` the power-weighted mean of the paths' unit direction vectors (the RMS angle for small
  spreads; the circular spread of 3GPP TR 25.996 Annex A generalised to 3-D) [rad];
* ``link_power_db``: the link's received power, every detected path's post-processing power
  over the thermal noise summed (each path beamformed towards itself; RSRP-like) [dB];
* ``los_snr_ref_db``: the post-processing SNR a free-space line-of-sight path would have at
  1 m along the measured angles (transmit power, noise, processing and array gains and the
  element patterns the receiver knows) [dB], so the **excess loss** of the link over
  free space at the measured range ``d`` is ``L_ex = los_snr_ref_db - 20 log10(d) -
  link_power_db``. The link's total power, not its first path's: the TR 38.901 path-loss
  models describe the total, and a line of sight merged with its ground bounce in one
  resolution cell fades as a two-ray channel does, so a first path alone can sit 20 dB below
  free space on a clear line of sight while the two together do not. The power is referred
  to the thermal noise, not to the fit's residual, which unresolved paths raise.

Path powers are estimated, not known: each detected path's post-processing SNR ``g`` is
observed as ``|sqrt(g) + w|^2`` with ``w ~ CN(0, 1)`` (the ML amplitude estimate of one path in
unit-variance noise), which is the estimation noise the features carry.

**Fault prior** (:func:`fault_probability`): the probability that a link's first path is not
the line of sight (NLOS: a biased range and a wrong angle), by Bayes' rule from

1. the prior ``1 - P_LOS(d_2D)`` of 3GPP TR 38.901 Table 7.4.2-1, UMi street canyon:
   ``P_LOS = 1`` for ``d_2D <= 18 m``, else ``18/d + exp(-d/36) (1 - 18/d)``;
2. the likelihood of the excess loss ``L_ex`` under either condition, with the TR 38.901
   Table 7.4.1-1 UMi street-canyon path-loss models and shadow fading:
   LOS ``L_ex ~ N(PL_LOS - FSPL, 4 dB)``, NLOS ``L_ex ~ N(PL_NLOS - FSPL, 7.82 dB)`` with
   ``PL_LOS = 32.4 + 21 log10 d_3D + 20 log10 f_GHz``,
   ``PL_NLOS = max(PL_LOS, 22.4 + 35.3 log10 d_3D + 21.3 log10 f_GHz - 0.3 (h_UT - 1.5))``,
   ``FSPL = 20 log10(4 pi d_3D f / c)`` (both models are of the total power over all paths,
   the quantity ``link_power_db`` measures; the detected paths miss the ones below the
   threshold, so the rule errs slightly towards NLOS, the safe side).

The posterior is clipped to ``[min_fault_prob, 1 - min_fault_prob]``: the models are not
exact, and a link that looks like line of sight can still be a strong specular reflection
(Güvenç & Chong, "A survey on TOA based wireless localization and NLOS mitigation
techniques", IEEE COMST 11(3), 2009, §IV). No constant here is fitted to a scenario; the
other observables are stored for users and reports but not used by the rule (their 3GPP
distributions describe stochastic channels, not a ray tracer's few specular paths).
"""

from __future__ import annotations

import numpy as np

from .measurements import SPEED_OF_LIGHT, RadioMeasurements

#: TR 38.901 Table 7.4.1-1, UMi street canyon: shadow-fading std of LOS / NLOS [dB].
SF_LOS_DB = 4.0
SF_NLOS_DB = 7.82
#: Default floor (and 1 - ceiling) of the posterior fault probability.
MIN_FAULT_PROB = 0.01


# --------------------------------------------------------------------------- element gains
def element_gain_dbi(pattern: str, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Return an antenna element's power gain [dBi] at local zenith ``theta`` / azimuth ``phi``
    [rad] (boresight +x): ``iso`` 0; ``dipole`` short dipole ``1.76 + 10 log10 sin^2 theta``;
    ``hw_dipole`` half-wave dipole ``2.15 + 10 log10 (cos(pi/2 cos theta)/sin theta)^2``;
    ``tr38901`` TR 38.901 Table 7.3-1 (8 dBi, 65 deg beamwidths, 30 dB limits)."""
    theta = np.asarray(theta, float)
    phi = np.asarray(phi, float)
    s = np.maximum(np.abs(np.sin(theta)), 1e-6)
    with np.errstate(divide="ignore", invalid="ignore"):
        if pattern == "iso":
            g = np.zeros(np.broadcast(theta, phi).shape)
        elif pattern == "dipole":
            g = 1.76 + 20 * np.log10(s) + 0 * phi
        elif pattern == "hw_dipole":
            g = 2.15 + 20 * np.log10(np.maximum(np.abs(np.cos(np.pi / 2 * np.cos(theta))), 1e-6)
                                     / s) + 0 * phi
        elif pattern == "tr38901":
            a_v = -np.minimum(12 * ((np.degrees(theta) - 90) / 65) ** 2, 30)
            a_h = -np.minimum(12 * (np.degrees(np.angle(np.exp(1j * phi))) / 65) ** 2, 30)
            g = 8.0 - np.minimum(-(a_v + a_h), 30)
        else:
            raise ValueError(f"pattern {pattern!r} not known")
    return np.where(np.isfinite(theta) & np.isfinite(phi), g, np.nan)


# --------------------------------------------------------------------------- features
def estimated_powers(snr_lin: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Return estimated path SNRs ``|sqrt(g) + w|^2``, ``w ~ CN(0, 1)``, of true linear SNRs
    ``snr_lin (n,)`` (draws ``(n, 2)`` standard normals from ``rng``)."""
    z = rng.standard_normal((len(snr_lin), 2)) / np.sqrt(2.0)
    return (np.sqrt(snr_lin) + z[:, 0]) ** 2 + z[:, 1] ** 2


def multipath_features(epoch: np.ndarray, bs: np.ndarray, tau_s: np.ndarray,
                       snr_lin: np.ndarray, k_bs: np.ndarray, shape: tuple[int, int],
                       threshold_lin: float) -> dict[str, np.ndarray]:
    """Return the multipath observables of every link from its detected paths.

    ``epoch``, ``bs`` ``(n,)`` int, the detected paths' links, sorted by link then delay (the
    first row of a link is its first path); ``tau_s`` ``(n,)`` delays [s]; ``snr_lin`` ``(n,)``
    the estimated post-processing SNRs (linear); ``k_bs`` ``(n, 3)`` the paths' unit
    directions at the BS; ``shape`` ``(E, B)``; ``threshold_lin`` the detection threshold
    (linear SNR): the K-factor's "rest" is at least that much, since a path just below it
    would go unseen. Returns ``(E, B)`` arrays (NaN without a detected path):
    ``first_to_strongest_db``, ``k_factor_db``, ``delay_spread_s``, ``angle_spread_rad`` and
    ``link_power_db``, the detected paths' powers summed [dB].
    """
    E, B = shape
    lin = epoch.astype(np.int64) * B + bs.astype(np.int64)
    n_links = E * B
    p = np.maximum(np.asarray(snr_lin, float), 1e-12)
    tot = np.bincount(lin, p, n_links)
    pmax = np.zeros(n_links)
    np.maximum.at(pmax, lin, p)
    first = np.ones(len(lin), bool)
    first[1:] = lin[1:] != lin[:-1]
    p1 = np.full(n_links, np.nan)
    p1[lin[first]] = p[first]
    has = tot > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = np.bincount(lin, p * tau_s, n_links) / tot
        t2 = np.bincount(lin, p * tau_s ** 2, n_links) / tot
        ds = np.sqrt(np.maximum(t2 - t1 ** 2, 0.0))
        rv = np.stack([np.bincount(lin, p * k_bs[:, i], n_links) for i in range(3)], -1)
        rlen = np.linalg.norm(rv, axis=-1) / tot
        asp = np.sqrt(np.maximum(2.0 * (1.0 - np.minimum(rlen, 1.0)), 0.0))
        rest = np.maximum(tot - p1, threshold_lin)
        out = dict(first_to_strongest_db=10 * np.log10(p1 / pmax),
                   k_factor_db=10 * np.log10(p1 / rest),
                   delay_spread_s=ds, angle_spread_rad=asp, link_power_db=10 * np.log10(tot))
    return {k: np.where(has, v, np.nan).reshape(E, B) for k, v in out.items()}


# --------------------------------------------------------------------------- the prior
def los_probability_umi(d2d_m: np.ndarray) -> np.ndarray:
    """TR 38.901 Table 7.4.2-1 UMi street canyon LOS probability at 2-D distance [m]."""
    d = np.maximum(np.asarray(d2d_m, float), 1e-3)
    return np.where(d <= 18.0, 1.0, 18.0 / d + np.exp(-d / 36.0) * (1.0 - 18.0 / d))


def umi_excess_loss_means_db(d3d_m: np.ndarray, frequency_hz: float, ue_height_m: float = 1.5
                             ) -> tuple[np.ndarray, np.ndarray]:
    """Return the mean excess loss over free space [dB] of a LOS and of an NLOS link at 3-D
    distance ``d3d_m`` by the TR 38.901 UMi street-canyon path-loss models (see the module
    docstring)."""
    d = np.maximum(np.asarray(d3d_m, float), 1.0)
    fg = frequency_hz / 1e9
    fspl = 20 * np.log10(4 * np.pi * d * frequency_hz / SPEED_OF_LIGHT)
    pl_los = 32.4 + 21 * np.log10(d) + 20 * np.log10(fg)
    pl_nlos = np.maximum(pl_los, 22.4 + 35.3 * np.log10(d) + 21.3 * np.log10(fg)
                         - 0.3 * (ue_height_m - 1.5))
    return pl_los - fspl, pl_nlos - fspl


def excess_loss_db(meas: RadioMeasurements, range_m: np.ndarray) -> np.ndarray:
    """Return ``L_ex (E, B)`` [dB] of every link at ranges ``range_m (E, B)``: of its received
    power ``link_power_db`` where the model gives it, else of its first path's ``snr_db``
    (NaN where the measurement model gives no ``los_snr_ref_db``)."""
    if meas.los_snr_ref_db is None:
        return np.full(meas.valid.shape, np.nan)
    p = meas.link_power_db if meas.link_power_db is not None else meas.snr_db
    with np.errstate(divide="ignore", invalid="ignore"):
        return meas.los_snr_ref_db - 20 * np.log10(np.maximum(range_m, 1.0)) - p


def fault_probability(meas: RadioMeasurements, ue_pos_m: np.ndarray | None = None, *,
                      range_m: np.ndarray | None = None, ue_z_m: float = 1.5,
                      min_fault_prob: float = MIN_FAULT_PROB,
                      use_excess_loss: bool = True) -> np.ndarray:
    """Return the prior fault (NLOS) probability ``(E, B)`` of every link (NaN where invalid).

    ``ue_pos_m (E, 3)``: a position estimate (e.g. an all-link fix; NaN rows allowed) giving
    each link's 2-D and 3-D distance; else ``range_m (E, B)``, measured ranges (synchronised
    ToA), whose horizontal part uses the UE height ``ue_z_m`` [m, world]. Links with neither
    get the prior at 100 m. The path-loss models take the UE 1.5 m above the ground (their
    ``h_UT`` term is 0.3 dB per metre). ``use_excess_loss``: update the 38.901 prior with the excess-loss
    likelihoods (needs ``meas.los_snr_ref_db`` and ``meas.carrier_hz``). See the module
    docstring for the rule and its sources.
    """
    s = np.asarray(meas.bs_pos_m, float)
    E, B = meas.valid.shape
    d3 = np.full((E, B), np.nan)
    d2 = np.full((E, B), np.nan)
    if ue_pos_m is not None:
        dv = np.asarray(ue_pos_m, float)[:, None, :] - s[None]
        d3 = np.linalg.norm(dv, axis=-1)
        d2 = np.linalg.norm(dv[..., :2], axis=-1)
    if range_m is not None:
        r = np.asarray(range_m, float)
        dh = s[None, :, 2] - ue_z_m
        fill = ~np.isfinite(d3) & np.isfinite(r)
        d3 = np.where(fill, r, d3)
        d2 = np.where(fill, np.sqrt(np.maximum(r ** 2 - dh ** 2, 0.0)), d2)
    d2 = np.where(np.isfinite(d2), d2, 100.0)
    d3 = np.where(np.isfinite(d3), d3, np.hypot(d2, s[None, :, 2] - ue_z_m))
    p_los = los_probability_umi(d2)
    logit = np.log(np.maximum(1 - p_los, 1e-300)) - np.log(np.maximum(p_los, 1e-300))
    if use_excess_loss and meas.los_snr_ref_db is not None and meas.carrier_hz:
        lex = excess_loss_db(meas, d3)
        mu_l, mu_n = umi_excess_loss_means_db(d3, meas.carrier_hz)
        llr = (np.log(SF_LOS_DB / SF_NLOS_DB) - 0.5 * ((lex - mu_n) / SF_NLOS_DB) ** 2
               + 0.5 * ((lex - mu_l) / SF_LOS_DB) ** 2)        # log p(L|NLOS) / p(L|LOS)
        logit = logit + np.where(np.isfinite(llr), llr, 0.0)
    with np.errstate(over="ignore"):
        p = 1.0 / (1.0 + np.exp(-logit))
    p = np.clip(p, min_fault_prob, 1.0 - min_fault_prob)
    return np.where(meas.valid, p, np.nan)


def los_snr_ref_db(radio, lb, aoa_theta, aoa_phi, aod_theta, aod_phi) -> np.ndarray:
    """Return ``(E, B)`` the post-processing SNR [dB] a free-space LOS path would have at 1 m
    along the measured angles, for link budget ``lb`` (:class:`~isac_sim.radio.link_budget.
    LinkBudget`) of radio configuration ``radio``: ``P_tx - N0 + 10 log10(N M_ue M_bs) + G_bs(AoA) + G_ue(AoD)
    - 20 log10(4 pi f / c)``, ``G`` the element gains [dBi] of the configured patterns (what
    the receiver knows of its link budget). A UE without an AoD estimate (one antenna) uses
    its pattern's gain at the horizon when it is not isotropic."""
    E, B = aoa_theta.shape
    g_bs = np.stack([element_gain_dbi(bs.array.pattern, aoa_theta[:, b], aoa_phi[:, b])
                     for b, bs in enumerate(radio.base_stations)], axis=1)
    pat = radio.ue_array.pattern
    th = np.where(np.isfinite(aod_theta), aod_theta, np.pi / 2)
    ph = np.where(np.isfinite(aod_phi), aod_phi, 0.0)
    g_ue = element_gain_dbi(pat, th, ph)
    fspl_1m = 20 * np.log10(4 * np.pi * radio.frequency_hz / SPEED_OF_LIGHT)
    proc = 10 * np.log10(lb.num_subcarriers * lb.ue_elements * lb.bs_elements)[None, :]
    return lb.tx_power_dbm - lb.noise_dbm + proc + g_bs + g_ue - fspl_1m
