"""Trajectory metrics against independent truth: closed forms, a naive devkit port, scipy, evo."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from isac_sim.geometry import InputError
from isac_sim.metrics import (
    KITTI_LENGTHS_M,
    METRIC_KEYS,
    align_trajectory,
    associate,
    compare,
    eval_traj,
    format_hv_table,
    format_metrics_table,
    json_safe,
    kitti_errors,
    position_errors,
    position_errors_hv,
    umeyama_alignment,
)
from isac_sim.geometry import Trajectory, pose_from_xyz_yaw, rot_z, se3
from isac_sim.geometry import write_kitti_poses_file, write_trajectory, write_tum_trajectory_file


def smooth_drive(rng: np.random.Generator, n: int, *, step_m: float = 1.2,
                 rate_hz: float = 10.0) -> Trajectory:
    """A car-like drive: smooth random yaw rate, gentle pitch, roll and height, ~step_m a frame."""
    k = np.arange(n)
    w = rng.uniform(0.002, 0.02, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    yaw = 0.6 * np.sin(w[0] * k + ph[0]) + 0.3 * np.sin(w[1] * k + ph[1])
    pitch = 0.03 * np.sin(w[2] * k + ph[2])
    roll = 0.02 * np.cos(w[1] * k + ph[0])
    R = Rotation.from_euler("ZYX", np.c_[yaw, pitch, roll]).as_matrix()
    speed = step_m * (1 + 0.2 * np.sin(w[2] * k))
    pos = np.cumsum(R[:, :, 0] * speed[:, None], axis=0) + rng.normal(0, 10, 3)
    return Trajectory(k / rate_hz, se3(R, pos))


def drifting_estimate(rng: np.random.Generator, gt: Trajectory, *,
                      missing: float = 0.0) -> Trajectory:
    """gt with smooth rotation and position drift plus noise; a share of epochs missing."""
    n = len(gt)
    drift = Rotation.from_rotvec(np.cumsum(rng.normal(0, 2e-4, (n, 3)), axis=0)).as_matrix()
    R = drift @ gt.T_world_body[:, :3, :3]
    p = gt.pos_m + np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0) + rng.normal(0, 0.05, (n, 3))
    T = se3(R, p)
    T[rng.random(n) < missing, :3, 3] = np.nan
    return Trajectory(gt.t_s, T)


def straight_line(n: int, *, start=(5.0, -3.0, 2.0)) -> Trajectory:
    """Along +x at exactly 1 m per frame (integers: path distances are exact), heading +x."""
    xyz = np.asarray(start) + np.c_[np.arange(n), np.zeros(n), np.zeros(n)]
    return Trajectory(np.arange(n) / 10.0, pose_from_xyz_yaw(xyz, np.zeros(n)))


# --------------------------------------------------------------------------------------------
# Umeyama


def random_sim3(rng):
    return Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 50, 3), rng.uniform(0.2, 5)


@pytest.mark.parametrize("seed", range(5))
def test_umeyama_recovers_known_sim3_and_se3(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(0, 20, (50, 3))
    R, t, s = random_sim3(rng)
    R_, t_, s_ = umeyama_alignment(src, s * src @ R.T + t, with_scale=True)
    np.testing.assert_allclose(R_, R, atol=1e-9)
    np.testing.assert_allclose(t_, t, atol=1e-9)
    assert abs(s_ - s) < 1e-9
    R_, t_, s_ = umeyama_alignment(src, src @ R.T + t, with_scale=False)
    np.testing.assert_allclose(R_, R, atol=1e-9)
    np.testing.assert_allclose(t_, t, atol=1e-9)
    assert s_ == 1.0


@pytest.mark.parametrize("seed", range(5))
def test_umeyama_on_noisy_points_matches_kabsch_and_optimal_scale(seed):
    # independent truth: scipy's Kabsch (align_vectors) on centred points, and for that
    # rotation the least-squares scale sum(dst_c . R src_c) / sum |src_c|^2
    rng = np.random.default_rng(100 + seed)
    src = rng.normal(0, 10, (40, 3))
    R, t, s = random_sim3(rng)
    dst = s * src @ R.T + t + rng.normal(0, 1.0, src.shape)
    sc, dc = src - src.mean(0), dst - dst.mean(0)
    R_k = Rotation.align_vectors(dc, sc)[0].as_matrix()
    s_k = np.einsum("ij,ij->", dc, sc @ R_k.T) / np.einsum("ij,ij->", sc, sc)
    R_, t_, s_ = umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(R_, R_k, atol=1e-9)
    assert abs(s_ - s_k) < 1e-9
    np.testing.assert_allclose(t_, dst.mean(0) - s_k * R_k @ src.mean(0), atol=1e-8)


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(7)
    src = rng.normal(0, 1, (30, 3))
    dst = src * [1, 1, -1]  # a mirror image: the best proper rotation is not the mirror
    R, _, _ = umeyama_alignment(src, dst, with_scale=False)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("src", [np.zeros((2, 3)), np.c_[np.arange(10.0), 2 * np.arange(10.0),
                                                          np.zeros(10)], np.ones((5, 3))])
def test_umeyama_rejects_degenerate_points(src):
    with pytest.raises(ValueError):
        umeyama_alignment(src, src, with_scale=True)


# --------------------------------------------------------------------------------------------
# alignment and association


def test_align_none_on_identical_trajectories_gives_zero_errors():
    gt = smooth_drive(np.random.default_rng(1), 300)
    m = compare(gt, gt, align="none", lengths=(50.0,))
    for key in ("ate_rmse_m", "mean_m", "p50_m", "p90_m", "p95_m", "max_m"):
        assert m[key] == 0.0, key
    # relative poses go through 4x4 inverses: round-off only (acos(1 - eps) ~ 1e-8 rad)
    assert m["t_rel_pct"] < 1e-10 and m["r_rel_deg_per_100m"] < 1e-5
    assert m["availability"] == 1.0 and m["num_epochs"] == 300


@pytest.mark.parametrize("mode", ["se3", "sim3"])
def test_align_undoes_a_rigid_or_similarity_transform(mode):
    rng = np.random.default_rng(2)
    gt = smooth_drive(rng, 400)
    R, t, s = random_sim3(rng)
    s = 1.0 if mode == "se3" else s
    T = gt.T_world_body.copy()
    T[:, :3, :3] = R @ T[:, :3, :3]
    T[:, :3, 3] = s * T[:, :3, 3] @ R.T + t
    T[::7, :3, 3] = np.nan
    est = Trajectory(gt.t_s, T)
    assert compare(gt, est)["ate_rmse_m"] > 1.0
    a = align_trajectory(gt, est, mode=mode)
    v = est.valid
    assert np.array_equal(a.valid, v)  # missing epochs stay missing
    np.testing.assert_allclose(a.T_world_body[v], gt.T_world_body[v], atol=1e-8)
    assert compare(gt, est, align=mode)["ate_rmse_m"] < 1e-8


def test_align_scale_only_rescales_about_the_origin():
    gt = smooth_drive(np.random.default_rng(3), 300)
    T = gt.T_world_body.copy()
    T[:, :3, 3] *= 0.5
    a = align_trajectory(gt, Trajectory(gt.t_s, T), mode="scale")
    np.testing.assert_allclose(a.T_world_body, gt.T_world_body, atol=1e-9)
    # scale alone cannot undo a rotation: se3 can
    T = gt.T_world_body.copy()
    T[:, :3, 3] = T[:, :3, 3] @ rot_z(0.3).T
    est = Trajectory(gt.t_s, T)
    assert compare(gt, est, align="scale")["ate_rmse_m"] > 1.0
    assert compare(gt, est, align="se3")["ate_rmse_m"] < 1e-9


def test_align_errors_are_input_errors():
    gt = straight_line(200)
    with pytest.raises(InputError) as e:
        align_trajectory(gt, gt, mode="se3")  # a straight line does not fix the roll about it
    assert e.value.field == "align" and "collinear" in e.value.problem
    with pytest.raises(InputError) as e:
        align_trajectory(gt, gt, mode="affine")
    assert e.value.field == "align" and "se3" in e.value.fix


def test_associate_interpolates_ground_truth_at_estimate_times():
    # gt at 100 Hz, constant speed and yaw rate: linear/slerp interpolation is exact there, so
    # est sampled half-way between gt samples has zero error; nearest-sample matching would not
    v, yaw_rate = 12.0, 0.2

    def truth(t):
        yaw = yaw_rate * t
        return pose_from_xyz_yaw(np.c_[v * t, 0.5 * t, np.zeros_like(t)], yaw)

    t_gt = np.arange(0, 2001) / 100.0
    gt = Trajectory(t_gt, truth(t_gt))
    t_est = 0.005 + np.arange(0, 200) / 10.0
    est = Trajectory(t_est, truth(t_est))
    est.T_world_body[[3, 4, 50], :3, 3] = np.nan
    gt_at, est_v = associate(gt, est)
    assert len(gt_at) == len(est_v) == 197
    np.testing.assert_array_equal(est_v.t_s, np.delete(t_est, [3, 4, 50]))
    np.testing.assert_allclose(gt_at.T_world_body, est_v.T_world_body, atol=1e-9)
    e = position_errors(gt, est)
    assert e.shape == (197,) and e.max() < 1e-9
    # the same errors, one per estimate row, NaN where the estimate is missing
    est.T_world_body[:, 1, 3] += 0.25  # now every valid epoch is off by 0.25 m
    e = position_errors(gt, est, keep_missing=True)
    assert e.shape == (200,)
    assert np.isnan(e[[3, 4, 50]]).all()
    np.testing.assert_allclose(np.delete(e, [3, 4, 50]), 0.25, atol=1e-9)


def test_estimate_outside_ground_truth_time_is_an_input_error():
    gt = straight_line(100)  # 0 .. 9.9 s
    est = Trajectory(gt.t_s + 1.0, gt.T_world_body)
    with pytest.raises(InputError) as e:
        compare(gt, est)
    assert "outside ground truth" in e.value.problem and "rate" in e.value.fix


# --------------------------------------------------------------------------------------------
# ATE, percentiles, availability on constructed errors


def test_ate_and_percentiles_on_constructed_errors():
    rng = np.random.default_rng(5)
    gt = smooth_drive(rng, 15)
    mags = np.arange(11.0)  # errors 0, 1, ..., 10 m at the 11 valid epochs
    dirs = rng.normal(size=(11, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    T = np.full((15, 4, 4), np.nan)
    keep = np.array([0, 1, 2, 4, 5, 6, 8, 9, 11, 13, 14])
    T[keep] = gt.T_world_body[keep]
    T[keep, :3, 3] += dirs * rng.permutation(mags)[:, None]
    m = compare(gt, Trajectory(gt.t_s, T), lengths=(5.0,))
    # by hand: rmse = sqrt(sum k^2 / 11) = sqrt(385 / 11) = sqrt(35); linear percentile p of
    # 0..10 sits at rank p/100 * 10, i.e. the value p/10
    assert m["ate_rmse_m"] == pytest.approx(math.sqrt(35.0), abs=1e-12)
    assert m["mean_m"] == pytest.approx(5.0, abs=1e-12)
    assert m["p50_m"] == pytest.approx(5.0, abs=1e-12)
    assert m["p90_m"] == pytest.approx(9.0, abs=1e-12)
    assert m["p95_m"] == pytest.approx(9.5, abs=1e-12)
    assert m["max_m"] == pytest.approx(10.0, abs=1e-12)
    assert m["availability"] == pytest.approx(11 / 15, abs=1e-15)
    assert m["num_epochs"] == 15
    assert m["path_length_m"] == pytest.approx(
        np.linalg.norm(np.diff(gt.pos_m, axis=0), axis=1).sum(), rel=1e-12)


def test_compare_keys_types_and_json():
    gt = smooth_drive(np.random.default_rng(6), 120)  # ~150 m
    est = drifting_estimate(np.random.default_rng(7), gt, missing=0.1)
    m = compare(gt, est, lengths=(1000.0,))  # no segment fits
    assert tuple(m) == METRIC_KEYS
    assert m["t_rel_pct"] is None and m["r_rel_deg_per_100m"] is None
    assert all(type(v) in (float, int) for k, v in m.items() if v is not None)
    assert type(m["num_epochs"]) is int
    json.dumps(m, allow_nan=False)
    empty = compare(gt, Trajectory(gt.t_s, np.full((120, 4, 4), np.nan)))
    assert empty["ate_rmse_m"] is None and empty["availability"] == 0.0
    json.dumps(empty, allow_nan=False)


def test_json_safe():
    obj = {"a": np.float64(1.5), "b": np.array([1.0, np.nan, np.inf]), "c": (np.int64(3), None),
           np.int32(4): {"d": float("nan"), "e": np.float32(-np.inf), "f": np.bool_(True)},
           "g": "text", "h": [np.array([[1, 2]])]}
    out = json_safe(obj)
    assert out == {"a": 1.5, "b": [1.0, None, None], "c": [3, None],
                   "4": {"d": None, "e": None, "f": True}, "g": "text", "h": [[[1, 2]]]}
    assert type(out["c"][0]) is int and type(out["4"]["f"]) is bool
    json.dumps(out, allow_nan=False)


# --------------------------------------------------------------------------------------------
# KITTI devkit: a second, naive transliteration of evaluate_odometry.cpp


def _mat_mul(A, B):
    return [[sum(A[i][k] * B[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def _mat_inv(M):
    """Gauss-Jordan with partial pivoting, as the devkit's Matrix::inv."""
    a = [list(map(float, row)) + [1.0 if i == j else 0.0 for j in range(4)]
         for i, row in enumerate(M)]
    for c in range(4):
        p = max(range(c, 4), key=lambda r: abs(a[r][c]))
        a[c], a[p] = a[p], a[c]
        piv = a[c][c]
        a[c] = [x / piv for x in a[c]]
        for r in range(4):
            if r != c:
                f = a[r][c]
                a[r] = [x - f * y for x, y in zip(a[r], a[c])]
    return [row[4:] for row in a]


