"""Radio measurements and position fixes: the inert results that flow between radio stages.

Angles follow Sionna: zenith ``theta`` from local +z, azimuth ``phi`` from local +x, in the frame
of the array that measures them. A base-station array's local frame is given by ``bs_rot``:
its columns are the array's local x (boresight), y, z axes in world coordinates, so a world
direction ``d`` is ``bs_rot[b].T @ d`` in the array frame.

Link convention (uplink, by reciprocity from the downlink trace):
``aoa_*`` is the angle at the **base-station array** (arrival of the UE's uplink pilot),
``aod_*`` the angle at the **UE array** in the UE body frame (its departure).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

SPEED_OF_LIGHT = 299_792_458.0


@dataclass(frozen=True)
class RadioMeasurements:
    """Per (epoch, base station) observations. Shapes ``(E,)``, ``(E, B)``, ``(B, ...)``.

    Missing measurements (no path, or below the detection SNR) have ``valid=False`` and NaN in
    every observation column; they are never zeros.
    """

    t_s: np.ndarray                 # (E,) epoch times [s]
    bs_names: tuple[str, ...]       # (B,)
    bs_pos_m: np.ndarray            # (B, 3) array centres, world [m]
    bs_rot: np.ndarray              # (B, 3, 3) R_world_array
    valid: np.ndarray               # (E, B) bool
    toa_s: np.ndarray               # (E, B) measured time of arrival incl. clock offset [s]
    aoa_theta_rad: np.ndarray       # (E, B) zenith at the BS array, local frame [rad]
    aoa_phi_rad: np.ndarray         # (E, B) azimuth at the BS array, local frame [rad]
    aod_theta_rad: np.ndarray       # (E, B) zenith at the UE array, body frame [rad]
    aod_phi_rad: np.ndarray         # (E, B) azimuth at the UE array, body frame [rad]
    std_toa_s: np.ndarray           # (E, B) [s]
    std_aoa_theta_rad: np.ndarray   # (E, B) [rad]
    std_aoa_phi_rad: np.ndarray     # (E, B) [rad]
    corr_aoa: np.ndarray            # (E, B) correlation coefficient of the (theta, phi) errors
    std_aod_theta_rad: np.ndarray   # (E, B) [rad]
    std_aod_phi_rad: np.ndarray     # (E, B) [rad]
    corr_aod: np.ndarray            # (E, B)
    snr_db: np.ndarray              # (E, B) post-processing SNR of the first path [dB]
    # ---- truth from the ray tracer, for scoring only (never used by estimators)
    los: np.ndarray                 # (E, B) bool: first path is the line of sight
    clock_offset_s: np.ndarray      # (E,) UE clock offset added to every ToA [s]
    bias_m: np.ndarray              # (E, B) c * (true first-path delay) - geometric distance [m]
    # ---- optional: filled by the signal-level model (``model: signal``), None otherwise
    k_factor_db: np.ndarray | None = None      # (E, B) estimated first-path / rest power [dB]
    los_hint: np.ndarray | None = None         # (E, B) bool, receiver's LOS guess (K >= 0 dB)
    crlb_std_toa_s: np.ndarray | None = None   # (E, B) CRLB at the true first path's SNR [s]
    crlb_std_aoa_theta_rad: np.ndarray | None = None  # (E, B) [rad], same path
    crlb_std_aoa_phi_rad: np.ndarray | None = None    # (E, B) [rad]
    crlb_corr_aoa: np.ndarray | None = None           # (E, B)
    notes: tuple[str, ...] = ()                # warnings of the measurement model, for reports
    # ---- optional: what the receiver observes of each link's multipath (NLOS identification,
    # isac_sim.radio.nlos); None where the measurement model does not provide them
    first_to_strongest_db: np.ndarray | None = None  # (E, B) first / strongest path power [dB]
    delay_spread_s: np.ndarray | None = None         # (E, B) RMS delay spread of detected paths [s]
    angle_spread_rad: np.ndarray | None = None       # (E, B) angle spread at the BS [rad]
    los_snr_ref_db: np.ndarray | None = None         # (E, B) free-space LOS SNR at 1 m [dB]
    # (E, B) the link's received power: every detected path's post-processing power over the
    # thermal noise, summed (each path beamformed towards itself; an RSRP-like figure) [dB]
    link_power_db: np.ndarray | None = None
    # (E, B) the part of the AoA stds [rad] that is a bias constant over the run (an array's
    # calibration error: the same draw at every epoch), which a filter must not average away
    bias_std_aoa_theta_rad: np.ndarray | None = None
    bias_std_aoa_phi_rad: np.ndarray | None = None
    # (E, B) the part of the ToA std [s] that is a per-base-station offset constant over the run
    # (synchronisation, timing-error group), inside std_toa_s
    bias_std_toa_s: np.ndarray | None = None
    carrier_hz: float | None = None                  # carrier frequency [Hz]
    # (E, B) the first path's Doppler shift at the UE [Hz], with the UE's carrier offset, and its
    # std [Hz] (the geometric model; None where the model measures no Doppler)
    doppler_hz: np.ndarray | None = None
    std_doppler_hz: np.ndarray | None = None
    cfo_hz: np.ndarray | None = None                 # (E,) the UE's true carrier offset [Hz]
    # (B,) per base station: its azimuths are a planar array's front-side mirror of back-side
    # arrivals (phi -> pi - phi where |phi| > pi/2), as a real panel reports them; positioning
    # and fusion then mirror their predictions the same way. None: true angles (ideal).
    aoa_front_side: tuple[bool, ...] | None = None
    # the same for the UE array's AoDs (one UE array); None: true angles
    aod_front_side: bool | None = None

    @property
    def num_epochs(self) -> int:
        return self.t_s.shape[0]

    @property
    def num_bs(self) -> int:
        return len(self.bs_names)

    def subset_epochs(self, idx) -> "RadioMeasurements":
        """Return the measurements at epochs ``idx`` (index array or boolean mask)."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("bs_names", "bs_pos_m", "bs_rot", "notes", "carrier_hz",
                          "aoa_front_side", "aod_front_side") or v is None:
                kw[f.name] = v
            else:
                kw[f.name] = v[idx]
        return RadioMeasurements(**kw)


