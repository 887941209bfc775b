"""The geometric measurement model: ray-traced first paths become noisy ToA / AoA / AoD.

Per epoch and base station the receiver sees the earliest path whose post-processing SNR
clears ``measurement.detection_snr_db``. Its true delay and angles (so an NLOS first path keeps
its reflection bias, as a real receiver's would) get zero-mean Gaussian errors whose standard
deviations are the Cramér-Rao bounds at that path's SNR, bandwidth and arrays
(:mod:`isac_sim.radio.crlb`), combined in quadrature with the configured hardware floors.

Link budget (:mod:`isac_sim.radio.link_budget`): delay estimation sees the post-processing SNR
``SNR · N · M_bs · M_ue`` (the ``snr_db`` reported); angle estimation at the BS uses every BS
element separately (the CRLB sums over them) with the UE's beamforming gain, per element
``SNR · N · M_ue``; at the UE the roles swap.

Multipath observables for NLOS identification (:mod:`isac_sim.radio.nlos`): from every
detected path of a link (not only the first) with estimated powers ``|sqrt(SNR) + w|^2``,
``w ~ CN(0, 1)``: first-to-strongest power, K-factor, delay and angle spreads; and the
free-space LOS reference SNR at 1 m along the measured angles (``los_snr_ref_db``), which
gives the receiver the first path's excess loss at its measured range.

Registered as ``geometric``: ``GeometricModel(radio)(table, rng)``.
"""

from __future__ import annotations

import numpy as np

from ..geometry import rot_z
from .clock import ue_clock_offsets
from .crlb import angle_std_corr, toa_std_s, upa_angle_cov
from .link_budget import LinkBudget, first_detected_paths, link_leakage_covs, \
    toa_std_with_floors, with_angle_floor
from .measurement_model import MeasurementModel, register_measurement_model
from .measurements import SPEED_OF_LIGHT, RadioMeasurements
from .models import unit_vector
from .nlos import estimated_powers, los_snr_ref_db, multipath_features
from .receiver import realistic_first_paths
from .signal.grid import detection_thresholds, pilot_grid
from .trace import PathTable