def devkit_naive(poses_gt, poses_result, lengths, step_size=10):
    """Loops over lists, line by line after calcSequenceErrors (plus: skip missing endpoints)."""
    gt = [[list(map(float, r)) for r in P] for P in poses_gt]
    res = [[list(map(float, r)) for r in P] for P in poses_result]
    valid = [all(math.isfinite(x) for r in P[:3] for x in r) for P in res]

    dist = [0.0]                                            # trajectoryDistances
    for i in range(1, len(gt)):
        P1, P2 = gt[i - 1], gt[i]
        dx, dy, dz = P1[0][3] - P2[0][3], P1[1][3] - P2[1][3], P1[2][3] - P2[2][3]
        dist.append(dist[i - 1] + math.sqrt(dx * dx + dy * dy + dz * dz))

    def last_frame_from_segment_length(first_frame, length):
        for i in range(first_frame, len(dist)):
            if dist[i] > dist[first_frame] + length:
                return i
        return -1

    err = []
    for first_frame in range(0, len(gt), step_size):
        for length in lengths:
            last_frame = last_frame_from_segment_length(first_frame, length)
            if last_frame == -1:
                continue
            if not (valid[first_frame] and valid[last_frame]):
                continue
            pose_delta_gt = _mat_mul(_mat_inv(gt[first_frame]), gt[last_frame])
            pose_delta_result = _mat_mul(_mat_inv(res[first_frame]), res[last_frame])
            pose_error = _mat_mul(_mat_inv(pose_delta_result), pose_delta_gt)
            a, b, c = pose_error[0][0], pose_error[1][1], pose_error[2][2]
            d = 0.5 * (a + b + c - 1.0)
            r_err = math.acos(max(min(d, 1.0), -1.0))
            dx, dy, dz = pose_error[0][3], pose_error[1][3], pose_error[2][3]
            t_err = math.sqrt(dx * dx + dy * dy + dz * dz)
            num_frames = last_frame - first_frame + 1
            speed = length / (0.1 * num_frames)
            err.append((first_frame, r_err / length, t_err / length, length, speed))
    if not err:
        return math.nan, math.nan, err
    t_rel = sum(e[2] for e in err) / len(err) * 100
    r_rel = sum(e[1] for e in err) / len(err) * 180 / math.pi * 100
    return t_rel, r_rel, err


