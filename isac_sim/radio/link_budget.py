"""The link budget every measurement model shares: noise, SNRs, array gains, floors, first paths.

Uplink by reciprocity (identical to the traced downlink). For one traced path of power
``|a|²`` (the ray-traced path gain including the element patterns, ``power_db`` in dB):

* thermal noise ``N0 = k T B F`` [dBm] over the signal bandwidth ``B`` (:func:`noise_power_dbm`);
* per-sample SNR at one element pair ``SNR = P_tx |a|² / N0`` (:meth:`LinkBudget.element_snr_db`);
* post-processing SNR after integrating one OFDM symbol of ``N`` subcarriers and beamforming
  both arrays ``SNR_post = SNR · N · M_bs · M_ue`` (:meth:`LinkBudget.post_snr_db`; the signal
  model's comb grid keeps ``K · boost = N``, :meth:`LinkBudget.path_snr_post`);
* hardware limits as standard-deviation floors added in quadrature (:func:`toa_std_with_floors`,
  :func:`with_angle_floor`);
* the *first detected path* of a link: the earliest traced path whose post-processing SNR clears
  the detection threshold (:func:`first_detected_paths`).

The geometric model (:mod:`isac_sim.radio.geometric`) and the signal model
(:mod:`isac_sim.radio.signal.model`) take every one of these from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .crlb import uv_to_angle_cov

BOLTZMANN = 1.380649e-23
"""Boltzmann constant k [J/K]."""


def noise_power_dbm(bandwidth_hz: float, noise_figure_db: float, temperature_k: float) -> float:
    """Return the thermal noise power ``k·T·B·F`` [dBm] (-174 dBm/Hz at 290 K, plus ``F``)."""
    return 10 * np.log10(BOLTZMANN * temperature_k * bandwidth_hz * 1e3) + noise_figure_db


def toa_std_with_floors(std_s: np.ndarray, *floors_s: float) -> np.ndarray:
    """Return ``sqrt(std² + f1² + f2² + ...)`` [s]: a bound combined in quadrature with floors.

    ``std_s`` any shape [s]; each floor a scalar [s] (hardware, synchronisation limits). The
    squares are summed left to right, so the result is the same float as the written-out sum.
    """
    total = std_s ** 2
    for f in floors_s:
        total = total + f ** 2
    return np.sqrt(total)


def with_angle_floor(cov: np.ndarray, floor_rad: float) -> np.ndarray:
    """Return a copy of angle covariances ``cov (..., 2, 2)`` [rad²] with ``floor_rad²`` added
    to both variances (the array-calibration floor [rad]); the off-diagonal term is kept."""
    out = cov.copy()
    out[..., 0, 0] += floor_rad ** 2
    out[..., 1, 1] += floor_rad ** 2
    return out


def leakage_angle_cov(theta: np.ndarray, phi: np.ndarray, rows: int, cols: int,
                      spacing_wavelengths: float, k_factor_db: np.ndarray, leakage: float
                      ) -> np.ndarray:
    """Return the multipath-leakage term ``(*, 2, 2)`` [rad²] of a first path's reported angle
    covariance: the error that the other paths of its channel leave in its estimate, beyond
    the CRLB, as a function of what the receiver measures.

    A first path is separated from the link's other paths by delay (the LS signature over
    the detected delays) and angle (the plane-wave fit); paths within a resolution cell of
    it or of each other (a ground bounce, a reflection a fraction of a cell later) are not
    modelled exactly, and a share of their signature stays in the first path's. Its angle
    error then scales with the other paths' amplitude relative to the first,
    ``rho = 10^(-K/20)`` (``K`` the measured Rician K-factor, first path over the rest
    [dB]), and with the array's resolution: ``std(u) = leakage * rho / (cols * d)``,
    ``std(v) = leakage * rho / (rows * d)`` in spatial frequency (``1 / (N d)`` is the
    beam's first-null half-width), capped at one such width (the estimate stays in the swept
    beam), mapped to (theta, phi) by :func:`isac_sim.radio.crlb.uv_to_angle_cov`.

    ``leakage`` is an error-budget constant of the receiver, like the GNSS multipath sigma
    models that ARAIM applies: fitted once to the signal chain's errors on the ray-traced
    links of ``scenes/default_signal.yaml`` and checked on the stress suite's
    ``signal_level`` scenario (docs/radio_signal.md, "Multipath error budget of the
    angles"); 0 turns the term off. ``k_factor_db`` NaN (no estimate) or +inf (no other path),
    or NaN angles, give no term. A single row or column (no resolution along that axis) gives
    infinite variances there.
    """
    k = np.asarray(k_factor_db, dtype=float)
    rho = np.where(np.isfinite(k), 10.0 ** (-np.where(np.isfinite(k), k, 0.0) / 20.0), 0.0)
    d = float(spacing_wavelengths)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_u = np.minimum(leakage * rho, 1.0) / (cols * d) if cols > 1 else np.inf
        s_v = np.minimum(leakage * rho, 1.0) / (rows * d) if rows > 1 else np.inf
    var_u = np.broadcast_to(np.asarray(s_u, float) ** 2, rho.shape)
    var_v = np.broadcast_to(np.asarray(s_v, float) ** 2, rho.shape)
    th, ph = np.asarray(theta, float), np.asarray(phi, float)
    fin = np.isfinite(th) & np.isfinite(ph)
    cov = uv_to_angle_cov(np.where(fin, th, np.pi / 2), np.where(fin, ph, 0.0), var_u, var_v)
    return np.where((fin & (leakage * rho > 0))[..., None, None], cov, 0.0)


def link_leakage_covs(radio, aoa_theta: np.ndarray, aoa_phi: np.ndarray,
                      aod_theta: np.ndarray, aod_phi: np.ndarray, k_factor_db: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(E, B, 2, 2)`` the :func:`leakage_angle_cov` terms [rad²] of every link's AoA
    (each base station's array) and AoD (the UE array; zero for a single element) at the
    measured angles and K-factors ``(E, B)``, with ``radio.measurement.signal.
    multipath_leakage`` (all zero when it is 0)."""
    lam = radio.measurement.signal.multipath_leakage
    E, B = np.shape(k_factor_db)
    out_bs, out_ue = np.zeros((E, B, 2, 2)), np.zeros((E, B, 2, 2))
    if lam <= 0:
        return out_bs, out_ue
    for b, bs in enumerate(radio.base_stations):
        a = bs.array
        out_bs[:, b] = leakage_angle_cov(aoa_theta[:, b], aoa_phi[:, b], a.rows, a.cols,
                                         a.spacing_wavelengths, k_factor_db[:, b], lam)
    ua = radio.ue_array
    if ua.num_elements > 1:
        out_ue = leakage_angle_cov(aod_theta, aod_phi, ua.rows, ua.cols,
                                   ua.spacing_wavelengths, k_factor_db, lam)
    return out_bs, out_ue


@dataclass(frozen=True)
class LinkBudget:
    """The link-budget constants of one radio configuration.

    ``tx_power_dbm`` UE transmit power [dBm]; ``noise_dbm`` thermal noise over the band [dBm];
    ``num_subcarriers`` ``N`` of one OFDM symbol; ``ue_elements`` ``M_ue``; ``bs_elements``
    ``(B,)`` ``M_bs`` per base station; ``symbols`` the OFDM symbols whose energy one
    measurement combines (a DL-PRS resource's ``L_PRS``; 1 for one symbol).
    """

    tx_power_dbm: float
    noise_dbm: float
    num_subcarriers: int
    ue_elements: int
    bs_elements: np.ndarray
    symbols: int = 1

    @classmethod
    def from_radio(cls, radio) -> "LinkBudget":
        """Return the budget of a radio configuration (:class:`isac_sim.scenario.RadioConfig`)."""
        return cls(tx_power_dbm=radio.tx_power_dbm,
                   noise_dbm=noise_power_dbm(radio.bandwidth_hz, radio.noise_figure_db,
                                             radio.temperature_k),
                   num_subcarriers=radio.num_subcarriers,
                   ue_elements=radio.ue_array.num_elements,
                   bs_elements=np.array([bs.array.num_elements for bs in radio.base_stations]),
                   # a DL-PRS resource (measurement.signal.prs) combines its symbols' energy
                   symbols=(1 if radio.measurement.signal.prs is None
                            else int(radio.measurement.signal.prs.symbols)))

    def element_snr_db(self, power_db: np.ndarray) -> np.ndarray:
        """Per-sample SNR at one element pair ``P_tx + |a|² - N0`` [dB] of paths of power
        ``power_db`` [dB] (any shape)."""
        return self.tx_power_dbm + power_db - self.noise_dbm

    def post_snr_db(self, element_snr_db: np.ndarray, bs: np.ndarray) -> np.ndarray:
        """Post-processing SNR ``SNR · N · L · M_ue · M_bs`` [dB] of paths with per-element
        SNR ``element_snr_db`` [dB] seen by base stations ``bs`` (int indices, same shape);
        ``L`` = ``symbols``."""
        return element_snr_db + 10 * np.log10(self.num_subcarriers * self.symbols
                                              * self.ue_elements * self.bs_elements[bs])

    def amplitude_scale(self, power_boost: float = 1.0, symbols: int | None = None) -> float:
        """Return ``sqrt(P_tx / N0 · boost · L)``: the factor that turns a path gain ``a`` into
        its per-sample, per-element amplitude in units of the noise std (a pilot comb that
        leaves subcarriers empty concentrates the power on the pilots by ``power_boost``; the
        de-staggered estimate of ``L`` symbols, ``L`` = ``symbols``, default the budget's,
        has their energy per subcarrier; ``symbols=1`` gives one symbol's)."""
        n_sym = self.symbols if symbols is None else symbols
        return np.sqrt(10 ** ((self.tx_power_dbm - self.noise_dbm) / 10) * power_boost * n_sym)

    def path_snr_post(self, gain_sq: np.ndarray, bs: np.ndarray, scale: float,
                      num_pilots: int) -> np.ndarray:
        """Linear post-processing SNR ``|a|² scale² K M_bs M_ue`` of paths of power gain
        ``gain_sq`` (linear) at base stations ``bs`` over ``num_pilots`` ``K`` pilots, for the
        amplitude ``scale`` of :meth:`amplitude_scale` (``K · boost = N`` makes it the
        geometric ``SNR · N · M_bs · M_ue``)."""
        return gain_sq * scale ** 2 * num_pilots * self.bs_elements[bs] * self.ue_elements


@dataclass(frozen=True)
class FirstPaths:
    """The first detected path of every (epoch, base station) link that has one.

    ``rows`` the path-table rows of those paths (one per link, ordered by epoch then base
    station, with any extra columns given to :func:`first_detected_paths`); ``epoch``, ``bs``
    ``(n,)`` int their link indices; ``shape`` ``(E, B)`` of the link grid.
    """

    rows: object          # pandas.DataFrame
    epoch: np.ndarray
    bs: np.ndarray
    shape: tuple[int, int]

    @property
    def valid(self) -> np.ndarray:
        """``(E, B)`` bool: the link has a detected path."""
        return self.grid(True, False, bool)

    def column(self, name: str) -> np.ndarray:
        """The ``(n,)`` values of column ``name`` of the first paths."""
        return self.rows[name].to_numpy()

    def grid(self, values, fill=np.nan, dtype=float) -> np.ndarray:
        """Scatter per-first-path ``values`` ``(n, ...)`` (or a scalar) into an ``(E, B, ...)``
        grid that holds ``fill`` on links without a detected path."""
        trailing = np.shape(values)[1:]
        out = np.full(self.shape + trailing, fill, dtype=dtype)
        out[self.epoch, self.bs] = values
        return out


def first_detected_paths(paths, detected: np.ndarray, shape: tuple[int, int],
                         **columns: np.ndarray) -> FirstPaths:
    """Return the earliest detected path of every link of a path table.

    ``paths`` the table's rows (sorted by epoch, bs, tau_s, as :class:`~isac_sim.radio.trace.
    PathTable` keeps them); ``detected`` ``(rows,)`` bool, the paths that clear the detection
    threshold; ``shape`` ``(E, B)``; ``columns`` extra per-row arrays ``(rows,)`` to carry along
    (e.g. the SNRs the detection used).
    """
    det = paths[detected].assign(**{k: v[detected] for k, v in columns.items()})
    first = det.groupby(["epoch", "bs"], sort=True).head(1)
    return FirstPaths(rows=first, epoch=first["epoch"].to_numpy().astype(int),
                      bs=first["bs"].to_numpy().astype(int), shape=shape)
