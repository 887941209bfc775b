"""The geometric measurement model: ray-traced first paths become noisy ToA / AoA / AoD.

Per epoch and base station the receiver sees the earliest path whose post-processing SNR
clears ``measurement.detection_snr_db``. Its true delay and angles (so an NLOS first path keeps
its reflection bias, as a real receiver's would) get zero-mean Gaussian errors whose standard
deviations are the Cramér-Rao bounds at that path's SNR, bandwidth and arrays
(:mod:`isac_sim.radio.crlb`), combined in quadrature with the configured hardware floors.

Link budget (uplink by reciprocity; identical to the traced downlink):

* per-sample SNR at one element ``SNR = P_tx · |a|² / (k T B F)``; ``|a|²`` is the ray-traced path
  gain including the element patterns;
* delay estimation integrates one OFDM symbol of ``N`` subcarriers and beamforms both arrays:
  ``SNR_post = SNR · N · M_bs · M_ue`` (this is the ``snr_db`` reported);
* angle estimation at the BS uses every BS element separately (the CRLB sums over them) with the
  UE's beamforming gain: per-element ``SNR · N · M_ue``; at the UE the roles swap.

This module is the replaceable measurement layer: ``measure(paths, radio, rng)`` is the whole
interface, and a signal-level model can stand behind the same call.
"""

from __future__ import annotations

import numpy as np

from .crlb import angle_std_corr, toa_std_s, upa_angle_cov
from .measurements import SPEED_OF_LIGHT, RadioMeasurements
from .models import unit_vector
from .trace import PathTable

BOLTZMANN = 1.380649e-23


def noise_power_dbm(bandwidth_hz: float, noise_figure_db: float, temperature_k: float) -> float:
    """Return the thermal noise power k·T·B·F [dBm]."""
    return 10 * np.log10(BOLTZMANN * temperature_k * bandwidth_hz * 1e3) + noise_figure_db