@dataclass(frozen=True)
class PositionFixes:
    """Radio-only position estimates per epoch (:func:`isac_sim.radio.locate.locate`).

    ``valid`` marks the fixes the receiver vouches for: with integrity monitoring (fault priors
    given) a consistent solution whose unmonitorable fault modes stay within the integrity
    risk and whose solution-separation tests pass, with its protection levels; without it
    every solution. ``solved`` marks every epoch with a least-squares solution (also single-
    link ToA+AoA fixes and fixes without integrity): ``pos_m`` / ``cov_m2`` hold it there
    (NaN elsewhere), with the fault-free covariance, for a consumer (e.g. loose fusion) that
    decides itself; the integrity fields say how far to trust it.
    """

    t_s: np.ndarray        # (E,)
    pos_m: np.ndarray      # (E, 3) estimated position [m]; z is the known height when not solved
    cov_m2: np.ndarray     # (E, 3, 3) covariance [m^2]; zero row/col for a known z
    valid: np.ndarray      # (E,) bool
    num_bs: np.ndarray     # (E,) int, base stations used after outlier rejection
    rejected: np.ndarray   # (E, B) bool, links rejected as outliers (NLOS suspects)
    clock_bias_s: np.ndarray  # (E,) estimated clock bias (NaN when not estimated) [s]
    chi2: np.ndarray       # (E,) weighted residual sum of squares at the solution
    dof: np.ndarray        # (E,) int, measurements minus unknowns
    # ---- integrity (RAIM / ARAIM-like, isac_sim.radio.integrity); None from older producers
    solved: np.ndarray | None = None       # (E,) bool, a solution exists (pos_m finite)
    hpl_m: np.ndarray | None = None        # (E,) horizontal protection level [m], NaN if none
    vpl_m: np.ndarray | None = None        # (E,) vertical protection level [m]; NaN: z known
    fault_prob: np.ndarray | None = None   # (E, B) prior fault (NLOS) probability of each link
    p_unmonitored: np.ndarray | None = None  # (E,) prior of the fault modes not monitorable
    alarm: np.ndarray | None = None        # (E,) bool, a consistency test failed (no exclusion
                                           # left that passes): the solution is not vouched for