@pytest.mark.parametrize("seed, missing, lengths", [
    (0, 0.0, KITTI_LENGTHS_M), (1, 0.05, KITTI_LENGTHS_M), (2, 0.3, (37.5, 100.0, 250.0)),
])
def test_kitti_errors_match_naive_devkit(seed, missing, lengths):
    rng = np.random.default_rng(seed)
    gt = smooth_drive(rng, 900)  # ~1080 m: every default length fits
    est = drifting_estimate(rng, gt, missing=missing)
    t_rel, r_rel, err = devkit_naive(gt.T_world_body, est.T_world_body, lengths)
    k = kitti_errors(gt.T_world_body, est.T_world_body, lengths=lengths)
    assert len(err) > 100
    # 1e-12 in the devkit's own units (m/m, rad/m); acos near 1 amplifies the last-bit
    # differences of two inverse algorithms, so rad -> deg/100 m (x 5730) is not compared at 1e-12
    assert abs(k.t_rel_pct / 100 - t_rel / 100) < 1e-12
    assert abs(np.deg2rad(k.r_rel_deg_per_100m) / 100 - np.deg2rad(r_rel) / 100) < 1e-12
    ref = np.array(err)
    np.testing.assert_array_equal(k.first_frame, ref[:, 0])
    np.testing.assert_array_equal(k.length_m, ref[:, 3])
    np.testing.assert_allclose(k.r_err, ref[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(k.t_err, ref[:, 2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(k.speed_mps, ref[:, 4], rtol=1e-15)
    assert 0.1 < k.t_rel_pct < 20  # a real, non-trivial error


def test_kitti_scale_error_closed_form():
    # est = gt with translation scaled by 1.01 about the start, rotations exact. On a straight
    # line at 1 m / frame the segment from f ends at f + L + 1 (first distance > L), the relative
    # pose error is the translation 0.01 (L + 1) m, so t_err = 0.01 (L + 1) / L, r_err = 0.
    n = 1001
    gt = straight_line(n)
    T = gt.T_world_body.copy()
    p0 = T[0, :3, 3].copy()
    T[:, :3, 3] = p0 + 1.01 * (T[:, :3, 3] - p0)
    k = kitti_errors(gt.T_world_body, T)
    per_seg = [0.01 * (L + 1) / L for f in range(0, n, 10) for L in KITTI_LENGTHS_M
               if f + L + 1 <= n - 1]
    assert len(k.t_err) == len(per_seg)
    assert k.t_rel_pct == pytest.approx(np.mean(per_seg) * 100, rel=1e-12)
    assert k.t_rel_pct == pytest.approx(1.0, abs=0.01)
    assert k.r_rel_deg_per_100m == 0.0
    np.testing.assert_array_equal(k.last_frame, k.first_frame + k.length_m + 1)
    # the same on a curved drive: chords are shorter than the path, so t_rel is just under 1 %
    gt = smooth_drive(np.random.default_rng(8), 1000)
    T = gt.T_world_body.copy()
    T[:, :3, 3] = T[0, :3, 3] + 1.01 * (T[:, :3, 3] - T[0, :3, 3])
    k = kitti_errors(gt.T_world_body, T)
    assert 0.9 < k.t_rel_pct <= 1.01 and k.r_rel_deg_per_100m < 1e-5


def test_kitti_yaw_drift_closed_form():
    # gt: straight along +x, 1 m / frame, heading +x. est: dead reckoning of the same speed with
    # a constant yaw-rate error w per frame, yaw_k = w k, p_{k+1} = p_k + Rz(w k) (1, 0, 0).
    # A segment of L m spans n = L + 1 frames; in est's frame at its start the relative pose is
    # Rz(w n) and (C, S, 0) with C + iS = sum_{j<n} e^{iwj} = e^{iw(n-1)/2} sin(nw/2) / sin(w/2).
    # E = inv(d_est) d_gt has angle w n and translation length |(n - C, -S)|, whatever the start:
    #   r_err = w n / L,   t_err = sqrt((n - C)^2 + S^2) / L.
    n_frames, w = 1001, 4e-4
    gt = straight_line(n_frames, start=(0.0, 0.0, 0.0))
    yaw = w * np.arange(n_frames)
    step = np.c_[np.cos(yaw), np.sin(yaw), np.zeros(n_frames)]
    pos = np.vstack([np.zeros(3), np.cumsum(step[:-1], axis=0)])
    est = pose_from_xyz_yaw(pos, yaw)
    k = kitti_errors(gt.T_world_body, est)

    t_seg, r_seg = [], []
    for L in KITTI_LENGTHS_M:
        n = L + 1
        z = np.exp(1j * w * (n - 1) / 2) * np.sin(n * w / 2) / np.sin(w / 2)
        count = len(range(0, n_frames - int(n), 10))  # first frames f with f + n <= n_frames - 1
        t_seg += [math.hypot(n - z.real, z.imag) / L] * count
        r_seg += [w * n / L] * count
    assert len(k.t_err) == len(t_seg)
    assert k.t_rel_pct == pytest.approx(np.mean(t_seg) * 100, rel=1e-9)
    assert k.r_rel_deg_per_100m == pytest.approx(np.mean(r_seg) * 180 / np.pi * 100, rel=1e-9)
    L, t_by_len, r_by_len, cnt = k.per_length()
    np.testing.assert_array_equal(L, KITTI_LENGTHS_M)
    np.testing.assert_allclose(r_by_len, w * (L + 1) / L * 180 / np.pi * 100, rtol=1e-9)
    assert cnt.sum() == len(t_seg)


def test_kitti_short_trajectory_has_no_segment():
    gt = straight_line(91)  # 90 m: no frame lies more than 100 m on
    est = drifting_estimate(np.random.default_rng(9), gt)
    k = kitti_errors(gt.T_world_body, est.T_world_body)
    assert math.isnan(k.t_rel_pct) and math.isnan(k.r_rel_deg_per_100m)
    assert k.first_frame.size == 0 and k.per_length()[0].size == 0
    m = compare(gt, est)
    assert m["t_rel_pct"] is None and m["r_rel_deg_per_100m"] is None
    assert m["path_length_m"] == 90.0
    short = kitti_errors(gt.T_world_body, est.T_world_body, lengths=(20.0, 50.0))
    assert np.isfinite(short.t_rel_pct) and short.first_frame.size > 0


def test_kitti_skips_segments_with_a_missing_endpoint():
    gt = straight_line(400)
    T = gt.T_world_body.copy()
    T[110, :3, 3] = np.nan  # ends the segment from 10 (99 m + 1 frame) and starts one at 110
    T[20] = np.nan          # starts the segment from 20
    k = kitti_errors(gt.T_world_body, T, lengths=(99.0,))
    full = kitti_errors(gt.T_world_body, gt.T_world_body, lengths=(99.0,))
    assert set(full.first_frame.tolist()) - set(k.first_frame.tolist()) == {10, 20, 110}
    assert len(full.first_frame) - len(k.first_frame) == 3
    assert np.all(np.isfinite(k.t_err)) and k.t_rel_pct < 1e-12


# --------------------------------------------------------------------------------------------
# eval_traj and the table


def test_eval_traj_reads_both_formats(tmp_path):
    rng = np.random.default_rng(10)
    gt = smooth_drive(rng, 500)
    gt = Trajectory(gt.t_s + 100.0, gt.T_world_body)  # a clock that does not start at 0
    est = drifting_estimate(rng, gt, missing=0.1)
    write_trajectory(tmp_path, "gt", gt)
    write_trajectory(tmp_path, "est", est)
    direct = compare(gt, est, align="sim3")
    tum = eval_traj(tmp_path / "gt.tum", tmp_path / "est.tum", align="sim3")
    for key in ("ate_rmse_m", "p50_m", "p95_m", "max_m"):
        assert tum[key] == pytest.approx(direct[key], rel=1e-9), key
    assert tum["availability"] == 1.0  # a TUM file holds only the epochs it has
    # KITTI estimate against TUM ground truth: frame 0 is put at ground truth's first time
    kit = eval_traj(tmp_path / "gt.tum", tmp_path / "est.kitti")
    assert kit["num_epochs"] == 500 and kit["t_rel_pct"] is not None
    both = eval_traj(tmp_path / "gt.kitti", tmp_path / "est.kitti", gt_format="kitti")
    assert both["t_rel_pct"] == pytest.approx(kit["t_rel_pct"], rel=1e-9)


def test_eval_traj_names_the_file_on_bad_input(tmp_path):
    gt = smooth_drive(np.random.default_rng(11), 100)
    write_tum_trajectory_file(tmp_path / "gt.tum", gt)
    write_kitti_poses_file(tmp_path / "long.kitti", np.repeat(gt.T_world_body, 2, axis=0))
    with pytest.raises(InputError) as e:
        eval_traj(tmp_path / "gt.tum", tmp_path / "long.kitti")  # 200 frames at 10 Hz > 10 s
    assert str(tmp_path / "long.kitti") in e.value.field and "outside" in e.value.problem
    (tmp_path / "junk.tum").write_text("hello\n")
    with pytest.raises(InputError) as e:
        eval_traj(tmp_path / "gt.tum", tmp_path / "junk.tum")
    assert e.value.field == f"{tmp_path / 'junk.tum'}:1"


def test_format_metrics_table():
    a = {"ate_rmse_m": 1.23456, "mean_m": 1.0, "p50_m": 0.9, "p90_m": 2.0, "p95_m": 2.5,
         "max_m": 4.0, "t_rel_pct": 1.234, "r_rel_deg_per_100m": None, "availability": 0.987,
         "num_epochs": 400, "path_length_m": 398.04}
    b = dict(a, crlb_rmse_m=0.5, ate_rmse_m=float("nan"))
    lines = format_metrics_table({"vo": a, "radio": b}).splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert head == ["estimator", "ATE RMSE [m]", "mean [m]", "p50 [m]", "p90 [m]", "p95 [m]",
                    "max [m]", "CRLB RMSE [m]", "t_rel [%]", "r_rel [deg/100 m]",
                    "availability [%]", "epochs", "path [m]"]
    assert lines[1] == "|---|" + "---:|" * 12
    vo = [c.strip() for c in lines[2].strip("|").split("|")]
    assert vo == ["vo", "1.235", "1.000", "0.900", "2.000", "2.500", "4.000", "-", "1.23", "-",
                  "98.7", "400", "398.0"]
    radio = [c.strip() for c in lines[3].strip("|").split("|")]
    assert radio[:2] == ["radio", "-"] and radio[7] == "0.500"
    assert "CRLB" not in format_metrics_table({"vo": a})


# --------------------------------------------------------------------------------------------
# optional cross-check with evo (GPL: test-only, never imported by the package)


@pytest.mark.parametrize("mode", ["se3", "sim3", "scale"])
def test_ate_matches_evo(mode):
    pytest.importorskip("evo.core.metrics")
    from evo.core import metrics as evo_metrics
    from evo.core.trajectory import PoseTrajectory3D

    rng = np.random.default_rng(12)
    gt = smooth_drive(rng, 300)
    est = drifting_estimate(rng, gt)
    T = est.T_world_body.copy()
    T[:, :3, 3] = 0.8 * T[:, :3, 3] @ rot_z(0.4).T + [3.0, -2.0, 1.0]
    est = Trajectory(gt.t_s, T)

    def evo_traj(tr):
        return PoseTrajectory3D(poses_se3=list(tr.T_world_body), timestamps=tr.t_s)

    ref, e = evo_traj(gt), evo_traj(est)
    e.align(ref, correct_scale=mode == "sim3", correct_only_scale=mode == "scale")
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    ours = compare(gt, est, align=mode)
    assert ours["ate_rmse_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-9)
    assert ours["max_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.max), rel=1e-9)
    assert ours["p50_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.median), rel=1e-9)


def test_horizontal_and_vertical_percentiles_at_the_3gpp_levels():
    # errors of k metres east and k/10 metres up at epoch k = 1..100: closed-form percentiles
    n = 100
    t = np.arange(n) * 0.1
    gt = Trajectory(t, pose_from_xyz_yaw(np.zeros((n, 3)), np.zeros(n)))
    k = np.arange(1, n + 1, dtype=float)
    est = Trajectory(t, pose_from_xyz_yaw(np.c_[k, np.zeros(n), k / 10], np.zeros(n)))
    m = compare(gt, est)
    for q in (50, 67, 80, 90, 95):
        assert m[f"p{q}_h_m"] == pytest.approx(1 + (n - 1) * q / 100, rel=1e-12)
        assert m[f"p{q}_v_m"] == pytest.approx((1 + (n - 1) * q / 100) / 10, rel=1e-12)
    assert m["p90_m"] == pytest.approx(np.percentile(k * np.sqrt(1.01), 90), rel=1e-12)
    h, v = position_errors_hv(gt, est)
    np.testing.assert_allclose(h, k)
    np.testing.assert_allclose(v, k / 10)
    table = format_hv_table({"est": m})
    assert "| est | 50.500 | 67.330 |" in table
    assert "p50_h_m" not in format_metrics_table({"est": m})   # kept out of the main table


def test_3gpp_targets_met_at_their_bounds():
    from isac_sim.targets import TARGETS, targets_met
    block = {"p80_h_m": 3.0, "p90_h_m": 1.0, "p90_v_m": 3.0}
    met = targets_met(block)
    assert met == {"Rel-16 commercial indoor": True, "Rel-16 commercial outdoor": True,
                   "Rel-17 commercial": True, "Rel-17 IIoT": False}
    assert targets_met({"p80_h_m": 3.01, "p90_h_m": 1.0, "p90_v_m": 3.01}) == {
        "Rel-16 commercial indoor": False, "Rel-16 commercial outdoor": True,
        "Rel-17 commercial": False, "Rel-17 IIoT": False}
    assert set(targets_met({}).values()) == {None}
    assert {t.level for t in TARGETS} <= {50, 67, 80, 90, 95}