def _local_angles(k_world: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zenith/azimuth [rad] of world directions ``(..., 3)`` in frames ``R (..., 3, 3)``."""
    d = np.einsum("...ji,...j->...i", R, k_world)
    return np.arctan2(np.hypot(d[..., 0], d[..., 1]), d[..., 2]), np.arctan2(d[..., 1], d[..., 0])


def _draw_angles(rng, theta, phi, cov):
    """Add correlated Gaussian errors with covariances ``cov (..., 2, 2)`` (inf-safe)."""
    finite = np.all(np.isfinite(cov), axis=(-2, -1))
    safe = np.where(finite[..., None, None], cov, np.eye(2))
    L = np.linalg.cholesky(safe + 1e-30 * np.eye(2))
    z = rng.standard_normal(theta.shape + (2,))
    e = np.einsum("...ij,...j->...i", L, z)
    th = np.where(finite, theta + e[..., 0], np.nan)
    ph = np.where(finite, np.angle(np.exp(1j * (phi + e[..., 1]))), np.nan)
    return th, ph


def _with_floor(cov, floor):
    out = cov.copy()
    out[..., 0, 0] += floor ** 2
    out[..., 1, 1] += floor ** 2
    return out


def measure(table: PathTable, radio, rng: np.random.Generator) -> RadioMeasurements:
    """Return noisy first-path measurements for every (epoch, base station) link.

    Dispatches on ``radio.measurement.model``: ``geometric`` (this module) or ``signal``
    (:func:`isac_sim.radio.signal.measure_signal`, same result type).
    """
    m = radio.measurement
    if m.model == "signal":
        from .signal import measure_signal  # noqa: PLC0415

        return measure_signal(table, radio, rng)
    E, B = table.num_epochs, len(table.bs_names)
    df = table.paths
    n0 = noise_power_dbm(radio.bandwidth_hz, radio.noise_figure_db, radio.temperature_k)
    m_ue = radio.ue_array.num_elements
    m_bs = np.array([bs.array.num_elements for bs in radio.base_stations])
    n_sc = radio.num_subcarriers

    snr_elem_db = radio.tx_power_dbm + df["power_db"].to_numpy() - n0
    snr_post_db = snr_elem_db + 10 * np.log10(n_sc * m_ue * m_bs[df["bs"].to_numpy()])
    detected = snr_post_db >= m.detection_snr_db
    # earliest detected path per link (rows are sorted by epoch, bs, tau)
    det = df[detected].assign(snr_post_db=snr_post_db[detected], snr_elem_db=snr_elem_db[detected])
    first = det.groupby(["epoch", "bs"], sort=True).head(1)
    e_idx = first["epoch"].to_numpy()
    b_idx = first["bs"].to_numpy().astype(int)

    def grid(fill=np.nan, dtype=float):
        return np.full((E, B), fill, dtype=dtype)

    valid = grid(False, bool)
    valid[e_idx, b_idx] = True
    tau = grid()
    tau[e_idx, b_idx] = first["tau_s"].to_numpy()
    snr_db = grid()
    snr_db[e_idx, b_idx] = first["snr_post_db"].to_numpy()
    snr_elem = grid()
    snr_elem[e_idx, b_idx] = 10 ** (first["snr_elem_db"].to_numpy() / 10)
    los = grid(False, bool)
    los[e_idx, b_idx] = first["los"].to_numpy()

    # true angles of the first path in the array frames (downlink departure = uplink AoA at BS)
    k_bs = np.full((E, B, 3), np.nan)
    k_bs[e_idx, b_idx] = unit_vector(first["theta_t"].to_numpy(), first["phi_t"].to_numpy())
    k_ue = np.full((E, B, 3), np.nan)
    k_ue[e_idx, b_idx] = unit_vector(first["theta_r"].to_numpy(), first["phi_r"].to_numpy())
    th_bs, ph_bs = _local_angles(k_bs, table.bs_rot[None, :, :, :])
    th_ue, ph_ue = _local_angles(k_ue, table.ue_rot[:, None, :, :])

    # Cramér-Rao standard deviations at each link's SNR
    std_toa = np.sqrt(toa_std_s(10 ** (snr_db / 10), radio.bandwidth_hz,
                                num_subcarriers=n_sc) ** 2 + m.min_std_toa_s ** 2)
    cov_bs = np.full((E, B, 2, 2), np.inf)
    for b, bs in enumerate(radio.base_stations):
        a = bs.array
        cov_bs[:, b] = upa_angle_cov(th_bs[:, b], ph_bs[:, b], a.rows, a.cols,
                                     a.spacing_wavelengths, snr_elem[:, b] * n_sc * m_ue)
    ua = radio.ue_array
    cov_ue = upa_angle_cov(th_ue, ph_ue, ua.rows, ua.cols, ua.spacing_wavelengths,
                           snr_elem * n_sc * m_bs[None, :])
    cov_bs = _with_floor(cov_bs, m.min_std_angle_rad)
    cov_ue = _with_floor(cov_ue, m.min_std_angle_rad)

    # draws: one stream, fixed order (clock, toa, aoa, aod) so a seed fixes every number
    clock = rng.normal(0.0, m.clock_offset_std_s, E) if m.clock_offset_std_s > 0 else np.zeros(E)
    toa = tau + clock[:, None] + rng.standard_normal((E, B)) * np.where(valid, std_toa, 0.0)
    aoa_t, aoa_p = _draw_angles(rng, th_bs, ph_bs, cov_bs)
    aod_t, aod_p = _draw_angles(rng, th_ue, ph_ue, cov_ue)

    s_at, s_ap, c_a = angle_std_corr(cov_bs)
    s_dt, s_dp, c_d = angle_std_corr(cov_ue)
    dist = np.linalg.norm(table.ue_pos_m[:, None, :] - table.bs_pos_m[None, :, :], axis=-1)

    def mask(x):
        return np.where(valid, x, np.nan)

    return RadioMeasurements(
        t_s=table.t_s, bs_names=tuple(table.bs_names), bs_pos_m=table.bs_pos_m,
        bs_rot=table.bs_rot, valid=valid, toa_s=mask(toa),
        aoa_theta_rad=mask(aoa_t), aoa_phi_rad=mask(aoa_p),
        aod_theta_rad=mask(aod_t), aod_phi_rad=mask(aod_p),
        std_toa_s=mask(std_toa), std_aoa_theta_rad=mask(s_at), std_aoa_phi_rad=mask(s_ap),
        corr_aoa=mask(c_a), std_aod_theta_rad=mask(s_dt), std_aod_phi_rad=mask(s_dp),
        corr_aod=mask(c_d), snr_db=mask(snr_db), los=los & valid, clock_offset_s=clock,
        bias_m=mask(SPEED_OF_LIGHT * tau - dist))


def measurements_frame(meas: RadioMeasurements, peb_m: np.ndarray | None = None):
    """Return a pandas table with one row per (epoch, base station)."""
    import pandas as pd  # noqa: PLC0415

    E, B = meas.valid.shape
    ee, bb = np.meshgrid(np.arange(E), np.arange(B), indexing="ij")
    cols = dict(epoch=ee.ravel(), t_s=meas.t_s[ee.ravel()],
                bs=np.array(meas.bs_names, dtype=object)[bb.ravel()])
    for name in ("valid", "los", "toa_s", "std_toa_s", "aoa_theta_rad", "aoa_phi_rad",
                 "std_aoa_theta_rad", "std_aoa_phi_rad", "corr_aoa", "aod_theta_rad",
                 "aod_phi_rad", "std_aod_theta_rad", "std_aod_phi_rad", "corr_aod", "snr_db",
                 "bias_m"):
        cols[name] = getattr(meas, name).ravel()
    for name in ("k_factor_db", "los_hint", "crlb_std_toa_s", "crlb_std_aoa_theta_rad",
                 "crlb_std_aoa_phi_rad", "crlb_corr_aoa"):   # signal model only
        if getattr(meas, name, None) is not None:
            cols[name] = getattr(meas, name).ravel()
    cols["clock_offset_s"] = meas.clock_offset_s[ee.ravel()]
    if peb_m is not None:
        cols["peb_m"] = peb_m[ee.ravel()]
    return pd.DataFrame(cols)
