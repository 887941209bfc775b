"""Innovation gating (chi-square / NIS test), Huber weights, and the gate log with its scores."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.stats import chi2


@lru_cache(maxsize=256)
def chi2_quantile(probability: float, dof: int) -> float:
    """Return ``chi2.ppf(probability, dof)``, memoised (scipy's ppf costs ~0.1 ms a call and the
    filter asks for the same few values at every update)."""
    return float(chi2.ppf(probability, dof))


@dataclass(frozen=True)
class GateConfig:
    """How measurements are screened before an update.

    - ``probability``: a measurement whose NIS exceeds the ``probability`` quantile of
      chi-square with its dimension as degrees of freedom is rejected (``None``: never);
    - ``huber``: down-weight accepted measurements whose Mahalanobis distance ``sqrt(NIS)``
      exceeds ``huber_k * sqrt(dof)`` by inflating their noise by ``1 / w``,
      ``w = huber_k sqrt(dof) / sqrt(NIS)`` (one re-weighting step of Huber's M-estimator);
    - ``recover_after_s`` [s]: lost-track recovery. At an epoch with measurements from at
      least ``recover_min_sources`` independent sources (base stations; a position fix counts
      as the stations it was made from) of which some would be rejected, a snapshot fix of
      that epoch alone is computed (position only, chi-square consistent at ``probability``,
      possibly after leaving one source out). When such consistent snapshots disagree with
      the prediction (chi-square(3) test on their difference) for ``recover_after_s``, the
      position is re-initialised from the snapshot and the heading std raised to
      ``recover_yaw_std_rad``. When every radio measurement has been rejected for that long,
      no consistent snapshot exists and ranges *shorter* than predicted were taken beyond
      the gate within that time (no NLOS path is shorter than the line of sight: the state
      is wrong), the covariance is multiplied by ``recover_inflation`` per second until the
      gate reopens; ranges that are only too long (an NLOS-only stretch) leave the
      prediction as it is, for widening it would let the NLOS links in. A filter that lost track (VO
      drift through an NLOS-only stretch) would otherwise reject the truth forever, and one
      base station alone (typically a single NLOS link, always self-consistent) never
      triggers any of this. Records gated after a recovery action carry ``forced=True``.
    """

    probability: float | None = 0.99
    huber: bool = False
    huber_k: float = 1.345
    recover_after_s: float | None = 1.0
    recover_inflation: float = 4.0
    recover_min_sources: int = 2
    recover_yaw_std_rad: float = 0.5
    vo_probability: float | None = 0.999
    """VO steps are gated too (``None``: never): each valid step is tested against the last
    accepted one, chi-square(4) at this probability, with a manoeuvre allowance
    (:mod:`fusion.vogate`). A rejected step (a heading jump, a lost-track step that reports no
    motion) is replaced by the constant-velocity prediction; the decisions are in
    :attr:`~fusion.ekf.FilterResult.vo_gates`."""
    vo_manoeuvre_accel_mps2: float = 2.0
    """Acceleration the VO gate allows for between two steps [m/s^2] (normal driving stays
    below 2; harder braking shows as a few rejected steps, bridged by constant velocity)."""
    vo_manoeuvre_yaw_accel_radps2: float = 1.0
    """Turn-rate change the VO gate allows for [rad/s^2] (turning into a 10 m bend at 5 m/s in
    half a second is ~1)."""
    nlos_range_std_m: float = 20.0
    """The NLOS hypothesis of the link test (:func:`fusion.ekf.link_nlos_posterior`): an NLOS
    path's excess range is half-normal with this scale [m] (one-sided: no path is shorter than
    the line of sight; 3GPP TR 38.901 UMi NLOS delay spreads are tens of nanoseconds,
    ~10-30 m)..."""
    nlos_angle_std_rad: float = 0.3
    """... and its angles are off by this std [rad] (a reflection arrives from the reflector)..."""
    nlos_velocity_std_mps: float = 5.0
    """... and its Doppler by this std, as a radial velocity [m/s] (a path from the reflector
    sees another projection of the UE's velocity: up to twice its speed)."""
    nlos_posterior_max: float = 0.1
    """A link with an NLOS prior is accepted when its posterior NLOS probability given its
    innovation is below this: the Bayes decision when taking an NLOS link (a false lock) costs
    nine times as much as losing a LOS one."""
    nis_window_s: float | None = 2.0
    """Innovation monitoring (``None``: off): the NIS of the radio measurements accepted over
    the last ``nis_window_s`` [s] is summed; a sum beyond the ``nis_window_probability``
    quantile of chi-square with their total dof says the filter is overconfident (a VO whose
    covariance is too small, a scale that drifted), and the covariance of the kinematic states
    is multiplied by the ratio of the sum to its dof (at most ``nis_inflation_max``), the
    window then starting afresh (an adaptive fading factor, Fagin 1964; Kim et al. 2009)."""
    nis_window_probability: float = 0.999
    nis_inflation_max: float = 100.0
    one_sided_ranges: bool = True
    """Never reject a range (ToA) that is *shorter* than predicted: NLOS only lengthens a path
    (its first-path delay is at least the line-of-sight one), so a range far below the
    prediction means the state is wrong, and moving the state towards it cannot overshoot the
    true range by more than the noise, NLOS or not. Such a range is taken with its noise
    inflated to put its NIS on the gate (a partial step, like a Huber weight)."""

    def __post_init__(self):
        if self.probability is not None and not 0.0 < self.probability < 1.0:
            raise ValueError(f"gate probability {self.probability!r} outside (0, 1) "
                             "(fix: give e.g. 0.99, or None to switch gating off)")
        if self.vo_probability is not None and not 0.0 < self.vo_probability < 1.0:
            raise ValueError(f"VO gate probability {self.vo_probability!r} outside (0, 1) "
                             "(fix: give e.g. 0.999, or None to switch VO gating off)")
        if self.huber_k <= 0:
            raise ValueError(f"huber_k {self.huber_k!r} must be positive (fix: e.g. 1.345)")

    def threshold(self, dof: int) -> float:
        """Return the NIS gate for ``dof`` degrees of freedom (inf without gating)."""
        return chi2_quantile(self.probability, int(dof)) if self.probability is not None \
            else np.inf

    def weight(self, nis: float, dof: int) -> float:
        """Return the Huber weight in (0, 1] of a measurement with this NIS (1 without Huber)."""
        if not self.huber:
            return 1.0
        k = self.huber_k * np.sqrt(dof)
        r = np.sqrt(max(nis, 0.0))
        return 1.0 if r <= k else float(k / r)


@dataclass(frozen=True)
class GateRecord:
    """One gate decision: time [s], source, measurement type, NIS, its dof and threshold,
    whether the update was made, the Huber weight it was made with, whether it was gated
    after a recovery action, and the ``id`` of the :class:`~fusion.timeline.Measurement` it
    was made on (None when the caller gave none)."""

    t_s: float
    source: Any
    kind: str
    nis: float
    dof: int
    threshold: float
    accepted: bool
    weight: float
    forced: bool = False
    measurement_id: Any = None

    def as_dict(self) -> dict:
        return asdict(self)


def nlos_rejection_scores(rejected: np.ndarray, nlos: np.ndarray) -> dict[str, float | int | None]:
    """Return precision and recall of NLOS rejection: positives are NLOS links, predictions
    the rejected ones. ``rejected``, ``nlos`` bool ``(M,)`` over the same gated measurements.

    ``precision = TP / (TP + FP)`` (share of rejections that were NLOS), ``recall = TP / (TP + FN)``
    (share of NLOS measurements rejected); ``None`` when undefined. Also the counts, and the
    share of LOS measurements rejected (``false_rejection_rate``).
    """
    r = np.asarray(rejected, dtype=bool)
    y = np.asarray(nlos, dtype=bool)
    tp = int(np.sum(r & y))
    fp = int(np.sum(r & ~y))
    fn = int(np.sum(~r & y))
    tn = int(np.sum(~r & ~y))
    return dict(precision=tp / (tp + fp) if tp + fp else None,
                recall=tp / (tp + fn) if tp + fn else None,
                false_rejection_rate=fp / (fp + tn) if fp + tn else None,
                tp=tp, fp=fp, fn=fn, tn=tn)
