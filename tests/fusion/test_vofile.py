"""External VO files (KITTI, TUM) into body-frame increments; camera-to-body conversion."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import (InconsistentRatesError, NoOverlapError, TrajectoryFileError, camera_to_body,
                    overlap, poses_to_increments, read_kitti_poses, read_tum_poses, read_vo_file,
                    run_filter)
from fusion.simulate import simulate_drive
from fusion.vofile import detect_format
from isac_sim.geometry.lie import adjoint, se3_inv

# camera (OpenCV: x right, y down, z forward) on a body (x forward, y left, z up), lifted and
# pushed forward: columns are the camera axes in body coordinates
T_BODY_CAM = np.eye(4)
T_BODY_CAM[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_BODY_CAM[:3, 3] = (1.2, 0.1, 0.4)


def write_kitti(path, T):
    path.write_text("\n".join(" ".join(f"{v:.12g}" for v in M[:3, :].ravel()) for M in T) + "\n")


def write_tum(path, t, T):
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    lines = ["# t x y z qx qy qz qw"]
    lines += [" ".join(f"{v:.12g}" for v in (tt, *M[:3, 3], *qq)) for tt, M, qq in zip(t, T, q)]
    path.write_text("\n".join(lines) + "\n")


def truth_poses():
    truth = simulate_drive(8.0)
    t = np.round(np.arange(0.0, 8.0 + 1e-9, 0.1), 3)
    return truth, t, truth.poses(t)


def test_kitti_and_tum_camera_files_load_and_align_to_body_increments(tmp_path):
    truth, t, T_wb = truth_poses()
    T_wc = T_wb @ T_BODY_CAM
    # the SLAM files start at their own origin (the first camera pose is identity)
    T_file = se3_inv(T_wc[0]) @ T_wc
    write_kitti(tmp_path / "vo.txt", T_file)
    write_tum(tmp_path / "vo.tum", t + 1000.0, T_file)     # file clock: 1000 s ahead
    assert detect_format(tmp_path / "vo.txt") == "kitti"
    assert detect_format(tmp_path / "vo.tum") == "tum"
    want = se3_inv(T_wb[:-1]) @ T_wb[1:]
    for path, kw in ((tmp_path / "vo.txt", dict(rate_hz=10.0)),
                     (tmp_path / "vo.tum", dict(time_offset_s=-1000.0, rate_hz=10.0))):
        ts, T = read_vo_file(path, **kw)
        np.testing.assert_allclose(ts, t, atol=1e-9)
        inc = poses_to_increments(ts, T, T_body_x=T_BODY_CAM)
        np.testing.assert_allclose(inc.T_rel, want, atol=1e-9)
        np.testing.assert_allclose(inc.dyaw_rad, np.diff(np.unwrap(truth.yaw_rad[truth.index(t)])),
                                   atol=1e-9)
        # dead reckoning with these increments from the true start reproduces the drive
        x0 = truth.state([0.0])[0]
        res = run_filter(x0, np.eye(9) * 1e-6, 0.0, vo=inc)
        np.testing.assert_allclose(res.x[:, :3], truth.state(res.t_s)[:, :3], atol=1e-6)


def test_overlap_and_rate_errors(tmp_path):
    _, t, T = truth_poses()
    write_tum(tmp_path / "a.tum", t + 50.0, T)
    ts, TT = read_vo_file(tmp_path / "a.tum")
    with pytest.raises(NoOverlapError, match=r"overlap the trajectory.*fix: shift"):
        overlap(ts, TT, 0.0, 8.0)
    ts2, _ = overlap(ts, TT, 54.0, 100.0)
    assert ts2[0] == pytest.approx(54.0) and ts2[-1] == pytest.approx(58.0)
    with pytest.raises(InconsistentRatesError, match="rate is 30 Hz"):
        read_vo_file(tmp_path / "a.tum", rate_hz=30.0)
    write_kitti(tmp_path / "k.txt", T)
    with pytest.raises(InconsistentRatesError, match="no time stamps.*fix"):
        read_vo_file(tmp_path / "k.txt")
    t_bad = t.copy()
    t_bad[5] = t_bad[4]
    write_tum(tmp_path / "b.tum", t_bad, T)
    # a file whose stamps do not increase is a bad file (the shared reader's rule, file:line)
    with pytest.raises(TrajectoryFileError, match="does not increase") as e:
        read_vo_file(tmp_path / "b.tum")
    assert e.value.field == f"{tmp_path / 'b.tum'}:7"   # line 1 is the header comment


def test_bad_files(tmp_path):
    with pytest.raises(TrajectoryFileError, match="no such file"):
        read_kitti_poses(tmp_path / "missing.txt")
    (tmp_path / "c.txt").write_text("1 2 3 4 5\n")
    with pytest.raises(TrajectoryFileError, match="5 numbers"):
        read_vo_file(tmp_path / "c.txt")
    (tmp_path / "d.tum").write_text("0 0 0 0 0 0 0 2\n")
    with pytest.raises(TrajectoryFileError, match="quaternion norm"):
        read_tum_poses(tmp_path / "d.tum")
    (tmp_path / "e.txt").write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(TrajectoryFileError, match="not orthonormal"):
        read_kitti_poses(tmp_path / "e.txt")
    # within the shared tolerance (1e-3) a rotation is projected onto SO(3), as before
    (tmp_path / "f.txt").write_text("1.0004 0 0 0 0 1 0 0 0 0 1 0\n")
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "f.txt")[0], np.eye(4), atol=1e-15)


def test_camera_to_body_covariance_is_the_adjoint_to_first_order():
    rng = np.random.default_rng(0)
    Tc = np.eye(4)
    Tc[:3, :3] = Rotation.from_rotvec([0.0, 0.02, 0.0]).as_matrix()   # a small camera step
    Tc[:3, 3] = (0.05, 0.01, 0.9)

    def params_body(u):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(u[3:]).as_matrix()
        T[:3, 3] = u[:3]
        Tb, _ = camera_to_body(T[None], np.eye(6)[None], T_BODY_CAM)
        return np.concatenate([Tb[0, :3, 3], Rotation.from_matrix(Tb[0, :3, :3]).as_rotvec()])

    u0 = np.concatenate([Tc[:3, 3], Rotation.from_matrix(Tc[:3, :3]).as_rotvec()])
    J = np.zeros((6, 6))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6
        J[:, i] = (params_body(u0 + e) - params_body(u0 - e)) / 2e-6
    A = adjoint(T_BODY_CAM)
    np.testing.assert_allclose(J[3:], A[3:], atol=1e-8)            # rotation block: exact
    np.testing.assert_allclose(J[:3], A[:3], atol=0.05)            # translation: first order
    C = rng.normal(size=(6, 6))
    C = C @ C.T
    _, Cb = camera_to_body(Tc[None], C[None], T_BODY_CAM)
    np.testing.assert_allclose(Cb[0], A @ C @ A.T, atol=1e-12)
