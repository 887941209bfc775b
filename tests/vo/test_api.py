"""vo.api: VOResult conventions, estimate() dispatch, KITTI folders and bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tests.vo_synth import StreetWorld, default_K, drive_poses, render_sequence
from vo import VOInputError
from vo.api import KITTI_CAMERA_HEIGHT_M, VOResult, estimate, estimate_kitti, read_kitti_input
from vo.geometric import FAILED_VARIANCE

BASELINE = 0.54


@pytest.fixture(scope="module")
def seq():
    """6 frames, 1 m a frame straight ahead, stereo."""
    K = default_K()
    T = drive_poses(6, step_m=1.0)
    left, right = render_sequence(StreetWorld(np.random.default_rng(21)), T, K,
                                  baseline_m=BASELINE)
    return K, T, left, right


def write_kitti(folder, K, T, left, right=None, *, height_m=None):
    """A KITTI odometry sequence folder, as isac-sim render writes it."""
    import cv2

    (folder / "image_2").mkdir(parents=True)
    for k, im in enumerate(left):
        cv2.imwrite(str(folder / "image_2" / f"{k:06d}.png"), im[:, :, ::-1])
    if right is not None:
        (folder / "image_3").mkdir()
        for k, im in enumerate(right):
            cv2.imwrite(str(folder / "image_3" / f"{k:06d}.png"), im[:, :, ::-1])
    P2 = np.c_[K, np.zeros(3)]
    P3 = P2.copy()
    P3[0, 3] = -K[0, 0] * (BASELINE if right is not None else 0.0)
    row = lambda P: " ".join(f"{v:.12e}" for v in P.ravel())  # noqa: E731
    (folder / "calib.txt").write_text(f"P0: {row(P2)}\nP1: {row(P3)}\nP2: {row(P2)}\n"
                                      f"P3: {row(P3)}\n")
    (folder / "times.txt").write_text("".join(f"{k / 10}\n" for k in range(len(left))))
    rows = (np.linalg.inv(T[0]) @ T)[:, :3, :].reshape(len(T), 12)
    (folder / "poses.txt").write_text("".join(" ".join(repr(float(v)) for v in r) + "\n"
                                              for r in rows))
    if height_m is not None:
        Tw = np.eye(4)
        Tw[2, 3] = height_m
        import json
        (folder / "sequence.json").write_text(json.dumps({"T_world_cam0": Tw.tolist()}))
    return folder


# --------------------------------------------------------------------------------------------
# VOResult


def test_poses_chain_relative_motion():
    rng = np.random.default_rng(0)
    from vo.geometric import vec_to_pose
    T_rel = np.stack([vec_to_pose(rng.normal(0, 0.3, 6)) for _ in range(5)])
    r = VOResult(np.arange(6) * 0.1, T_rel, np.tile(np.eye(6), (5, 1, 1)), np.ones(5, bool), "x")
    T0 = vec_to_pose(rng.normal(0, 1, 6))
    P = r.poses(T0)
    np.testing.assert_allclose(P[0], T0)
    # the interface's definition: T_rel[k] = inv(P[k]) @ P[k+1]
    np.testing.assert_allclose(np.linalg.inv(P[:-1]) @ P[1:], T_rel, atol=1e-12)
    assert len(r) == 5 and r.num_frames == 6   # len counts steps, as fusion.VOIncrements


def test_with_covariance_models():
    cov = np.tile(np.eye(6) * 1e-4, (3, 1, 1))
    cov[1] = np.eye(6) * FAILED_VARIANCE
    r = VOResult(np.arange(4.0), np.tile(np.eye(4), (3, 1, 1)), cov,
                 np.array([True, False, True]), "geometric_mono")
    np.testing.assert_allclose(r.with_covariance("method", scale=4).cov, cov * 4)
    f = r.with_covariance("fixed", fixed_std_m=0.1, fixed_std_rad=0.01).cov
    np.testing.assert_allclose(np.diagonal(f[0]), [0.01] * 3 + [1e-4] * 3)
    np.testing.assert_allclose(f[1], cov[1])          # an invalid step stays invalid
    with pytest.raises(VOInputError):
        r.with_covariance("bogus")


# --------------------------------------------------------------------------------------------
# estimate: conventions


@pytest.mark.parametrize("method", ["geometric_mono", "geometric_stereo"])
def test_forward_translation_is_plus_z(seq, method):
    K, T, left, right = seq
    res = estimate(left, method=method, K=K, right=right, baseline_m=BASELINE,
                   camera_height_m=1.65, t_s=np.arange(6) * 0.1)
    assert isinstance(res, VOResult) and res.method == method
    assert res.T_rel.shape == (5, 4, 4) and res.cov.shape == (5, 6, 6)
    assert res.valid.shape == (5,) and res.valid.dtype == bool and res.valid.all()
    np.testing.assert_allclose(res.t_s, np.arange(6) * 0.1)
    t = res.T_rel[:, :3, 3]
    assert (t[:, 2] > 0.9).all() and (t[:, 2] < 1.1).all()      # 1 m forward a frame
    assert np.abs(t[:, :2]).max() < 0.05
    P = res.poses()
    assert P[-1, 2, 3] == pytest.approx(5.0, rel=0.05)


def test_default_times_follow_rate(seq):
    K, _, left, _ = seq
    res = estimate(left[:3], method="geometric_mono", K=K, camera_height_m=1.65, rate_hz=20)
    np.testing.assert_allclose(res.t_s, [0, 0.05, 0.1])


# --------------------------------------------------------------------------------------------
# estimate: bad input


@pytest.mark.parametrize("kwargs, field", [
    (dict(method="orb_slam"), "method"),
    (dict(method="geometric_mono", K=None), "K"),
    (dict(method="geometric_mono", K=np.eye(2)), "K"),
    (dict(method="geometric_mono", camera_height_m=-1.0), "camera_height_m"),
    (dict(method="geometric_stereo"), "right"),
    (dict(method="geometric_stereo", right="same", baseline_m=None), "baseline_m"),
    (dict(method="geometric_mono", t_s=np.arange(3)), "t_s"),
    (dict(method="geometric_mono", t_s=np.array([0, 1, 1, 2, 3, 4.0])), "t_s"),
])
def test_bad_arguments_raise_one_line_errors(seq, kwargs, field):
    K, _, left, _ = seq
    kw = dict(K=K)
    kw.update(kwargs)
    if isinstance(kw.get("right"), str):
        kw["right"] = left
    with pytest.raises(VOInputError) as e:
        estimate(left, **kw)
    assert e.value.field == field
    assert "\n" not in str(e.value) and e.value.fix


@pytest.mark.parametrize("images, what", [
    (np.zeros((1, 192, 640, 3), np.uint8), "at least 2"),
    (np.zeros((4, 192, 640, 3), np.float32), "uint8"),
    (np.zeros((4, 192, 640, 4), np.uint8), "(N, H, W, 3)"),
    (np.zeros((4, 16, 640, 3), np.uint8), "too small"),
])
def test_bad_images(images, what):
    with pytest.raises(VOInputError) as e:
        estimate(images, method="geometric_mono", K=default_K())
    assert e.value.field == "left" and what in e.value.problem


def test_stereo_frame_count_mismatch(seq):
    K, _, left, right = seq
    with pytest.raises(VOInputError, match="frames but the left camera has"):
        estimate(left, method="geometric_stereo", K=K, right=right[:4], baseline_m=BASELINE)


def test_learned_method_with_wrong_checkpoint_type():
    from vo.learned import CHECKPOINT_DIR
    if not (CHECKPOINT_DIR / "clstm.pt").exists():
        pytest.skip("the shipped C-LSTM checkpoint is not built yet")
    frames = np.zeros((3, 64, 192, 3), np.uint8)
    with pytest.raises(VOInputError, match="not a deepvo"):
        estimate(frames, method="deepvo", checkpoint=CHECKPOINT_DIR / "clstm.pt")
    res = estimate(frames, method="clstm")
    assert res.T_rel.shape == (2, 4, 4) and res.cov.shape == (2, 6, 6) and res.valid.all()
    assert (np.linalg.eigvalsh(res.cov) > 0).all()


# --------------------------------------------------------------------------------------------
# KITTI folders


def test_estimate_kitti_reads_calib_times_and_height(seq, tmp_path):
    K, T, left, right = seq
    f = write_kitti(tmp_path / "00", K, T, left, right, height_m=1.65)
    inp = read_kitti_input(f, stereo=True)
    np.testing.assert_allclose(inp.K, K)
    assert inp.baseline_m == pytest.approx(BASELINE, rel=1e-9)
    assert inp.camera_height_m == pytest.approx(1.65)
    np.testing.assert_allclose(inp.T_world_cam, np.linalg.inv(T[0]) @ T, atol=1e-12)
    np.testing.assert_array_equal(inp.left, left)
    for method in ("geometric_mono", "geometric_stereo"):
        res = estimate_kitti(f, method=method)
        d = np.linalg.norm(res.T_rel[:, :3, 3], axis=1).sum()
        assert d == pytest.approx(5.0, rel=0.05)


def test_kitti_height_defaults_to_kitti_rig(seq, tmp_path):
    K, T, left, _ = seq
    f = write_kitti(tmp_path / "01", K, T, left)
    assert read_kitti_input(f, stereo=False).camera_height_m is None
    assert KITTI_CAMERA_HEIGHT_M == 1.65
    # the synthetic camera is 1.65 m up, so the KITTI default gives the right scale here
    res = estimate_kitti(f, method="geometric_mono")
    assert np.linalg.norm(res.T_rel[:, :3, 3], axis=1).sum() == pytest.approx(5.0, rel=0.05)


def test_kitti_missing_image(seq, tmp_path):
    K, T, left, _ = seq
    f = write_kitti(tmp_path / "02", K, T, left)
    (f / "image_2" / "000003.png").unlink()
    with pytest.raises(VOInputError, match="missing") as e:
        estimate_kitti(f, method="geometric_mono")
    assert "\n" not in str(e.value)


def test_kitti_pose_count_mismatch(seq, tmp_path):
    K, T, left, _ = seq
    f = write_kitti(tmp_path / "03", K, T, left)
    lines = (f / "poses.txt").read_text().splitlines()
    (f / "poses.txt").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(VOInputError, match="poses but"):
        read_kitti_input(f, stereo=False, require_poses=True)


def test_kitti_image_size_mismatch(seq, tmp_path):
    import cv2

    K, T, left, _ = seq
    f = write_kitti(tmp_path / "04", K, T, left)
    cv2.imwrite(str(f / "image_2" / "000002.png"), left[2, :100, :300, ::-1])
    with pytest.raises(VOInputError, match="differs from the sequence"):
        estimate_kitti(f, method="geometric_mono")


def test_kitti_stereo_needs_right_camera_and_calib(seq, tmp_path):
    K, T, left, right = seq
    f = write_kitti(tmp_path / "05", K, T, left)
    with pytest.raises(VOInputError, match="image_3"):
        estimate_kitti(f, method="geometric_stereo")
    g = write_kitti(tmp_path / "06", K, T, left, right)
    (g / "calib.txt").unlink()
    with pytest.raises(VOInputError, match="calib.txt"):
        estimate_kitti(g, method="geometric_stereo")
    h = write_kitti(tmp_path / "07", K, T, left, right)
    shutil.rmtree(h / "image_3")
    (h / "image_3").mkdir()
    with pytest.raises(VOInputError):
        estimate_kitti(h, method="geometric_stereo")


def test_kitti_not_a_folder(tmp_path):
    with pytest.raises(VOInputError, match="not a folder"):
        estimate_kitti(tmp_path / "nope", method="geometric_mono")


def test_frame_folder_reads_lazily_and_gives_the_same_estimate(seq, tmp_path):
    from vo.api import FrameFolder

    K, T, left, right = seq
    f = write_kitti(tmp_path / "08", K, T, left, right, height_m=1.65)
    lazy = read_kitti_input(f, stereo=True, lazy=True)
    assert isinstance(lazy.left, FrameFolder) and lazy.left.shape == left.shape
    np.testing.assert_array_equal(lazy.left[3], left[3])
    np.testing.assert_array_equal(np.asarray(lazy.right), right)
    a = estimate(lazy.left, method="geometric_stereo", K=K, right=lazy.right,
                 baseline_m=BASELINE)
    b = estimate(left, method="geometric_stereo", K=K, right=right, baseline_m=BASELINE)
    np.testing.assert_array_equal(a.T_rel, b.T_rel)
    np.testing.assert_array_equal(a.cov, b.cov)
