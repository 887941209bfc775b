"""Consistency done right: gate-truncated NIS, batch-means intervals of an autocorrelated mean,
and the full process noise of a VO step (cross-covariances) against finite differences and a
Monte Carlo of the step."""

import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fusion import ProcessNoise, VOIncrements, consistency_summary, predict_vo
from fusion.consistency import (batch_means_interval, integrated_autocorrelation_time,
                                truncated_chi2_interval, truncated_chi2_mean, truncated_chi2_var)
from fusion.state import state_residual

from .test_models import num_jac, random_state


@pytest.mark.parametrize("dof,pg", [(1, 0.99), (2, 0.99), (3, 0.9), (1, 0.5)])
def test_truncated_chi2_moments_and_interval_match_monte_carlo(dof, pg):
    rng = np.random.default_rng(dof)
    g = chi2.ppf(pg, dof)
    x = rng.chisquare(dof, 400_000)
    x = x[x <= g]
    m, v = truncated_chi2_mean(dof, g), truncated_chi2_var(dof, g)
    assert float(m) == pytest.approx(x.mean(), abs=4 * x.std() / np.sqrt(x.size))
    assert float(v) == pytest.approx(x.var(), rel=0.02)
    lo, hi = truncated_chi2_interval(dof, g, 0.95)
    assert np.mean((x >= lo) & (x <= hi)) == pytest.approx(0.95, abs=0.003)
    # no gate: the plain chi-square figures
    assert float(truncated_chi2_mean(dof, np.inf)) == dof
    assert float(truncated_chi2_var(dof, np.inf)) == 2 * dof


def test_consistency_summary_states_the_gate_truncation():
    rng = np.random.default_rng(1)
    d = rng.choice([1, 2], 20_000)
    g = chi2.ppf(0.9, d)
    x = rng.chisquare(d)
    keep = x <= g                              # what a 0.9 gate lets through
    x, d, g = x[keep], d[keep], g[keep]
    plain = consistency_summary(x, d)
    trunc = consistency_summary(x, d, thresholds=g)
    by_p = consistency_summary(x, d, gate_probability=0.9)
    assert trunc["expected"] == pytest.approx(by_p["expected"], rel=1e-12)
    assert trunc["truncated"] and not plain["truncated"]
    # the truncated law explains the accepted values; the plain one calls them too small
    assert trunc["expected"] < plain["expected"] - 0.25
    assert trunc["mean_lo"] <= trunc["expected"] <= trunc["mean_hi"]
    assert not plain["mean_lo"] <= plain["expected"] <= plain["mean_hi"]
    assert trunc["inside_share"] == pytest.approx(0.95, abs=0.01)
    assert plain["inside_share"] > trunc["inside_share"] + 0.015   # no upper tail left
    with pytest.raises(ValueError, match="not both"):
        consistency_summary(x, d, thresholds=g, gate_probability=0.9)


def _ar1_chi2(rng, n, rho, dof):
    """Sum of squares of ``dof`` unit-variance Gaussian AR(1) series: chi-square(dof) marginal
    (mean ``dof``), autocorrelation ``rho^(2k)``."""
    e = rng.normal(size=(dof, n)) * np.sqrt(1 - rho ** 2)
    e[:, 0] = rng.normal(size=dof)
    return (lfilter([1.0], [1.0, -rho], e, axis=1) ** 2).sum(0)


def test_integrated_autocorrelation_time_of_ar1():
    rng = np.random.default_rng(2)
    rho = 0.8
    x = lfilter([1.0], [1.0, -rho], rng.normal(size=50_000))
    assert integrated_autocorrelation_time(x) == pytest.approx((1 + rho) / (1 - rho), rel=0.15)
    assert integrated_autocorrelation_time(rng.normal(size=5000)) == pytest.approx(1.0, abs=0.15)


def test_batch_means_interval_covers_an_autocorrelated_mean_where_iid_undercovers():
    """Monte Carlo: chi-square(3)-like NEES with autocorrelation time ~9.5 samples, 1000
    samples a run. The batch-means 95 % interval covers the true mean 3 at about its rate, the
    iid one about half the time."""
    rng = np.random.default_rng(3)
    reps, cov_bm, cov_iid = 300, 0, 0
    for _ in range(reps):
        x = _ar1_chi2(rng, 1000, 0.9, 3)
        bm = consistency_summary(x, 3)
        iid = consistency_summary(x, 3, interval="iid")
        cov_bm += bm["mean_lo"] <= 3 <= bm["mean_hi"]
        cov_iid += iid["mean_lo"] <= 3 <= iid["mean_hi"]
        assert bm["batches"] * bm["batch_length"] <= 1000 and bm["batch_length"] >= 5 * 8
    assert 0.90 <= cov_bm / reps <= 0.985, cov_bm / reps
    assert cov_iid / reps < 0.7, cov_iid / reps
    # white data: about nominal too, and 20 batches
    cov = 0
    for _ in range(reps):
        b = batch_means_interval(rng.chisquare(2, 600))
        cov += b["lo"] <= 2 <= b["hi"]
        assert b["batches"] == 20
    assert 0.90 <= cov / reps <= 0.985
    # too short for two batches (of at least 5 samples): no interval rather than a wrong one
    assert batch_means_interval(rng.chisquare(2, 8))["lo"] is None
    assert consistency_summary(rng.chisquare(2, 8), 2)["expected_inside"] is None


# --- process noise of a VO step -------------------------------------------------------------

