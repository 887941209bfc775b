"""CRLBs against finite-difference Fisher information of the signal models, and the PEB
against an independent finite-difference assembly and the explicit TDoA form."""

from __future__ import annotations

import numpy as np
import pytest

from isac_sim.geometry import sionna_rotation
from isac_sim.radio import crlb
from isac_sim.radio.measurements import SPEED_OF_LIGHT as C


# --------------------------------------------------------------------------- signal-model FIM
def _fd_fim(mu, xi, steps, sigma2):
    """FIM_ij = (2 / sigma^2) Re(d mu^H / d xi_i  d mu / d xi_j), derivatives by central FD."""
    D = []
    for i, h in enumerate(steps):
        e = np.zeros(len(xi))
        e[i] = h
        D.append((mu(xi + e) - mu(xi - e)) / (2 * h))
    D = np.stack(D, axis=-1)
    return (2.0 / sigma2) * np.real(D.conj().T @ D)


def _schur(F, q):
    """Information of the first ``q`` parameters with the rest as nuisance."""
    A, Bm, Cm = F[:q, :q], F[:q, q:], F[q:, q:]
    return A - Bm @ np.linalg.solve(Cm, Bm.T)


@pytest.mark.parametrize("N, B, offset_hz", [(16, 100e6, 0.0), (64, 400e6, 0.0),
                                             (1024, 400e6, 0.0), (8, 50e6, 2.0e9),
                                             (33, 1e9, 0.0)])
def test_delay_crlb_matches_fd_fisher(N, B, offset_hz):
    # OFDM grid: N subcarriers spaced B/N; a carrier offset only adds a known-mean phase
    # that the unknown complex gain absorbs.
    f = offset_hz + (np.arange(N) - (N - 1) / 2) * B / N
    alpha = 0.7 * np.exp(0.3j)
    sigma2 = 0.05
    tau = 123.4e-9

    def mu(xi):
        return (xi[1] + 1j * xi[2]) * np.exp(-2j * np.pi * f * xi[0])

    xi = np.array([tau, alpha.real, alpha.imag])
    F = _fd_fim(mu, xi, [1e-4 / B, 1e-6, 1e-6], sigma2)
    std_fd = 1.0 / np.sqrt(_schur(F, 1)[0, 0])
    snr_post = N * abs(alpha) ** 2 / sigma2
    std = crlb.toa_std_s(snr_post, B, num_subcarriers=N)
    assert std == pytest.approx(std_fd, rel=1e-2)
    # and the closed form itself: 1 / (2 pi beta sqrt(2 SNR))
    beta = B / N * np.sqrt((N * N - 1) / 12)
    assert std == pytest.approx(1 / (2 * np.pi * beta * np.sqrt(2 * snr_post)), rel=1e-12)


def test_rms_bandwidth_is_the_std_of_the_subcarrier_grid():
    for N in (1, 2, 7, 64, 4096):
        B = 400e6
        f = np.arange(N) * B / N
        assert crlb.rms_bandwidth_hz(B, num_subcarriers=N) == pytest.approx(np.std(f), abs=1e-6)
    # continuous flat spectrum: B / sqrt(12); the discrete form tends to it
    assert crlb.rms_bandwidth_hz(400e6) == pytest.approx(400e6 / np.sqrt(12))
    assert crlb.rms_bandwidth_hz(400e6, num_subcarriers=4096) == pytest.approx(
        crlb.rms_bandwidth_hz(400e6), rel=1e-6)


@pytest.mark.filterwarnings("error")
def test_toa_std_edge_cases_and_vectorisation():
    snr = np.array([[0.0, 1.0, 100.0]])
    B = np.array([[100e6], [400e6]])
    std = crlb.toa_std_s(snr, B)
    assert std.shape == (2, 3)
    assert np.all(np.isinf(std[:, 0])) and np.all(np.isfinite(std[:, 1:]))
    assert std[0, 2] == pytest.approx(std[0, 1] / 10) and std[1, 1] == pytest.approx(std[0, 1] / 4)
    assert np.isinf(crlb.toa_std_s(10.0, 1e8, num_subcarriers=1))
    with pytest.raises(ValueError, match="spectrum"):
        crlb.toa_std_s(1.0, 1e8, spectrum="gaussian")


