"""The fusion filter: agreement with a hand-written linear KF, consistency, scale, gating, RTS."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fusion import (Anchor, FilterConfig, FusionEKF, GateConfig, InconsistentRatesError, Measurement,
                    NoOverlapError, NotPositiveDefiniteError, PositionFix, ProcessNoise,
                    StateLayout, ToA, VOIncrements, chi2_bounds, consistency_summary, nees,
                    nlos_rejection_scores, rts_smooth, run_filter)
from fusion.simulate import (default_base_stations, simulate_drive, simulate_radio,
                             simulate_vo)

QUIET = ProcessNoise(pos_std_m_per_sqrt_s=0.0, yaw_std_rad_per_sqrt_s=0.0,
                     scale_std_per_sqrt_s=0.0)
P0 = np.diag([0.5, 0.5, 0.5, 0.02, 1.0, 1.0, 1.0, 0.1, 0.2]) ** 2


def _cv_matrices(dt, sa, sz, sw, n=9):
    """F and Q of the constant-velocity model written out by hand (independent of fusion)."""
    F = np.eye(n)
    Q = np.zeros((n, n))
    for p, v, s in ((0, 4, sa), (1, 5, sa), (2, 6, sz), (3, 7, sw)):
        F[p, v] = dt
        Q[p, p], Q[p, v], Q[v, p], Q[v, v] = s**2 * dt**3 / 3, s**2 * dt**2 / 2, s**2 * dt**2 / 2, s**2 * dt
    return F, Q


def test_filter_equals_handwritten_linear_kalman_filter_and_rts_equals_filterpy():
    rng = np.random.default_rng(0)
    q = ProcessNoise(accel_std_mps2=0.7, vertical_accel_std_mps2=0.2, yaw_accel_std_radps2=0.05,
                     scale_std_per_sqrt_s=0.0)
    t = np.cumsum(rng.uniform(0.05, 0.3, 60))     # irregular epochs
    R = np.array([[0.4, 0.1, 0.0], [0.1, 0.3, 0.05], [0.0, 0.05, 0.2]])
    zs = rng.normal(0, 3, (len(t), 3)) + t[:, None] * np.array([2.0, -1.0, 0.1])
    meas = [Measurement(float(tt), PositionFix(R), z) for tt, z in zip(t, zs)]
    x0 = np.zeros(9)
    x0[3], x0[8] = 0.01, 1.0
    # the innovation monitor off: these measurements are noisier than their R on purpose
    res = run_filter(x0, P0, 0.0, measurements=meas,
                     config=FilterConfig(noise=q, gate=GateConfig(probability=None,
                                                                  recover_after_s=None,
                                                                  nis_window_s=None)))
    # hand-written KF (textbook form, no Joseph)
    x, P = x0.copy(), P0.copy()
    H = np.zeros((3, 9))
    H[:, :3] = np.eye(3)
    t_prev = 0.0
    xs, Ps, Fs, Qs = [x.copy()], [P.copy()], [np.eye(9)], [np.zeros((9, 9))]
    for tt, z in zip(t, zs):
        F, Q = _cv_matrices(tt - t_prev, 0.7, 0.2, 0.05)
        x, P = F @ x, F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (z - H @ x)
        P = (np.eye(9) - K @ H) @ P
        xs.append(x.copy()); Ps.append(P.copy()); Fs.append(F); Qs.append(Q)
        t_prev = tt
    xs, Ps = np.array(xs), np.array(Ps)
    assert len(res.t_s) == len(t) + 1
    np.testing.assert_allclose(res.x, xs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.P, Ps, rtol=0, atol=1e-9)
    # RTS against filterpy's own (linear) smoother on the same history
    kf = KalmanFilter(dim_x=9, dim_z=3)
    xr, Pr, _, _ = kf.rts_smoother(xs[:, :, None], Ps, Fs=Fs, Qs=Qs)
    sm = rts_smooth(res)
    np.testing.assert_allclose(sm.x, xr[:, :, 0], rtol=0, atol=1e-8)
    np.testing.assert_allclose(sm.P, Pr, rtol=0, atol=1e-8)


def _scenario(seed, *, scale=1.0, nlos=0.0, dropout=None, duration=30.0):
    rng = np.random.default_rng(seed)
    truth = simulate_drive(duration)
    t_vo = np.round(np.arange(0.0, duration + 1e-9, 0.1), 3)
    vo = simulate_vo(rng, truth, t_vo, scale_error=scale, dropout=dropout)
    # radio at 4 Hz, offset from the camera clock: VO steps get split at radio epochs
    t_r = np.round(np.arange(0.033, duration, 0.25), 3)
    meas, labels, _ = simulate_radio(rng, truth, t_r, default_base_stations(),
                                     nlos_probability=nlos)
    x0 = truth.state([0.0], scale=1.0)[0]
    x0[:4] += rng.normal(0, np.sqrt(np.diag(P0)[:4]))
    return truth, vo, meas, labels, x0


def test_nees_and_nis_inside_chi2_bounds_on_known_noise():
    runs, idx = 16, [0, 1, 2, 3]
    nees_runs, nis_all, dof_all = [], [], []
    for seed in range(runs):
        truth, vo, meas, _, x0 = _scenario(seed, duration=15.0)
        res = run_filter(x0, P0, 0.0, vo=vo, measurements=meas,
                         config=FilterConfig(noise=QUIET, gate=GateConfig(
                             probability=None, recover_after_s=None)))
        xt = truth.state(res.t_s)
        nees_runs.append(nees(xt, res.x, res.P, idx=idx))
        n, d = res.nis()
        nis_all.append(n)
        dof_all.append(d)
    avg = np.mean(nees_runs, axis=0)                     # over runs, per step
    lo, hi = chi2_bounds(len(idx), runs, 0.95)
    inside = np.mean((avg >= lo) & (avg <= hi))
    assert inside >= 0.9, f"only {inside:.0%} of the steps' mean NEES inside [{lo:.2f}, {hi:.2f}]"
    s = consistency_summary(np.concatenate(nis_all), np.concatenate(dof_all))
    assert s["mean_lo"] <= s["expected"] <= s["mean_hi"], s   # CI of the mean covers dof
    assert 0.93 <= s["inside_share"] <= 0.97, s


def test_scale_state_converges_to_true_vo_scale_error():
    truth, vo, meas, _, x0 = _scenario(5, scale=1.25, duration=30.0)
    res = run_filter(x0, P0, 0.0, vo=vo, measurements=meas, config=FilterConfig(noise=QUIET))
    s, sd = res.x[-1, 8], np.sqrt(res.P[-1, 8, 8])
    assert s == pytest.approx(1 / 1.25, abs=max(4 * sd, 2e-3))
    assert abs(res.x[0, 8] - 0.8) > 0.15      # it started at 1, far from the truth


def _rmse(res, truth):
    e = np.linalg.norm(res.x[:, :3] - truth.state(res.t_s)[:, :3], axis=1)
    return float(np.sqrt(np.mean(e ** 2)))


def test_gating_rejects_injected_nlos_outliers():
    truth, vo, meas, labels, x0 = _scenario(11, nlos=0.15)
    gated = run_filter(x0, P0, 0.0, vo=vo, measurements=meas,
                       config=FilterConfig(noise=QUIET, gate=GateConfig(probability=0.99)))
    open_ = run_filter(x0, P0, 0.0, vo=vo, measurements=meas,
                       config=FilterConfig(noise=QUIET, gate=GateConfig(probability=None)))
    rec = [g for g in gated.gates if g.kind in ("toa", "aoa")]
    assert len(rec) == len(labels)
    sc = nlos_rejection_scores(np.array([not g.accepted for g in rec]), labels)
    assert sc["precision"] >= 0.85 and sc["recall"] >= 0.85, sc
    assert sc["false_rejection_rate"] <= 0.03, sc
    # every decision is logged with its time, source, type, NIS and outcome
    g = rec[0]
    assert g.t_s == meas[0].t_s and g.source == meas[0].model.source and g.kind == "toa"
    assert np.isfinite(g.nis) and g.threshold == pytest.approx(6.6349, abs=1e-3)
    assert _rmse(gated, truth) < 0.5 * _rmse(open_, truth)
    huber = run_filter(x0, P0, 0.0, vo=vo, measurements=meas,
                       config=FilterConfig(noise=QUIET,
                                           gate=GateConfig(probability=None, huber=True)))
    assert _rmse(huber, truth) < _rmse(open_, truth)
    assert min(g.weight for g in huber.gates) < 0.5


def test_rts_lowers_rmse_and_covariance():
    truth, vo, meas, _, x0 = _scenario(21)
    res = run_filter(x0, P0, 0.0, vo=vo, measurements=meas, config=FilterConfig(noise=QUIET))
    sm = rts_smooth(res)
    assert _rmse(sm, truth) < 0.8 * _rmse(res, truth)
    tr = np.trace(res.P[:, :3, :3], axis1=1, axis2=2)
    trs = np.trace(sm.P[:, :3, :3], axis1=1, axis2=2)
    assert np.all(trs <= tr + 1e-12)
    assert trs[-1] == pytest.approx(tr[-1])


def test_vo_dropout_uses_constant_velocity_fallback():
    truth, vo, meas, _, x0 = _scenario(4, dropout=(10.0, 13.0))
    # no radio during the VO outage either: only the CV model carries the state
    meas = [m for m in meas if not 9.0 < m.t_s < 14.0]
    res = run_filter(x0, P0, 0.0, vo=vo, measurements=meas, config=FilterConfig(noise=QUIET))
    inside = (res.t_s > 10.05) & (res.t_s < 13.0)
    assert not res.vo_step[inside].any() and res.vo_step[res.t_s > 15].all()
    e = np.linalg.norm(res.x[:, :3] - truth.state(res.t_s)[:, :3], axis=1)
    assert e[inside].max() < 3.0           # 8 m/s for 3 s with a 0.4 rad/s turn in it
    assert e[res.t_s > 20].max() < 0.5     # recovered once VO and radio return
    nz = nees(truth.state(res.t_s), res.x, res.P, idx=[0, 1])
    assert np.mean(nz[inside]) < 10        # the outage is reflected in P


def test_vo_as_measurement_matches_vo_as_prediction_roughly():
    truth, vo, meas, _, x0 = _scenario(8)
    a = run_filter(x0, P0, 0.0, vo=vo, measurements=meas, config=FilterConfig(noise=QUIET))
    b = run_filter(x0, P0, 0.0, vo=vo, measurements=meas,
                   config=FilterConfig(vo_mode="measure", noise=ProcessNoise(
                       accel_std_mps2=2.0, yaw_accel_std_radps2=0.5)))
    assert _rmse(a, truth) < 0.6 and _rmse(b, truth) < 1.0
    assert any(g.kind == "vo" for g in b.gates)


def test_tdoa_with_white_clock_bias_state():
    rng = np.random.default_rng(2)
    truth = simulate_drive(15.0)
    t_vo = np.round(np.arange(0.0, 15.0 + 1e-9, 0.1), 3)
    vo = simulate_vo(rng, truth, t_vo)
    t_r = np.round(np.arange(0.05, 15.0, 0.2), 3)
    meas, _, clock = simulate_radio(rng, truth, t_r, default_base_stations(), kinds=("tdoa", "aoa"),
                                    clock_std_m=30.0)
    lay = StateLayout(clock=True)
    x0 = np.append(truth.state([0.0])[0], 0.0)
    P = np.zeros((10, 10))
    P[:9, :9] = P0
    P[9, 9] = 100.0 ** 2
    res = run_filter(x0, P, 0.0, vo=vo, measurements=meas,
                     config=FilterConfig(layout=lay, noise=QUIET, clock_model="white",
                                         clock_prior_std_m=100.0))
    i = res.at(t_r)
    np.testing.assert_allclose(res.x[i, 9], clock, atol=1.5)
    assert _rmse(res, truth) < 0.5


def test_bad_inputs_raise_value_errors_with_fixes():
    with pytest.raises(InconsistentRatesError, match="increase.*fix"):
        VOIncrements(np.array([0.0, 0.1, 0.1]), np.tile(np.eye(4), (2, 1, 1)),
                     np.tile(np.eye(6), (2, 1, 1)), np.ones(2, bool))
    with pytest.raises(InconsistentRatesError, match="want"):
        VOIncrements(np.array([0.0, 0.1]), np.tile(np.eye(4), (2, 1, 1)),
                     np.tile(np.eye(6), (2, 1, 1)), np.ones(2, bool))
    C = np.tile(np.eye(6), (1, 1, 1))
    C[0, 0, 0] = -1
    with pytest.raises(NotPositiveDefiniteError, match="VO step 0"):
        VOIncrements(np.array([0.0, 0.1]), np.eye(4)[None], C, np.ones(1, bool))
    with pytest.raises(NotPositiveDefiniteError, match="initial state"):
        run_filter(np.zeros(9), -np.eye(9), 0.0)
    with pytest.raises(NoOverlapError, match="fix"):
        run_filter(np.zeros(9), np.eye(9), 5.0, t_end_s=1.0)
    with pytest.raises(ValueError, match="gate probability"):
        GateConfig(probability=1.5)


def test_lost_filter_reinitialises_from_a_snapshot_fix():
    """Started 30 m off with a confident P, the gate rejects every (correct) radio measurement;
    after recover_after_s the filter re-initialises from a consistent snapshot of >= 2 BS."""
    truth, vo, meas, _, x0 = _scenario(6)
    x0 = x0.copy()
    x0[0] += 30.0
    res = run_filter(x0, P0 * 0.01, 0.0, vo=vo, measurements=meas,
                     config=FilterConfig(noise=QUIET, gate=GateConfig(probability=0.99,
                                                                      recover_after_s=1.0)))
    assert len(res.resets) >= 1 and 1.0 <= res.resets[0] <= 3.0
    e = np.linalg.norm(res.x[:, :3] - truth.state(res.t_s)[:, :3], axis=1)
    assert e[res.t_s < 0.9].min() > 25 and e[res.t_s > res.resets[0] + 1.0].max() < 1.0
    assert any(g.forced for g in res.gates)
    # with recovery (and the innovation monitor, which would notice the short ranges taken
    # beyond the gate) off it stays lost
    stuck = run_filter(x0, P0 * 0.01, 0.0, vo=vo, measurements=meas,
                       config=FilterConfig(noise=QUIET, gate=GateConfig(probability=0.99,
                                                                        recover_after_s=None,
                                                                        nis_window_s=None)))
    es = np.linalg.norm(stuck.x[:, :3] - truth.state(stuck.t_s)[:, :3], axis=1)
    assert es[(stuck.t_s > res.resets[0] + 1.0) & (stuck.t_s < 10.0)].max() > 10.0


def test_one_base_station_never_triggers_recovery():
    truth, vo, meas, _, x0 = _scenario(6)
    x0 = x0.copy()
    x0[0] += 30.0
    one = [m for m in meas if m.model.source == 0]
    res = run_filter(x0, P0 * 0.01, 0.0, vo=vo, measurements=one,
                     config=FilterConfig(noise=QUIET, gate=GateConfig(probability=0.99,
                                                                      recover_after_s=1.0)))
    assert res.resets == [] and not any(g.forced for g in res.gates)


def test_ranges_shorter_than_predicted_are_never_rejected():
    """NLOS only lengthens a path: a range far below the prediction is taken (partially),
    one far above is rejected, and switching the rule off rejects both."""
    x0 = np.zeros(9)
    x0[8] = 1.0
    P = np.eye(9) * 0.01
    m = ToA(np.array([100.0, 0.0, 0.0]), 0.1)
    for one_sided, z, accepted in ((True, 95.0, True), (True, 105.0, False),
                                   (False, 95.0, False)):
        kf = FusionEKF(x0, P, gate=GateConfig(probability=0.99, one_sided_ranges=one_sided))
        rec = kf.update(0.0, m, [z])
        assert rec.accepted == accepted and rec.nis > rec.threshold
        if accepted:
            # moved towards the BS, partially: the weight put its NIS on the gate
            assert 0.0 < kf.x[0] < 5.0 and rec.weight == pytest.approx(rec.threshold / rec.nis)
        else:
            assert kf.x[0] == 0.0


def test_gate_records_carry_their_measurement_id():
    """Each gate record names the measurement it was made on, even when two measurements share
    time, source and kind and the NIS order swaps them: checked against a hand-written EKF."""
    s = np.array([100.0, 0.0, 0.0])
    x0 = np.zeros(9)
    x0[4], x0[8] = 2.0, 1.0
    P = P0 * 4.0
    sd = 0.3
    good, bad = 99.0 + 0.1, 99.0 + 2.5          # true range after 0.5 s at 2 m/s: 99 m
    meas = [Measurement(0.5, ToA(s, sd, source="bs0"), np.array([bad]), id="bad"),
            Measurement(0.5, ToA(s, sd, source="bs0"), np.array([good]), id=("good", 1))]
    res = run_filter(x0, P, 0.0, measurements=meas,
                     config=FilterConfig(gate=GateConfig(probability=None, recover_after_s=None),
                                         order="nis"))
    by_id = {g.measurement_id: g for g in res.gates}
    assert set(by_id) == {"bad", ("good", 1)} and len(res.gates) == 2
    assert res.gates[0].measurement_id == ("good", 1)       # the more consistent one first
    # hand-written EKF update from the stored prior of the step at 0.5 s
    k = int(res.at([0.5])[0])
    x, C = res.x_prior[k].copy(), res.P_prior[k].copy()

    def rng_and_jac(x):
        d = x[:3] - s
        r = float(np.linalg.norm(d))
        H = np.zeros((1, 9))
        H[0, :3] = d / r
        return r, H

    nis = []
    for z in (good, bad):
        r, H = rng_and_jac(x)
        S = float((H @ C @ H.T)[0, 0]) + sd ** 2
        y = z - r
        nis.append(y * y / S)
        K = C @ H.T / S
        x = x + K[:, 0] * y
        C = (np.eye(9) - K @ H) @ C
    assert by_id[("good", 1)].nis == pytest.approx(nis[0], rel=1e-9)
    assert by_id["bad"].nis == pytest.approx(nis[1], rel=1e-9)
    np.testing.assert_allclose(res.x[k], x, rtol=0, atol=1e-9)


def test_measurement_ids_survive_the_timeline():
    truth, vo, meas, _, x0 = _scenario(3, nlos=0.1, duration=10.0)
    tagged = [Measurement(m.t_s, m.model, m.z, id=i) for i, m in enumerate(meas)]
    order = np.random.default_rng(0).permutation(len(tagged))   # any input order
    res = run_filter(x0, P0, 0.0, vo=vo, measurements=[tagged[i] for i in order],
                     config=FilterConfig(noise=QUIET, order="nis"))
    ids = [g.measurement_id for g in res.gates]
    assert sorted(ids) == list(range(len(meas)))               # each exactly once
    for g in res.gates:
        m = meas[g.measurement_id]
        assert abs(g.t_s - m.t_s) < 1e-9 and g.source == m.model.source
        assert g.kind == m.model.kind and g.dof == m.model.dim
    assert [g.t_s for g in res.gates] == sorted(g.t_s for g in res.gates)
    # without ids the records say None
    plain = run_filter(x0, P0, 0.0, vo=vo, measurements=meas[:10],
                       config=FilterConfig(noise=QUIET))
    assert all(g.measurement_id is None for g in plain.gates)


def test_filter_config_rejects_unknown_modes():
    with pytest.raises(ValueError, match="order.*fix"):
        FilterConfig(order="best")
    with pytest.raises(ValueError, match="vo_mode.*fix"):
        FilterConfig(vo_mode="fuse")


def test_false_lock_on_an_nlos_ghost_recovers_at_integrity_checked_anchors():
    """Started on an NLOS ghost 25 m off with a confident P (the state an accepted NLOS link
    leaves), with every link NLOS-looking (prior 0.9) so that no link is believed against the
    state, the filter rejects the truth; RAIM-checked fixes (anchors: the truth plus noise, with
    their protection level) disagree with it by more than their HPL, and after
    recover_after_s it re-initialises there and converges. Without anchors it stays locked."""
    truth, vo, meas, _, x0 = _scenario(6)
    meas = [Measurement(m.t_s, m.model, m.z, m.track, m.id, nlos_prior=0.9) for m in meas]
    ghost = x0.copy()
    ghost[0] += 25.0
    rng = np.random.default_rng(11)
    t_a = np.unique([m.t_s for m in meas])
    p_a = truth.state(t_a)[:, :3] + rng.normal(0.0, 0.1, (len(t_a), 3))
    anchors = [Anchor(float(t), p, np.eye(3) * 0.01, hpl_m=1.0) for t, p in zip(t_a, p_a)]
    cfg = FilterConfig(noise=QUIET, gate=GateConfig(probability=0.99, recover_after_s=1.0))
    res = run_filter(ghost, P0 * 0.01, 0.0, vo=vo, measurements=meas, config=cfg,
                     anchors=anchors)
    e = np.linalg.norm(res.x[:, :2] - truth.state(res.t_s)[:, :2], axis=1)
    assert len(res.resets) == 1 and 1.0 <= res.resets[0] <= 1.5
    assert e[res.t_s < 0.9].min() > 20 and e[res.t_s > res.resets[0] + 1.0].max() < 1.0
    locked = run_filter(ghost, P0 * 0.01, 0.0, vo=vo, measurements=meas, config=cfg,
                        anchors=[])
    el = np.linalg.norm(locked.x[:, :2] - truth.state(locked.t_s)[:, :2], axis=1)
    assert not locked.resets and np.median(el[locked.t_s > 5.0]) > 10.0