def _local_angles(k_world: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zenith/azimuth [rad] of world directions ``(..., 3)`` in frames ``R (..., 3, 3)``."""
    d = np.einsum("...ji,...j->...i", R, k_world)
    return np.arctan2(np.hypot(d[..., 0], d[..., 1]), d[..., 2]), np.arctan2(d[..., 1], d[..., 0])


def _rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` [rad] about the local y axis (an array's tilt)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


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


@register_measurement_model("geometric")
class GeometricModel(MeasurementModel):
    """Truth plus Gaussian errors at the Cramér-Rao bounds of each link's first path.

    Configured from a radio configuration (:class:`isac_sim.scenario.RadioConfig`): its link
    budget, arrays and ``measurement`` section (detection SNR, floors, clock offset).
    """

    def __init__(self, radio):
        super().__init__(radio)
        self.budget = LinkBudget.from_radio(radio)
        # the realistic receiver emulates the signal chain on its pilot grid and threshold
        self.grid = pilot_grid(radio)
        self.thresholds = detection_thresholds(radio, self.grid)

    def __call__(self, table: PathTable, rng: np.random.Generator) -> RadioMeasurements:
        """Return noisy first-path measurements for every (epoch, base station) link.

        Draws from ``rng`` in a fixed order: clock offsets ``(E,)`` (when
        ``clock_offset_std_s > 0``), ToA ``(E, B)``, AoA ``(E, B, 2)``, AoD ``(E, B, 2)``,
        then the power-estimation noise of the detected paths ``(n, 2)`` (last, so the
        earlier draws do not depend on it).
        """
        radio, lb = self.radio, self.budget
        m = radio.measurement
        E, B = table.num_epochs, len(table.bs_names)
        df = table.paths
        m_ue, m_bs, n_sc = lb.ue_elements, lb.bs_elements, lb.num_subcarriers

        snr_elem_db = lb.element_snr_db(df["power_db"].to_numpy())
        snr_post_db = lb.post_snr_db(snr_elem_db, df["bs"].to_numpy())
        realistic = m.geometric.receiver == "realistic"
        if realistic:
            fp = self._realistic(table, snr_post_db, rng)
            valid, tau, los = fp["valid"], fp["tau"], fp["los"]
            k_bs, k_ue, snr_db = fp["k_bs"], fp["k_ue"], fp["snr_db"]
            det = fp["detected_rows"]
        else:
            # earliest detected path per link (rows are sorted by epoch, bs, tau)
            det = snr_post_db >= m.detection_snr_db
            first = first_detected_paths(df, det, (E, B), snr_post_db=snr_post_db)
            valid = first.valid
            tau = first.grid(first.column("tau_s"))
            snr_db = first.grid(first.column("snr_post_db"))
            los = first.grid(first.column("los"), False, bool)
            # true angles of the first path (downlink departure = uplink AoA at the BS)
            k_bs = first.grid(unit_vector(first.column("theta_t"), first.column("phi_t")))
            k_ue = first.grid(unit_vector(first.column("theta_r"), first.column("phi_r")))
        th_bs, ph_bs = _local_angles(k_bs, table.bs_rot[None, :, :, :])
        th_ue, ph_ue = _local_angles(k_ue, table.ue_rot[:, None, :, :])

        def bounds(snr_db_):
            """ToA std [s] and AoA / AoD covariances [rad²] at post-processing SNRs [dB]."""
            snr = 10 ** (snr_db_ / 10)
            std = toa_std_with_floors(toa_std_s(snr, radio.bandwidth_hz, num_subcarriers=n_sc),
                                      m.min_std_toa_s)
            cb = np.full((E, B, 2, 2), np.inf)
            for b, bs in enumerate(radio.base_stations):
                a = bs.array
                cb[:, b] = upa_angle_cov(th_bs[:, b], ph_bs[:, b], a.rows, a.cols,
                                         a.spacing_wavelengths, snr[:, b] / m_bs[b])
            ua = radio.ue_array
            cu = upa_angle_cov(th_ue, ph_ue, ua.rows, ua.cols, ua.spacing_wavelengths,
                               snr / m_ue)
            return (std, with_angle_floor(cb, m.min_std_angle_rad),
                    with_angle_floor(cu, m.min_std_angle_rad))

        # Cramér-Rao standard deviations at each link's SNR: the realistic receiver's errors
        # follow its components' true SNR (and delay bound, nuisance paths included), and it
        # reports those of the SNR it measured; the ideal one knows the true SNR
        std_toa, cov_bs, cov_ue = bounds(snr_db)
        if realistic:
            std_draw, cov_bs_draw, cov_ue_draw = bounds(fp["snr_true_db"])
            std_draw = toa_std_with_floors(fp["noise_std_s"], m.min_std_toa_s)
            std_toa = toa_std_with_floors(fp["std_tau_meas_s"], m.min_std_toa_s)
            # a crowded link's AoA comes from its LS spatial signature, whose per-element SNR
            # is lower where another component shares the delay cell: the chain's bound input
            se = fp["snr_elem_bs"]
            for b, bs in enumerate(radio.base_stations):
                c = np.isfinite(se[:, b])
                if not c.any():
                    continue
                a = bs.array
                for cov, snr_db_ in ((cov_bs, snr_db), (cov_bs_draw, fp["snr_true_db"])):
                    snr_e = np.minimum(se[c, b], 10 ** (snr_db_[c, b] / 10) / m_bs[b])
                    cov[c, b] = with_angle_floor(upa_angle_cov(
                        th_bs[c, b], ph_bs[c, b], a.rows, a.cols, a.spacing_wavelengths, snr_e),
                        m.min_std_angle_rad)
        else:
            std_draw, cov_bs_draw, cov_ue_draw = std_toa, cov_bs, cov_ue

        # draws: one stream, fixed order (clock, toa, aoa, aod) so a seed fixes every number
        clock = ue_clock_offsets(table.t_s, m, rng)
        toa = tau + clock[:, None] + rng.standard_normal((E, B)) * np.where(valid, std_draw, 0.0)
        aoa_t, aoa_p = _draw_angles(rng, th_bs, ph_bs, cov_bs_draw)
        aod_t, aod_p = _draw_angles(rng, th_ue, ph_ue, cov_ue_draw)

        dist = np.linalg.norm(table.ue_pos_m[:, None, :] - table.bs_pos_m[None, :, :], axis=-1)

        def mask(x):
            return np.where(valid, x, np.nan)

        # multipath observables of the detected paths (estimated powers), NLOS identification
        rows = df[det]
        p_hat = estimated_powers(10 ** (snr_post_db[det] / 10), rng)
        # persistent impairments (radio.impairments), drawn last so the draws above do not
        # depend on them: each array's orientation error, constant over the run, moves the
        # angles it measures; the reported stds carry it, marked as the persistent part
        sig_o = np.deg2rad(radio.impairments.bs_orientation_std_deg)
        bias_t = bias_p = None
        if sig_o > 0:
            err = rng.normal(0.0, sig_o, (B, 2))                  # (yaw, tilt) per array
            R_true = np.stack([table.bs_rot[b] @ rot_z(err[b, 0]) @ _rot_y(err[b, 1])
                               for b in range(B)])
            th_true, ph_true = _local_angles(k_bs, R_true[None, :, :, :])
            aoa_t = th_true + (aoa_t - th_bs)
            aoa_p = np.angle(np.exp(1j * (ph_true + (aoa_p - ph_bs))))
            cov_bs = cov_bs + np.eye(2) * sig_o ** 2
            bias_t = bias_p = mask(np.full((E, B), sig_o))
        # each base station's timing offset (synchronisation, timing-error group), constant
        # over the run: a range bias the reported ToA std carries as its persistent part
        sig_t = radio.impairments.bs_timing_std_s
        bias_toa = None
        if sig_t > 0:
            toa = toa + rng.normal(0.0, sig_t, B)[None, :]
            std_toa = np.sqrt(std_toa ** 2 + sig_t ** 2)
            bias_toa = mask(np.full((E, B), sig_t))
        if realistic:
            # a planar array reports the front-side mirror of a back-side arrival
            aoa_p = _front_azimuth(aoa_p, radio.base_stations)
            if radio.ue_array.rows * radio.ue_array.cols > 1:
                aod_p = _front_azimuth(aod_p)
        feats = multipath_features(rows["epoch"].to_numpy(), rows["bs"].to_numpy(),
                                   rows["tau_s"].to_numpy(), p_hat,
                                   unit_vector(rows["theta_t"].to_numpy(),
                                               rows["phi_t"].to_numpy()),
                                   (E, B), float(self.thresholds.min()) if realistic
                                   else 10 ** (m.detection_snr_db / 10))
        if realistic:
            # the chain's reported stds carry its multipath error budget at the measured
            # K-factor (link_budget.leakage_angle_cov); the ideal receiver resolves every path
            leak_bs, leak_ue = link_leakage_covs(radio, aoa_t, aoa_p, aod_t, aod_p,
                                                 feats["k_factor_db"])
            cov_bs, cov_ue = cov_bs + leak_bs, cov_ue + leak_ue
        doppler = self._doppler(table, det, snr_post_db, valid, snr_db, rng)
        s_at, s_ap, c_a = angle_std_corr(cov_bs)
        s_dt, s_dp, c_d = angle_std_corr(cov_ue)
        los_ref = los_snr_ref_db(radio, lb, mask(aoa_t), mask(aoa_p), mask(aod_t), mask(aod_p))

        return RadioMeasurements(
            t_s=table.t_s, bs_names=tuple(table.bs_names), bs_pos_m=table.bs_pos_m,
            bs_rot=table.bs_rot, valid=valid, toa_s=mask(toa),
            aoa_theta_rad=mask(aoa_t), aoa_phi_rad=mask(aoa_p),
            aod_theta_rad=mask(aod_t), aod_phi_rad=mask(aod_p),
            std_toa_s=mask(std_toa), std_aoa_theta_rad=mask(s_at), std_aoa_phi_rad=mask(s_ap),
            corr_aoa=mask(c_a), std_aod_theta_rad=mask(s_dt), std_aod_phi_rad=mask(s_dp),
            corr_aod=mask(c_d), snr_db=mask(snr_db), los=los & valid, clock_offset_s=clock,
            bias_m=mask(SPEED_OF_LIGHT * (fp["locked_tau_s"] if realistic else tau) - dist),
            k_factor_db=feats["k_factor_db"],
            first_to_strongest_db=feats["first_to_strongest_db"],
            delay_spread_s=feats["delay_spread_s"], angle_spread_rad=feats["angle_spread_rad"],
            los_snr_ref_db=mask(los_ref), carrier_hz=float(radio.frequency_hz),
            link_power_db=mask(feats["link_power_db"]), bias_std_aoa_theta_rad=bias_t,
            bias_std_aoa_phi_rad=bias_p, bias_std_toa_s=bias_toa,
            aoa_front_side=(tuple(bs.array.num_elements > 1 for bs in radio.base_stations)
                            if realistic else None),
            aod_front_side=(radio.ue_array.num_elements > 1) if realistic else None,
            **doppler)

    def _doppler(self, table: PathTable, det: np.ndarray, snr_post_db: np.ndarray,
                 valid: np.ndarray, snr_db: np.ndarray, rng: np.random.Generator) -> dict:
        """The first detected path's Doppler shift with the UE's carrier offset and noise.

        The UE measures the phase progression of the link's PRS over ``repetitions`` occasions
        ``interval_s`` apart: a tone in white noise, whose frequency CRLB at the per-occasion
        post-processing SNR ``ρ`` is ``σ² = 6 / ((2π T)² · L ρ · (L² − 1))`` (Rife & Boorstyn),
        with the floor ``min_std_hz`` in quadrature. The UE's carrier offset is its clock's
        frequency error (``clock_drift_ppm``) times the carrier, common to all links. Drawn
        after every other draw of the model (one ``(E, B)`` normal), so adding Doppler leaves
        the other measurements' numbers as they were. Empty without the trace's Doppler.
        """
        if "doppler_hz" not in table.paths.columns:
            return {}
        m = self.radio.measurement
        E, B = valid.shape
        first = first_detected_paths(table.paths, det, (E, B))
        nu = first.grid(first.column("doppler_hz"))
        cfg = m.doppler
        L, T = cfg.repetitions, cfg.interval_s
        rho = 10 ** (snr_db / 10)
        var = 6.0 / ((2 * np.pi * T) ** 2 * L * rho * (L * L - 1)) + cfg.min_std_hz ** 2
        std = np.sqrt(var)
        cfo = np.full(E, m.clock_drift_ppm * 1e-6 * self.radio.frequency_hz)
        meas = nu + cfo[:, None] + rng.standard_normal((E, B)) * np.where(valid, std, 0.0)
        return dict(doppler_hz=np.where(valid, meas, np.nan),
                    std_doppler_hz=np.where(valid, std, np.nan), cfo_hz=cfo)

    def _realistic(self, table: PathTable, snr_post_db: np.ndarray,
                   rng: np.random.Generator) -> dict:
        """The realistic receiver's first paths (:mod:`isac_sim.radio.receiver`) as ``(E, B)``
        grids: ``valid``, ``tau`` [s] (its deterministic part), ``k_bs`` / ``k_ue``
        ``(E, B, 3)`` estimated directions in the world frame, ``snr_db`` measured,
        ``snr_true_db``, ``noise_std_s`` (the delay noise still to draw) and ``std_tau_meas_s``
        (the reported bound) [s], ``snr_elem_bs`` (a crowded link's per-element signature SNR, NaN
        elsewhere), ``los`` (scoring: the locked
        path is the LOS and the estimate within half a resolution cell of it),
        ``locked_tau_s`` that path's delay, ``detected_rows``."""
        radio = self.radio
        E, B = table.num_epochs, len(table.bs_names)
        m = radio.measurement
        offset_std = np.hypot(m.clock_offset_std_s, radio.impairments.bs_timing_std_s)
        tau_start = -(5.0 * offset_std + 0.02 * self.grid.unambiguous_delay_s)
        r = realistic_first_paths(table, radio, 10 ** (snr_post_db / 10), self.grid,
                                  self.thresholds, tau_start, rng)
        df = table.paths
        row = r["row"]
        has = row >= 0
        take = np.where(has, row, 0)
        locked = np.where(has, df["tau_s"].to_numpy()[take], np.nan)
        # a false alarm is scored against the earliest traced path of its link
        first_tau = np.full((E, B), np.nan)
        g = df.groupby(["epoch", "bs"], sort=False)["tau_s"].min()
        first_tau[g.index.get_level_values(0), g.index.get_level_values(1)] = g.to_numpy()
        locked = np.where(r["false_alarm"], first_tau, locked)
        los = has & df["los"].to_numpy()[take].astype(bool) & \
            (np.abs(r["tau_s"] - locked) < 0.5 / radio.bandwidth_hz)
        k_bs = np.einsum("bij,ebj->ebi", table.bs_rot, r["k_bs"])
        k_ue = np.einsum("eij,ebj->ebi", table.ue_rot, r["k_ue"])
        with np.errstate(divide="ignore"):
            return dict(valid=r["valid"], tau=r["tau_s"], k_bs=k_bs, k_ue=k_ue,
                        snr_db=10 * np.log10(r["snr_meas"]),
                        snr_true_db=10 * np.log10(np.maximum(r["snr_true"], 1e-30)),
                        noise_std_s=r["noise_std_s"], std_tau_meas_s=r["std_tau_meas_s"],
                        los=los & r["valid"], locked_tau_s=locked,
                        detected_rows=r["detected_rows"], snr_elem_bs=r["snr_elem_bs"])


def _front_azimuth(phi: np.ndarray, base_stations=None) -> np.ndarray:
    """Return azimuths [rad] mirrored to the front side of a planar array (``|phi| <= pi/2``:
    ``phi -> pi - phi``); with ``base_stations``, only the columns of arrays with more than
    one element (a single element measures no angle)."""
    mirrored = np.where(np.abs(phi) > np.pi / 2, np.angle(np.exp(1j * (np.pi - phi))), phi)
    if base_stations is None:
        return mirrored
    planar = np.array([bs.array.rows * bs.array.cols > 1 for bs in base_stations])
    return np.where(planar[None, :], mirrored, phi)