def _upa_positions(rows, cols, d):
    """Sionna PlanarArray element positions in the local y-z plane [wavelengths], (M, 2)."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    y = d * (j - (cols - 1) / 2)
    z = -d * (i - (rows - 1) / 2)
    return np.stack([y.ravel(), z.ravel()], -1)


def _angle_fim_fd(theta, phi, rows, cols, d, snr):
    P = _upa_positions(rows, cols, d)
    sigma2 = 1.0 / snr           # |alpha| = 1
    alpha = np.exp(0.9j)

    def mu(xi):
        th, ph = xi[0], xi[1]
        u, v = np.sin(th) * np.sin(ph), np.cos(th)
        return (xi[2] + 1j * xi[3]) * np.exp(2j * np.pi * (P[:, 0] * u + P[:, 1] * v))

    xi = np.array([theta, phi, alpha.real, alpha.imag])
    F = _fd_fim(mu, xi, [1e-6, 1e-6, 1e-6, 1e-6], sigma2)
    return _schur(F, 2)


@pytest.mark.parametrize("rows, cols, d, theta, phi, snr", [
    (8, 8, 0.5, 1.9, 0.3, 10.0),
    (8, 8, 0.5, 1.2, -0.9, 0.5),
    (4, 16, 0.5, 1.75, 0.6, 3.0),
    (16, 4, 0.7, 2.2, -0.2, 3.0),
    (32, 32, 0.5, 1.6, 1.1, 1.0),
    (32, 32, 0.5, 0.7, 2.5, 100.0),
    (2, 3, 0.5, 2.5, -2.0, 20.0),
])
def test_upa_angle_cov_matches_fd_fisher(rows, cols, d, theta, phi, snr):
    cov_fd = np.linalg.inv(_angle_fim_fd(theta, phi, rows, cols, d, snr))
    cov = crlb.upa_angle_cov(theta, phi, rows, cols, d, snr)
    assert cov.shape == (2, 2)
    scale = np.sqrt(np.outer(np.diag(cov_fd), np.diag(cov_fd)))
    np.testing.assert_allclose(cov / scale, cov_fd / scale, atol=1e-2)
    np.testing.assert_allclose(np.diag(cov), np.diag(cov_fd), rtol=1e-2)


@pytest.mark.filterwarnings("error")
def test_upa_angle_cov_singular_geometries_are_inf_not_errors():
    # one column (a vertical ULA) cannot measure u: phi is lost, theta keeps its marginal
    th, ph = 1.8, 0.4
    cov = crlb.upa_angle_cov(th, ph, 16, 1, 0.5, 5.0)
    F = _angle_fim_fd(th, ph, 16, 1, 0.5, 5.0)
    assert np.isinf(cov[1, 1]) and cov[0, 1] == 0.0 and cov[1, 0] == 0.0
    assert cov[0, 0] == pytest.approx(1.0 / F[0, 0], rel=1e-2)
    # one row at phi = 0: theta does not change the phase to first order, phi decouples
    cov = crlb.upa_angle_cov(th, 0.0, 1, 16, 0.5, 5.0)
    F = _angle_fim_fd(th, 0.0, 1, 16, 0.5, 5.0)
    assert np.isinf(cov[0, 0]) and cov[0, 1] == 0.0
    assert cov[1, 1] == pytest.approx(1.0 / F[1, 1], rel=1e-2)
    # one row, general direction: only a cone angle is known, both marginals are unbounded
    cov = crlb.upa_angle_cov(th, ph, 1, 16, 0.5, 5.0)
    assert np.isinf(cov[0, 0]) and np.isinf(cov[1, 1]) and cov[0, 1] == 0.0
    # poles, endfire, zero SNR, a single element: all inf, no NaN
    cov = crlb.upa_angle_cov(np.array([0.0, 1.5, 1.5, 1.5]), np.array([0.3, np.pi / 2, 0.3, 0.3]),
                             8, 8, 0.5, np.array([5.0, 5.0, 0.0, 5.0]))
    assert cov.shape == (4, 2, 2) and not np.any(np.isnan(cov))
    assert np.isinf(cov[0, 0, 0]) and np.isinf(cov[0, 1, 1])      # pole
    # endfire in y: phi unresolvable (cos(pi/2) is 6e-17, not 0, hence huge rather than inf)
    assert np.isfinite(cov[1, 0, 0]) and cov[1, 1, 1] > 1e20
    assert np.all(np.isinf(cov[2].diagonal()))                     # no SNR
    assert np.all(np.isinf(crlb.upa_angle_cov(1.5, 0.3, 1, 1, 0.5, 5.0).diagonal()))


@pytest.mark.parametrize("theta, phi", [(1.2, 0.4), (1.9, -0.7), (np.pi / 2, 0.0)])
def test_uv_to_angle_cov_matches_monte_carlo_of_the_exact_map(theta, phi):
    """Small spatial-frequency errors pushed through the exact inverse map
    (theta = arccos v, phi = arcsin(u / sin theta)) give the first-order covariance."""
    rng = np.random.default_rng(3)
    su, sv, n = 1e-4, 2e-4, 200_000
    u = np.sin(theta) * np.sin(phi) + su * rng.standard_normal(n)
    v = np.cos(theta) + sv * rng.standard_normal(n)
    th = np.arccos(v)
    ph = np.arcsin(u / np.sin(th))
    emp = np.cov(np.stack([th - theta, ph - phi]))
    cov = crlb.uv_to_angle_cov(theta, phi, su ** 2, sv ** 2)
    np.testing.assert_allclose(cov, emp, rtol=0.02, atol=5e-3 * np.max(np.abs(emp)))


def test_upa_angle_cov_broadcasts():
    th = np.linspace(1.2, 2.0, 5)[:, None]
    ph = np.linspace(-1, 1, 3)[None, :]
    cov = crlb.upa_angle_cov(th, ph, 8, 8, 0.5, 10.0)
    assert cov.shape == (5, 3, 2, 2)
    np.testing.assert_allclose(cov[2, 1], crlb.upa_angle_cov(th[2, 0], ph[0, 1], 8, 8, 0.5, 10.0))


@pytest.mark.filterwarnings("error")
def test_angle_information_and_std_corr_round_trip():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(20, 2, 2))
    cov = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(2)
    np.testing.assert_allclose(crlb.angle_information(cov), np.linalg.inv(cov), rtol=1e-10)
    s_t, s_p, rho = crlb.angle_std_corr(cov)
    np.testing.assert_allclose(crlb.angle_cov(s_t, s_p, rho), cov, rtol=1e-12)
    # infinite variances: zero information on that angle, the other's marginal precision
    info = crlb.angle_information(crlb.angle_cov(np.array([0.01, np.inf, np.inf, np.nan]),
                                                 np.array([np.inf, 0.02, np.inf, 0.1]),
                                                 np.array([0.5, 0.5, 0.0, 0.0])))
    np.testing.assert_allclose(info[0], [[1e4, 0], [0, 0]])
    np.testing.assert_allclose(info[1], [[0, 0], [0, 2500]])
    assert np.all(info[2] == 0) and np.all(info[3] == 0)


# --------------------------------------------------------------------------- position bound
def _geometry(rng, nbs, n_ue):
    bs = np.column_stack([rng.uniform(-150, 150, (nbs, 2)), rng.uniform(10, 35, nbs)])
    rot = np.stack([sionna_rotation(rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2), 0)
                    for _ in range(nbs)])
    ue = np.column_stack([rng.uniform(-100, 100, (n_ue, 2)), np.full(n_ue, 1.5)])
    return bs, rot, ue


def _stacked_h(p, b_m, bs, rot, use):
    """Measurement vector for one epoch, own code: ranges then (theta, phi) per BS."""
    out = []
    for s, R in zip(bs, rot):
        d = p - s
        if "toa" in use:
            out.append(np.linalg.norm(d) + b_m)
        if "aoa" in use:
            dl = R.T @ d
            out += [np.arccos(dl[2] / np.linalg.norm(dl)), np.arctan2(dl[1], dl[0])]
    return np.array(out)


@pytest.mark.parametrize("use, solve_height, bias", [
    (("toa", "aoa"), False, False), (("toa", "aoa"), True, False), (("toa",), True, False),
    (("aoa",), False, False), (("toa",), False, True), (("toa", "aoa"), True, True)])
def test_fisher_position_matches_fd_assembly(use, solve_height, bias):
    rng = np.random.default_rng(2)
    bs, rot, ue = _geometry(rng, 4, 3)
    E, B = 3, 4
    std_toa = rng.uniform(0.3e-9, 2e-9, (E, B))
    s_t, s_p, rho = rng.uniform(0.005, 0.02, (E, B)), rng.uniform(0.005, 0.02, (E, B)), \
        rng.uniform(-0.5, 0.5, (E, B))
    cov = crlb.angle_cov(s_t, s_p, rho)
    valid = np.ones((E, B), bool)
    J = crlb.fisher_position(ue, bs, rot, std_toa, cov, valid, use=use,
                             solve_height=solve_height, clock_bias=bias)
    dims = [0, 1, 2] if solve_height else [0, 1]
    for e in range(E):
        x0 = np.concatenate([ue[e, dims], [0.0] if bias else []])

        def h(x):
            p = ue[e].copy()
            p[dims] = x[:len(dims)]
            return _stacked_h(p, x[-1] if bias else 0.0, bs, rot, use)

        H = np.stack([(h(x0 + 1e-4 * np.eye(len(x0))[i]) - h(x0 - 1e-4 * np.eye(len(x0))[i]))
                      / 2e-4 for i in range(len(x0))], -1)
        blocks = []
        for b in range(B):
            if "toa" in use:
                blocks.append(np.array([[(C * std_toa[e, b]) ** 2]]))
            if "aoa" in use:
                blocks.append(cov[e, b])
        Sigma = np.zeros((H.shape[0], H.shape[0]))
        i = 0
        for blk in blocks:
            n = blk.shape[0]
            Sigma[i:i + n, i:i + n] = blk
            i += n
        J_fd = H.T @ np.linalg.solve(Sigma, H)
        np.testing.assert_allclose(J[e], J_fd, rtol=1e-6, atol=1e-9 * np.abs(J_fd).max())


@pytest.mark.parametrize("with_aoa", [False, True])
def test_peb_with_clock_bias_equals_explicit_tdoa(with_aoa):
    # TDoA: differences against BS 0, noise covariance D Sigma D^T; the Schur complement of
    # the bias in the ToA information must give the same position bound.
    rng = np.random.default_rng(3)
    bs, rot, ue = _geometry(rng, 5, 4)
    E, B = ue.shape[0], 5
    std_toa = rng.uniform(0.3e-9, 2e-9, (E, B))
    cov = crlb.angle_cov(np.full((E, B), 0.01), np.full((E, B), 0.015), np.zeros((E, B)))
    valid = np.ones((E, B), bool)
    use = ("tdoa", "aoa") if with_aoa else ("tdoa",)
    peb = crlb.peb_m(ue, bs, rot, std_toa, cov, valid, use=use, solve_height=True)
    peb2 = crlb.peb_m(ue, bs, rot, std_toa, cov, valid,
                      use=tuple("toa" if u == "tdoa" else u for u in use), solve_height=True,
                      clock_bias=True)
    np.testing.assert_allclose(peb, peb2, rtol=1e-14)
    for e in range(E):
        u = (ue[e] - bs) / np.linalg.norm(ue[e] - bs, axis=1, keepdims=True)     # (B, 3)
        D = np.hstack([-np.ones((B - 1, 1)), np.eye(B - 1)])
        S = D @ np.diag((C * std_toa[e]) ** 2) @ D.T
        Hd = D @ u
        Jt = Hd.T @ np.linalg.solve(S, Hd)
        if with_aoa:
            Ja = crlb.fisher_position(ue[e:e + 1], bs, rot, None, cov[e:e + 1], valid[e:e + 1],
                                      use=("aoa",), solve_height=True)[0]
            Jt = Jt + Ja
        assert peb[e] == pytest.approx(np.sqrt(np.trace(np.linalg.inv(Jt))), rel=1e-8)


def test_peb_known_height_single_bs_closed_form():
    # one BS straight "east" of the UE at its height, ToA + azimuth: the range fixes x, the
    # azimuth fixes y with std r * sigma_phi.
    bs = np.array([[100.0, 0.0, 1.5]])
    rot = np.eye(3)[None]
    ue = np.array([[0.0, 0.0, 1.5]])
    std_toa = np.array([[1e-9]])
    cov = crlb.angle_cov(np.array([[0.01]]), np.array([[0.02]]), np.array([[0.0]]))
    peb = crlb.peb_m(ue, bs, rot, std_toa, cov, np.ones((1, 1), bool))
    assert peb[0] == pytest.approx(np.hypot(C * 1e-9, 100 * 0.02), rel=1e-10)


@pytest.mark.filterwarnings("error")
def test_peb_nan_where_unobservable():
    rng = np.random.default_rng(4)
    bs, rot, ue = _geometry(rng, 3, 4)
    std_toa = np.full((4, 3), 1e-9)
    cov = crlb.angle_cov(np.full((4, 3), 0.01), np.full((4, 3), 0.01), np.zeros((4, 3)))
    valid = np.array([[False] * 3, [True, False, False], [True, True, True], [True, True, False]])
    peb = crlb.peb_m(ue, bs, rot, std_toa, cov, valid, use=("toa",))
    assert np.isnan(peb[0]) and np.isnan(peb[1]) and np.isfinite(peb[2]) and np.isfinite(peb[3])
    peb = crlb.peb_m(ue, bs, rot, std_toa, cov, valid, use=("toa",), clock_bias=True)
    assert np.isnan(peb[:2]).all() and np.isnan(peb[3]) and np.isfinite(peb[2])
    peb = crlb.peb_m(ue, bs, rot, std_toa, cov, valid, use=("toa", "aoa"))
    assert np.isnan(peb[0]) and np.isfinite(peb[1:]).all()
    # infinite angle variances simply carry no information
    cov_inf = crlb.angle_cov(np.full((4, 3), np.inf), np.full((4, 3), np.inf), np.zeros((4, 3)))
    np.testing.assert_allclose(crlb.peb_m(ue, bs, rot, std_toa, cov_inf, valid),
                               crlb.peb_m(ue, bs, rot, std_toa, None, valid, use=("toa",)))
    with pytest.raises(ValueError, match="use"):
        crlb.peb_m(ue, bs, rot, std_toa, cov, valid, use=("aod",))