def _step(t, rotvec, C, T=0.1, n=1):
    Tr = np.tile(np.eye(4), (n, 1, 1))
    Tr[:, :3, :3] = Rotation.from_rotvec(np.atleast_2d(rotvec)).as_matrix()
    Tr[:, :3, 3] = np.atleast_2d(t)
    return VOIncrements(np.arange(n + 1) * T, Tr, np.broadcast_to(C, (n, 6, 6)).copy(),
                        np.ones(n, bool))


def _vo_case(seed):
    rng = np.random.default_rng(seed)
    x = random_state(rng, clock=False)
    t = rng.normal(0, 1, 3)
    r = rng.normal(0, 0.05, 3)
    A = rng.normal(0, 0.01, (6, 6))
    C = A @ A.T + np.eye(6) * 1e-5
    return x, t, r, C


QZERO = dict(pos_std_m_per_sqrt_s=0, yaw_std_rad_per_sqrt_s=0, scale_std_per_sqrt_s=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vo_step_noise_is_the_full_g_sigma_gt(seed):
    """Q over (p, yaw, v, yaw_rate) is G Sigma G^T with G the finite-difference Jacobian of the
    whole predicted state with respect to the step's [t, rotvec]: the position-velocity and
    yaw-yaw-rate cross-covariances included."""
    x, t, r, C = _vo_case(seed)
    q = ProcessNoise(**QZERO, decouple_vertical=False)
    inc = _step(t, r, C)
    xn, F, Q = predict_vo(x, inc, 0, 1.0, q)
    G = num_jac(lambda u: predict_vo(x, _step(u[:3], u[3:], np.eye(6)), 0, 1.0, q)[0][:8],
                np.concatenate([t, r]), wrap_rows=(3,))
    np.testing.assert_allclose(Q[:8, :8], G @ C @ G.T, rtol=1e-5, atol=1e-12)
    assert np.abs(Q[0:3, 4:7]).max() > 0 and Q[3, 7] > 0
    # a fraction f: f Sigma on (p, yaw), the whole Sigma on (v, yaw_rate), f Sigma between
    _, _, Qf = predict_vo(x, inc, 0, 0.3, q)
    iy, ir = [0, 1, 2, 3], [4, 5, 6, 7]
    np.testing.assert_allclose(Qf[np.ix_(iy, iy)], 0.3 * Q[np.ix_(iy, iy)], rtol=1e-12)
    np.testing.assert_allclose(Qf[np.ix_(iy, ir)], 0.3 * Q[np.ix_(iy, ir)], rtol=1e-12)
    np.testing.assert_allclose(Qf[np.ix_(ir, ir)], Q[np.ix_(ir, ir)], rtol=1e-12)
    for qq in (Q, Qf):
        assert np.linalg.eigvalsh(qq[:8, :8]).min() > -1e-12 * np.abs(qq).max()
    # the default (decoupled) Q is positive semi-definite too
    _, _, Qd = predict_vo(x, inc, 0, 0.3, ProcessNoise())
    assert np.linalg.eigvalsh(Qd).min() > -1e-12 * np.abs(Qd).max()


def _mc_cov(samples, mean):
    d = state_residual(samples, mean)
    d = d - d.mean(0)
    return d.T @ d / (len(d) - 1)


@pytest.mark.parametrize("frac", [1.0, 0.4])
def test_vo_step_covariance_matches_a_monte_carlo_of_the_step(frac):
    """Sample the prior state and the step's VO error, propagate each sample through the step,
    and compare the sample covariance of the whole state with F P F^T + Q. A fraction f of the
    step is the random-walk split: its own error u_f ~ N(0, f Sigma) moves p and yaw, the whole
    step's error u = u_f + u_rest sets v and yaw_rate."""
    rng = np.random.default_rng(7)
    x0, t, r, C = _vo_case(11)
    C = C * 4.0
    q = ProcessNoise(**QZERO, decouple_vertical=False)
    B = rng.normal(0, 0.02, (9, 9))
    P = B @ B.T + np.diag([1e-3] * 8 + [1e-4])
    xm, F, Q = predict_vo(x0, _step(t, r, C), 0, frac, q)
    want = F @ P @ F.T + Q
    N = 5000
    xs = rng.multivariate_normal(x0, P, N)
    uf = rng.multivariate_normal(np.zeros(6), frac * C, N)
    ur = (rng.multivariate_normal(np.zeros(6), (1 - frac) * C, N) if frac < 1
          else np.zeros((N, 6)))
    u = uf + ur
    u0 = np.concatenate([t, r])
    # the fraction's own step (its error scaled so that frac * (u0 + uf / frac) = frac u0 + uf)
    inc_f = _step(u0[:3] + uf[:, :3] / frac, u0[3:] + uf[:, 3:] / frac, np.eye(6), n=N)
    inc_u = _step(u0[:3] + u[:, :3], u0[3:] + u[:, 3:], np.eye(6), n=N)
    out = np.empty((N, 9))
    for k in range(N):
        a = predict_vo(xs[k], inc_f, k, frac, q)[0]
        b = predict_vo(xs[k], inc_u, k, frac, q)[0]
        out[k] = np.concatenate([a[:4], b[4:8], a[8:]])
    got = _mc_cov(out, xm)
    sd = np.sqrt(np.diag(want))
    z = (got - want) / np.sqrt((np.outer(sd, sd) ** 2 + want ** 2) / N)
    assert np.abs(z).max() < 5.0, np.round(z, 1)
    # the cross-covariances are really there (and the test would see them missing)
    Qno = Q.copy()
    Qno[0:4, 4:8] = Qno[4:8, 0:4] = 0.0
    Qno[[3, 7], [7, 3]] = 0.0
    zno = (got - (F @ P @ F.T + Qno)) / np.sqrt((np.outer(sd, sd) ** 2 + want ** 2) / N)
    assert np.abs(zno).max() > 10.0, np.abs(zno).max()
